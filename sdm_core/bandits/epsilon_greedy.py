"""Epsilon-greedy (notes §2.1, Definitions 2.1 and 2.2; Sutton and Barto 2018, §2.2).

Exploit, ``argmax_k mu_hat_k``, with probability ``1 - epsilon``; explore uniformly over the
eligible arms with probability ``epsilon``. Each arm is played once before the greedy rule
applies, so no arm is judged on no evidence.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sdm_core.bandits.counting import CountingPolicy
from sdm_core.learner import BoolArray, FloatArray, argmax_probabilities, uniform


@dataclass(kw_only=True)
class EpsilonGreedy(CountingPolicy):
    """Greedy on the empirical means, uniform with probability ``epsilon``.

    Parameters:
        n_arms: number of arms ``K``.
        epsilon: probability of a uniform exploratory choice.
        exploration: uniform mixing rate on top (see :mod:`sdm_core.bandits.base`).

    Example:
        >>> policy = EpsilonGreedy(n_arms=2, epsilon=0.1)
        >>> policy.update(None, 0, 1.0); policy.update(None, 1, 0.0)
        >>> policy.probabilities().round(3).tolist()
        [0.95, 0.05]
    """

    algorithm = "epsilon_greedy"

    epsilon: float = 0.1

    def __post_init__(self) -> None:
        super().__post_init__()
        if not 0.0 <= self.epsilon <= 1.0:
            raise ValueError(f"epsilon must be in [0, 1], got {self.epsilon}")

    def policy_probabilities(
        self, context: FloatArray | None, mask: BoolArray | None
    ) -> FloatArray:
        scores = np.where(self.n > 0, self.mu_hat, np.inf)
        greedy = argmax_probabilities(scores, mask)
        return (1.0 - self.epsilon) * greedy + self.epsilon * uniform(mask, self.n_arms)
