"""The NumPy core shared by every RL algorithm (no torch here; notes §4 onward).

- :mod:`~sdm_core.rl.batch`: :class:`Transitions`, the one experience format (npz, no pickle);
- :mod:`~sdm_core.rl.returns`: whole returns, reward-to-go, n-step returns, GAE;
- :mod:`~sdm_core.rl.rollout`: the preallocated rollout buffer, rollouts, whole episodes;
- :mod:`~sdm_core.rl.replay`: the replay buffer, prioritized replay (sum-tree), n-step folding,
  hindsight relabelling;
- :mod:`~sdm_core.rl.fqi`: fitted Q iteration with tabular and linear regressors;
- :mod:`~sdm_core.rl.vec_env`: Gymnasium vector envs with same-step autoreset and final
  observations for bootstrapping truncated episodes;
- :mod:`~sdm_core.rl.normalization`: observation normalization and reward scaling;
- :mod:`~sdm_core.rl.seeding`: one seed for the env, policy and torch streams;
- :mod:`~sdm_core.rl.evaluation`: mean return with a 95% interval, exact DP value;
- :mod:`~sdm_core.rl.mlp_policy`: a saved policy's file format and NumPy forward pass;
- :mod:`~sdm_core.rl.algorithms`: algorithm names resolved lazily (the torch ones need
  ``sdm[deep]``);
- :mod:`~sdm_core.rl.cli`: ``sdm train``.
"""
