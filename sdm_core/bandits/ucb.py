"""Upper Confidence Bound (notes §2.1.2, Algorithm 2; Auer et al. 2002).

Optimism in the face of uncertainty: play ``argmax_k mu_hat_k + sqrt(2 log(1/delta) / T_k(t))``.
Following Auer et al. the notes take ``delta = 1/t^2``, for which the regret is at most::

    8 sum_{k: Delta_k > 0} log(T) / Delta_k + (1 + pi^2 / 3) sum_k Delta_k

for 1-subgaussian rewards; ``reward_scale`` (the subgaussian scale sigma) widens the bonus for
rewards on a larger scale, such as profits.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sdm_core.bandits.counting import CountingPolicy
from sdm_core.learner import BoolArray, FloatArray, argmax_probabilities


@dataclass(kw_only=True)
class UCB(CountingPolicy):
    """UCB with the confidence level ``delta = 1/t^2`` of the notes unless ``delta`` is given.

    Parameters:
        n_arms: number of arms ``K``.
        delta: a fixed confidence level in (0, 1); ``None`` means ``1/t^2`` at round ``t``.
        reward_scale: subgaussian scale of the rewards (1 for rewards in [0, 1] or unit noise).
        exploration: uniform mixing rate (see :mod:`sdm_core.bandits.base`).

    Arms never played have an infinite bound and are played first.

    Example:
        >>> policy = UCB(n_arms=2)
        >>> policy.probabilities().tolist()
        [0.5, 0.5]
    """

    algorithm = "ucb"

    delta: float | None = None
    reward_scale: float = 1.0

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.delta is not None and not 0.0 < self.delta < 1.0:
            raise ValueError(f"delta must be in (0, 1), got {self.delta}")
        if self.reward_scale <= 0.0:
            raise ValueError(f"reward_scale must be positive, got {self.reward_scale}")

    def upper_bounds(self) -> FloatArray:
        """``mu_hat_k + sigma sqrt(2 log(1/delta) / T_k(t))``, infinite for unplayed arms."""
        n = self.n
        t = n.sum() + 1.0  # the round being decided
        log_inv_delta = 2.0 * math.log(t) if self.delta is None else -math.log(self.delta)
        if not n.all():  # unplayed arms have an infinite bound
            played = np.maximum(n, 1.0)
            bonus = self.reward_scale * np.sqrt(2.0 * log_inv_delta / played)
            return np.where(n > 0, self.reward_sum / played + bonus, np.inf)
        return self.reward_sum / n + np.sqrt((2.0 * self.reward_scale**2 * log_inv_delta) / n)

    def policy_probabilities(
        self, context: FloatArray | None, mask: BoolArray | None
    ) -> FloatArray:
        return argmax_probabilities(self.upper_bounds(), mask)
