"""Dynamic programming on a known MDP (notes §9.1): policy evaluation, policy iteration, value
iteration, for discounted and for finite-horizon problems, vectorized over states with NumPy.

An MDP is given by its arrays (notes §9.1 assume access to both):

- ``P[s, a, s']``, the transition function T(s' | s, a), each ``P[s, a]`` a distribution
  (rows may sum to less than 1: the missing mass ends the episode, a terminal step);
- ``R[s, a]``, the expected reward r(s, a) of taking ``a`` in ``s``.

A policy is ``pi[s, a]`` (probabilities, rows summing to 1) or, for the deterministic policies
that policy improvement produces, ``actions[s]``. Finite-horizon problems have a policy per
remaining step: ``pi[t, s, a]`` and values ``V[t, s]`` for ``t = 0 .. T`` with ``V[T] = 0``.
"""

from sdm_core.dp.discounted import policy_evaluation, policy_iteration, value_iteration
from sdm_core.dp.finite_horizon import (
    finite_horizon_evaluation,
    finite_horizon_policy_iteration,
    finite_horizon_value_iteration,
)
from sdm_core.dp.mdp import Solution, check_gamma, check_mdp, greedy, one_hot, q_values

__all__ = [
    "Solution",
    "check_gamma",
    "check_mdp",
    "finite_horizon_evaluation",
    "finite_horizon_policy_iteration",
    "finite_horizon_value_iteration",
    "greedy",
    "one_hot",
    "policy_evaluation",
    "policy_iteration",
    "q_values",
    "value_iteration",
]
