"""Epsilon-greedy (notes §2.1, Definitions 2.1 and 2.2; Sutton and Barto 2018, §2.2).

Exploit, ``argmax_k mu_hat_k``, with probability ``1 - epsilon``; explore uniformly over the
eligible arms with probability ``epsilon``. Each arm is played once before the greedy rule
applies, so no arm is judged on no evidence.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from sdm_core.bandits.counting import CountingPolicy
from sdm_core.learner import Distribution, argmax_values, as_mask, best_arms, masked, uniform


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

    def distribution(
        self, context: ArrayLike | None = None, eligible: ArrayLike | None = None
    ) -> Distribution:
        """``1 - epsilon`` on the greedy arm (unplayed arms first, ties split evenly) and
        ``epsilon`` spread over the eligible arms, mixed with exploration: shared, as it depends
        only on the greedy arms and the eligible ones."""
        mask, mask_key = self.eligibility(eligible)
        n, s = self.n.tolist(), self.reward_sum.tolist()
        scores = [  # mu_hat = s / max(n, 1), unplayed arms first
            s_k / n_k if n_k >= 1.0 else s_k if n_k > 0 else math.inf
            for n_k, s_k in zip(n, s, strict=True)
        ]
        best = best_arms(masked(scores, mask))
        key = (best, mask_key, self.exploration, self.epsilon)
        distribution = self.shared_distributions.get(key)
        if distribution is None:
            eligible_arms = as_mask(mask)
            greedy = np.array(argmax_values(best, self.n_arms))
            p = (1.0 - self.epsilon) * greedy + self.epsilon * uniform(eligible_arms, self.n_arms)
            distribution = self.share(key, self.mix_exploration(p, eligible_arms))
        return distribution
