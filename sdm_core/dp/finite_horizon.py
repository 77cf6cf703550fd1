"""Dynamic programming for finite-horizon problems (notes §3.3, §9.1): a policy and values per
remaining step, by backward induction from ``V[T] = 0``."""

from __future__ import annotations

import numpy as np

from sdm_core.dp.mdp import check_mdp, greedy, one_hot, q_values
from sdm_core.learner import FloatArray, IntArray


def finite_horizon_evaluation(
    P: FloatArray, R: FloatArray, pi: FloatArray, gamma: float = 1.0
) -> FloatArray:
    """``V[t, s]`` of a per-step policy ``pi[t, s, a]`` over ``T = len(pi)`` steps, by backward
    induction (Eq. 41 of notes §9 with ``V[T] = 0``): exact in T sweeps."""
    check_mdp(P, R)
    horizon = pi.shape[0]
    V = np.zeros((horizon + 1, P.shape[0]))
    for t in range(horizon - 1, -1, -1):
        V[t] = np.einsum("sa,sa->s", pi[t], q_values(P, R, V[t + 1], gamma))
    return V


def finite_horizon_value_iteration(
    P: FloatArray, R: FloatArray, horizon: int, gamma: float = 1.0
) -> tuple[FloatArray, IntArray]:
    """Optimal ``V[t, s]`` and actions ``[t, s]`` with ``horizon - t`` steps left (value
    iteration run backward from ``V[T] = 0``, notes §3.3 and §9.1.2)."""
    check_mdp(P, R)
    if horizon < 1:
        raise ValueError(f"horizon must be at least 1, got {horizon}")
    V = np.zeros((horizon + 1, P.shape[0]))
    actions = np.zeros((horizon, P.shape[0]), dtype=np.int64)
    for t in range(horizon - 1, -1, -1):
        Q = q_values(P, R, V[t + 1], gamma)
        actions[t], V[t] = greedy(Q), Q.max(axis=1)
    return V, actions


def finite_horizon_policy_iteration(
    P: FloatArray, R: FloatArray, horizon: int, gamma: float = 1.0
) -> tuple[FloatArray, IntArray, int]:
    """Policy iteration over per-step policies: evaluate backward, improve greedily at every
    step, until no step changes (notes §9.1.1, Algorithm 9, one policy per remaining step)."""
    check_mdp(P, R)
    n_states, n_actions = P.shape[:2]
    actions = np.zeros((horizon, n_states), dtype=np.int64)
    for i in range(1, 10_000):
        V = finite_horizon_evaluation(P, R, one_hot(actions, n_actions), gamma)
        Q = np.stack([q_values(P, R, V[t + 1], gamma) for t in range(horizon)])
        current = np.take_along_axis(Q, actions[..., None], axis=2)[..., 0]
        better = Q.max(axis=2) > current + 1e-12 * (1 + abs(V[:-1]))
        if not better.any():
            return V, actions, i
        actions = np.where(better, greedy(Q), actions)
    raise RuntimeError("finite-horizon policy iteration did not stabilise")
