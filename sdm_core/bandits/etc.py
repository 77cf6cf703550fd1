"""Explore-then-Commit (notes §2.1.1, Algorithm 1; Lattimore and Szepesvari 2020, ch. 6).

Play every arm ``m`` times, then commit to the arm with the highest empirical mean
``argmax_k mu_hat_k(mK)``. For a known horizon ``T`` the notes set ``m = T^(2/3)``, which bounds
the regret by ``O(K T^(2/3))``; the finite-time bound is Eq. 3::

    Regret(T) <= m sum_k Delta_k + (T - mK) sum_k Delta_k exp(-m Delta_k^2 / 4)

Exploration plays the least-played eligible arm (round robin when rewards arrive at once, as
``a_t = (t mod K) + 1`` in Algorithm 1), so excluded arms catch up when they are eligible again.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from numpy.typing import ArrayLike

from sdm_core.bandits.counting import CountingPolicy
from sdm_core.learner import Distribution, best_arms, masked


def default_m(horizon: int, n_arms: int) -> int:
    """``m = T^(2/3)`` of notes §2.1.1, capped so that the mK exploration rounds fit in ``T``."""
    return max(1, min(math.ceil(math.pow(horizon, 2 / 3)), horizon // n_arms))


@dataclass(kw_only=True)
class ExploreThenCommit(CountingPolicy):
    """Explore-then-Commit: ``m`` pulls of each arm, then the empirical best arm.

    Parameters:
        n_arms: number of arms ``K``.
        m: pulls of each arm before committing. Defaults to ``T^(2/3)`` for ``horizon`` ``T``.
        horizon: the known horizon ``T``, used only to default ``m``.
        exploration: uniform mixing rate (see :mod:`sdm_core.bandits.base`).

    Example:
        >>> import numpy as np
        >>> policy = ExploreThenCommit(n_arms=2, m=1)
        >>> for arm, reward in [(0, 0.2), (1, 0.9)]:
        ...     policy.update(None, arm, reward)
        >>> policy.probabilities().tolist()
        [0.0, 1.0]
    """

    algorithm = "etc"

    m: int | None = None
    horizon: int | None = None

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.m is None:
            if self.horizon is None:
                raise ValueError("ETC needs m (pulls per arm) or the horizon to default it")
            self.m = default_m(self.horizon, self.n_arms)
        if self.m < 1:
            raise ValueError(f"m must be at least 1, got {self.m}")

    def distribution(
        self, context: ArrayLike | None = None, eligible: ArrayLike | None = None
    ) -> Distribution:
        """The eligible arm with the fewest pulls while one has fewer than ``m``, then the best
        empirical mean (ties split evenly), mixed with exploration."""
        assert self.m is not None
        mask, mask_key = self.eligibility(eligible)
        n = self.n.tolist()
        fewest = min(n if mask is None else [n_k for n_k, ok in zip(n, mask, strict=True) if ok])
        if fewest < self.m:  # lines 2-3: t <= mK, play the (eligible) arms with fewest pulls
            tied = [k for k, n_k in enumerate(n) if n_k == fewest and (mask is None or mask[k])]
            best: int | tuple[int, ...] = tied[0] if len(tied) == 1 else tuple(tied)
        else:
            best = best_arms(masked(self.means(), mask))  # line 5: commit
        return self.argmax_distribution(best, mask, mask_key)
