"""The landing-page bandit of notes §2.1: K pages with unknown mean profit, no context.

Each visitor is shown one page ``k`` and buys with probability ``p_k``; a purchase earns the page's
profit. The reward of a visit and its mean (the ``mu_k`` of notes §2.1) are::

    r = profit_k * Bernoulli(p_k),        mu_k = p_k * profit_k.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from sdm_core.envs.checks import check_arm, check_n_pages, check_profits, read_only
from sdm_core.envs.draws import profit_if_bought
from sdm_core.learner import FloatArray

#: Ranges :meth:`LandingPages.random` draws purchase probabilities and profits from. Profits are in
#: units of the largest order, so rewards lie in [0, 1] as UCB's bound (notes §2.1.2) assumes.
P_RANGE = (0.05, 0.5)
PROFIT_RANGE = (0.2, 1.0)


@dataclass(frozen=True, eq=False)
class LandingPages:
    """K landing pages with purchase probabilities ``p`` and profits per purchase (notes §2.1).

    Parameters:
        p: purchase probability of each page, each in [0, 1].
        profits: profit of a purchase on each page, each non-negative; same length as ``p``.

    Build one with known means by :meth:`bernoulli` (profit 1) or draw one by :meth:`random`.
    There is no context: :meth:`sample_context` returns ``None`` and every other method expects
    ``None`` as its context.

    Example:
        >>> import numpy as np
        >>> env = LandingPages(p=np.array([0.5, 0.2]), profits=np.array([1.0, 4.0]))
        >>> env.expected_rewards(None).tolist()
        [0.5, 0.8]
        >>> env.sample_reward(None, 1, np.random.default_rng(0)) in (0.0, 4.0)
        True
    """

    p: FloatArray
    profits: FloatArray

    def __post_init__(self) -> None:
        p = read_only(self.p, "p", ndim=1)
        if p.size == 0:
            raise ValueError("need at least one page, got an empty p")
        if np.any((p < 0.0) | (p > 1.0)):
            raise ValueError(f"purchase probabilities p must lie in [0, 1], got {p.tolist()}")
        object.__setattr__(self, "p", p)
        object.__setattr__(self, "profits", check_profits(self.profits, n_arms=p.size))

    @classmethod
    def random(cls, n_pages: int = 5, seed: int = 0) -> LandingPages:
        """Pages with ``p ~ U(0.05, 0.5)`` and ``profit ~ U(0.2, 1)``, drawn from ``seed``.

        Parameters:
            n_pages: number of pages ``K``.
            seed: seed of this instance's parameters (not of the rewards).

        Example:
            >>> env = LandingPages.random(n_pages=3, seed=1)
            >>> env.n_arms, bool(np.all(env.means <= 1.0))
            (3, True)
        """
        n_pages = check_n_pages(n_pages)
        rng = np.random.default_rng(seed)
        p = rng.uniform(*P_RANGE, size=n_pages)
        profits = rng.uniform(*PROFIT_RANGE, size=n_pages)
        return cls(p=p, profits=profits)

    @classmethod
    def bernoulli(cls, means: Sequence[float] | ArrayLike) -> LandingPages:
        """A Bernoulli bandit: page ``k`` pays 1 with probability ``means[k]`` (known gaps).

        Parameters:
            means: the mean reward ``mu_k`` of each page, each in [0, 1].

        Example:
            >>> LandingPages.bernoulli([0.5, 0.4, 0.3]).means.tolist()
            [0.5, 0.4, 0.3]
        """
        p = np.asarray(means, dtype=np.float64)
        return cls(p=p, profits=np.ones(p.shape))

    @property
    def n_arms(self) -> int:
        return int(self.p.size)

    @property
    def context_shape(self) -> None:
        return None

    @property
    def means(self) -> FloatArray:
        """The mean reward ``mu_k = p_k * profit_k`` of each page (notes §2.1)."""
        means: FloatArray = self.p * self.profits
        return means

    def sample_context(self, rng: np.random.Generator) -> None:
        """No context: the landing-page bandit of notes §2.1 ignores who visits."""
        return None

    def expected_rewards(self, context: FloatArray | None) -> FloatArray:
        """The mean reward of every page; ``context`` must be ``None``."""
        self._check_no_context(context)
        return self.means

    def sample_reward(
        self, context: FloatArray | None, arm: int, rng: np.random.Generator
    ) -> float:
        """``profit_arm * Bernoulli(p_arm)`` for one visitor shown page ``arm``."""
        self._check_no_context(context)
        arm = check_arm(arm, self.n_arms)
        return profit_if_bought(self.profits[arm], self.p[arm], rng)

    @staticmethod
    def _check_no_context(context: FloatArray | None) -> None:
        if context is not None:
            raise ValueError(
                f"LandingPages has no context (context_shape None): pass None, got {context!r}"
            )
