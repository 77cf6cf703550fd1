"""Dynamic programming for discounted problems (notes §9.1): policy evaluation, policy iteration
and value iteration, vectorized over states."""

from __future__ import annotations

import numpy as np

from sdm_core.dp.mdp import Solution, check_gamma, check_mdp, greedy, one_hot, q_values
from sdm_core.learner import FloatArray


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
