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
from numpy.typing import ArrayLike

from sdm_core.bandits.counting import CountingPolicy
from sdm_core.learner import Distribution, FloatArray, best_arms, masked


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
        return np.array(self.bounds())

    def bounds(self) -> list[float]:
        """:meth:`upper_bounds` as Python floats, computed on them (quicker for a few arms)."""
        n, s = self.n.tolist(), self.reward_sum.tolist()
        t = sum(n) + 1.0  # the round being decided (whole counts: the sum is exact)
        log_inv_delta = 2.0 * math.log(t) if self.delta is None else -math.log(self.delta)
        if 0.0 in n:  # unplayed arms have an infinite bound
            width = 2.0 * log_inv_delta
            scale = self.reward_scale
            return [
                s_k / max(n_k, 1.0) + scale * math.sqrt(width / max(n_k, 1.0))
                if n_k > 0
                else math.inf
                for n_k, s_k in zip(n, s, strict=True)
            ]
        width = 2.0 * self.reward_scale**2 * log_inv_delta
        return [s_k / n_k + math.sqrt(width / n_k) for n_k, s_k in zip(n, s, strict=True)]

    def distribution(
        self, context: ArrayLike | None = None, eligible: ArrayLike | None = None
    ) -> Distribution:
        """The arm of the highest upper bound (ties split evenly), mixed with exploration."""
        mask, mask_key = self.eligibility(eligible)
        return self.argmax_distribution(best_arms(masked(self.bounds(), mask)), mask, mask_key)
