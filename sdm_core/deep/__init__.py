"""The torch part of the RL library (``pip install sdm[deep]``, torch==2.13.0): networks,
natural-gradient machinery, the policy-gradient algorithms of notes §4 and the value-based and
off-policy ones of §9.2, one file each.

- :mod:`~sdm_core.deep.reinforce`: REINFORCE (§4.2) with the credit assignments of §4.3;
- :mod:`~sdm_core.deep.a2c`: advantage actor-critic (§4.4.1) with GAE (§4.4.2) and entropy (§4.5);
- :mod:`~sdm_core.deep.npg`: natural policy gradient (§4.6.2);
- :mod:`~sdm_core.deep.trpo`: TRPO (§4.6.3), KL-constrained backtracking line search;
- :mod:`~sdm_core.deep.ppo`: PPO (§4.6.3), clipped or adaptive-KL objective;
- :mod:`~sdm_core.deep.fqi`: the MLP regressor of fitted Q iteration (§9.2.2);
- :mod:`~sdm_core.deep.dqn`: DQN (§9.2.3) with double, dueling, prioritized and n-step switches;
- :mod:`~sdm_core.deep.ddpg`, :mod:`~sdm_core.deep.td3`: DDPG and TD3 (§9.2.4);
- :mod:`~sdm_core.deep.sac`: soft actor-critic (§9.2.5);
- :mod:`~sdm_core.deep.networks`, :mod:`~sdm_core.deep.natural`, :mod:`~sdm_core.deep.common`,
  :mod:`~sdm_core.deep.off_policy` (the replay loop and HER, §11.1): what they share.

Each algorithm module has a ``Config`` dataclass (the paper's defaults) and
``train(env, config, steps, seed, progress)`` returning a ``TrainResult`` (on-policy) or an
``OffPolicyResult`` (off-policy); both have ``policy``, ``save``, ``episodes`` and ``seconds``.
"""
