"""An MDP's arrays checked, its action values, and greedy policies: what the solvers of
:mod:`sdm_core.dp.discounted` and :mod:`sdm_core.dp.finite_horizon` share (see :mod:`sdm_core.dp`
for the arrays' layout)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sdm_core.learner import FloatArray, IntArray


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
