"""The torch part of the RL library (``pip install sdm[deep]``, torch==2.13.0): networks,
natural-gradient machinery, and the policy-gradient algorithms of notes §4, one file each.

- :mod:`~sdm_core.deep.reinforce`: REINFORCE (§4.2) with the credit assignments of §4.3;
- :mod:`~sdm_core.deep.a2c`: advantage actor-critic (§4.4.1) with GAE (§4.4.2) and entropy (§4.5);
- :mod:`~sdm_core.deep.npg`: natural policy gradient (§4.6.2);
- :mod:`~sdm_core.deep.trpo`: TRPO (§4.6.3), KL-constrained backtracking line search;
- :mod:`~sdm_core.deep.ppo`: PPO (§4.6.3), clipped or adaptive-KL objective;
- :mod:`~sdm_core.deep.networks`, :mod:`~sdm_core.deep.natural`, :mod:`~sdm_core.deep.common`:
  what they share.

Each algorithm module has a ``Config`` dataclass (the paper's defaults) and
``train(env, config, steps, seed, progress) -> TrainResult``.
"""
