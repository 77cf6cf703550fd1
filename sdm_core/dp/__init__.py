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

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class Solution:
    """Optimal values, the greedy policy, and how many sweeps it took."""

    V: FloatArray
    actions: IntArray
    iterations: int


def check_mdp(P: FloatArray, R: FloatArray) -> None:
    """Shapes ``(S, A, S)`` and ``(S, A)``, probabilities in [0, 1] summing to at most 1."""
    if P.ndim != 3 or P.shape[0] != P.shape[2] or R.shape != P.shape[:2]:
        raise ValueError(
            f"need P of shape (S, A, S) and R of shape (S, A); got {P.shape}, {R.shape}"
        )
    if P.min() < 0 or np.any(P.sum(axis=2) > 1 + 1e-9):
        raise ValueError("each P[s, a] must be a (possibly sub-stochastic) distribution over s'")


def check_gamma(gamma: float) -> None:
    """gamma in [0, 1]; gamma = 1 converges only where every policy reaches a terminal step."""
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma must be in [0, 1], got {gamma}")


def q_values(P: FloatArray, R: FloatArray, V: FloatArray, gamma: float) -> FloatArray:
    """``Q(s, a) = r(s, a) + gamma sum_s' T(s'|s, a) V(s')`` for all s, a at once (notes §9.1.1)."""
    Q: FloatArray = R + gamma * (P @ V)
    return Q


def greedy(Q: FloatArray) -> IntArray:
    """``argmax_a Q(s, a)`` for every state (Algorithm 11), ties to the lowest action."""
    actions: IntArray = Q.argmax(axis=-1)
    return actions


def one_hot(actions: IntArray, n_actions: int) -> FloatArray:
    """A deterministic policy ``actions[s]`` as probabilities ``pi[s, a]``."""
    pi: FloatArray = np.eye(n_actions)[actions]
    return pi


def policy_evaluation(
    P: FloatArray,
    R: FloatArray,
    pi: FloatArray,
    gamma: float,
    epsilon: float = 1e-10,
    max_iterations: int = 1_000_000,
) -> FloatArray:
    """Iterative policy evaluation (notes §9.1.1, Algorithm 10) until ``||V_i+1 - V_i|| <= eps``.

    ``V_{i+1}(s) = sum_a pi(a|s) sum_s' T(s'|s,a) [r(s,a) + gamma V_i(s')]``, all s at once.
    """
    check_mdp(P, R)
    check_gamma(gamma)
    V = np.zeros(P.shape[0])
    for _ in range(max_iterations):
        V_next: FloatArray = np.einsum("sa,sa->s", pi, q_values(P, R, V, gamma))  # line 4
        if np.abs(V_next - V).max() <= epsilon:  # line 5
            return V_next
        V = V_next
    raise RuntimeError(f"policy evaluation did not converge in {max_iterations} sweeps")


def policy_iteration(
    P: FloatArray, R: FloatArray, gamma: float, epsilon: float = 1e-12
) -> Solution:
    """Policy iteration (notes §9.1.1, Algorithm 9): evaluate, improve, until the policy holds."""
    check_mdp(P, R)
    n_actions = P.shape[1]
    actions = np.zeros(P.shape[0], dtype=np.int64)  # line 2: any initial policy
    for i in range(1, 10_000):
        V = policy_evaluation(P, R, one_hot(actions, n_actions), gamma, epsilon)  # line 4
        Q = q_values(P, R, V, gamma)
        # Line 5, improving only where the gain is real, so float ties do not cycle.
        better = Q.max(axis=1) > Q[np.arange(len(actions)), actions] + 1e-12 * (1 + abs(V))
        if not better.any():  # line 6: pi_i(s) = pi_{i+1}(s) for all s
            return Solution(V=V, actions=actions, iterations=i)
        actions = np.where(better, greedy(Q), actions)
    raise RuntimeError("policy iteration did not stabilise")


def value_iteration(
    P: FloatArray,
    R: FloatArray,
    gamma: float,
    epsilon: float = 1e-12,
    max_iterations: int = 1_000_000,
) -> Solution:
    """Value iteration (notes §9.1.2, Algorithm 12): ``V(s) <- max_a Q(s, a)`` to a fixed point."""
    check_mdp(P, R)
    check_gamma(gamma)
    V = np.zeros(P.shape[0])  # line 2
    for i in range(1, max_iterations + 1):
        V_next = q_values(P, R, V, gamma).max(axis=1)  # line 4
        if np.abs(V_next - V).max() <= epsilon:  # line 5
            return Solution(V=V_next, actions=greedy(q_values(P, R, V_next, gamma)), iterations=i)
        V = V_next
    raise RuntimeError(f"value iteration did not converge in {max_iterations} sweeps")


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
