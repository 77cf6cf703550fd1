"""Per-arm counts and reward sums: the sufficient statistics of the context-free bandits.

ETC, UCB, epsilon-greedy and Thompson sampling all learn the same two additive arrays, the
number of rewards ``n`` observed for each arm (``T_k(t)`` in the notes) and their sum, from which
the empirical mean ``mu_hat`` of notes §2.1 follows. Being additive, they can be updated
atomically by several processes (the service adds to them with HINCRBYFLOAT).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from sdm_core.bandits.base import BanditPolicy
from sdm_core.learner import FloatArray, IntArray


@dataclass(kw_only=True)
class CountingPolicy(BanditPolicy):
    """A bandit whose whole state is the per-arm count and reward sum."""

    n: FloatArray = field(init=False)
    reward_sum: FloatArray = field(init=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        self.n = np.zeros(self.n_arms)
        self.reward_sum = np.zeros(self.n_arms)

    @property
    def mu_hat(self) -> FloatArray:
        """Empirical mean reward of each arm (0 for arms never rewarded)."""
        return self.reward_sum / np.maximum(self.n, 1.0)

    def means(self) -> list[float]:
        """:attr:`mu_hat` as Python floats (the same numbers: ``s / max(n, 1)``)."""
        return [
            s / n if n >= 1.0 else s
            for n, s in zip(self.n.tolist(), self.reward_sum.tolist(), strict=True)
        ]

    def greedy_actions(self, observations: ArrayLike | None, n: int) -> IntArray:
        return np.full(n, int(self.mu_hat.argmax()), dtype=np.int64)

    def update(self, context: ArrayLike | None, arm: int, reward: float) -> None:
        self.check_arm_reward(arm, reward)
        self.n[arm] += 1.0
        self.reward_sum[arm] += reward
