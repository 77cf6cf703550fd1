"""Pages described by features, one shared linear model (notes §2.2.1; Li et al. 2010).

In Li et al.'s LinUCB the context ``x_{t,k}`` of arm ``k`` holds features of the action as well as
of the user (notes §2.2.1). Here page ``k`` has a fixed feature vector ``z_k`` of ``PAGE_DIM = 6``
coordinates (:data:`PAGE_FEATURE_NAMES`)::

    index  name                                feature
    0      bias                                always 1
    1-3    category=electronics|fashion|home   one-hot
    4      premium                             price level in [0, 1]
    5      discount                            1 if the page shows a discount, else 0

and the context of page ``k`` for the visitor vector ``x_t`` of :mod:`sdm_core.envs.visitors` is
``x_{t,k} = vec(outer(x_t, z_k))`` (row-major: coordinate ``i * PAGE_DIM + j`` is ``x_i z_j``), of
dimension ``CONTEXT_DIM * PAGE_DIM = 78``. One weight vector ``theta_star`` serves all pages::

    p = theta_star . x_{t,k} = x_t^T W z_k,    W = theta_star.reshape(CONTEXT_DIM, PAGE_DIM),

so ``W[i, j]`` is how much visitor feature ``i`` likes page feature ``j``, and the reward is
``profit_k * Bernoulli(p)``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from sdm_core.envs.checks import (
    check_arm,
    check_context,
    check_n_pages,
    check_number,
    check_profits,
    read_only,
)
from sdm_core.envs.draws import profit_if_bought, segment_weights
from sdm_core.envs.visitors import (
    CONTEXT_DIM,
    FEATURE_NAMES,
    FEATURE_SLICES,
    P_FLOOR,
    Visitor,
    all_visitors,
    context_gap,
    encode,
    linear_score_range,
    sample_visitor,
)
from sdm_core.learner import FloatArray

CATEGORIES = ("electronics", "fashion", "home")
#: The features a page dict must have, exactly.
PAGE_FEATURES = ("category", "premium", "discount")
#: The name of each coordinate of a page vector ``z_k``.
PAGE_FEATURE_NAMES: tuple[str, ...] = (
    "bias",
    *(f"category={value}" for value in CATEGORIES),
    "premium",
    "discount",
)
PAGE_DIM = len(PAGE_FEATURE_NAMES)
PAGE_SLICES: dict[str, slice] = {
    "bias": slice(0, 1),
    "category": slice(1, 4),
    "premium": slice(4, 5),
    "discount": slice(5, 6),
}
#: The cap of each block ``W[visitor group, page group]`` in :meth:`PageFeatures.random`; blocks
#: not listed are 0 and ``W[bias, bias] = 0.01``, so ``0.01 + sum(caps) = 0.95`` bounds ``p``.
BLOCK_CAPS: dict[tuple[str, str], float] = {
    ("bias", "category"): 0.03,
    ("bias", "discount"): 0.03,
    ("gender", "category"): 0.18,
    ("country", "category"): 0.20,
    ("daypart", "category"): 0.18,
    ("age", "premium"): 0.15,
    ("device", "discount"): 0.12,
    ("age", "bias"): 0.01,
    ("gender", "bias"): 0.01,
    ("country", "bias"): 0.01,
    ("daypart", "bias"): 0.01,
    ("device", "bias"): 0.01,
}


def encode_page(features: Mapping[str, object]) -> FloatArray:
    """The page vector ``z`` of shape ``(PAGE_DIM,)`` (encoding in the module docstring).

    Parameters:
        features: exactly ``category`` (one of :data:`CATEGORIES`), ``premium`` (a number in
            [0, 1]) and ``discount`` (a bool).

    Example:
        >>> encode_page({"category": "fashion", "premium": 0.25, "discount": True}).tolist()
        [1.0, 0.0, 1.0, 0.0, 0.25, 1.0]
    """
    if sorted(features) != sorted(PAGE_FEATURES):
        raise ValueError(
            f"a page needs exactly the features {', '.join(PAGE_FEATURES)}, got {sorted(features)}"
        )
    category, premium, discount = (features[name] for name in PAGE_FEATURES)
    if not isinstance(category, str) or category not in CATEGORIES:
        raise ValueError(f"unknown category {category!r}; expected one of {list(CATEGORIES)}")
    premium_level = check_number(premium, "premium", 0.0, 1.0)
    if not isinstance(discount, bool | np.bool_):
        raise ValueError(f"discount must be a bool, got {discount!r}")
    z = np.zeros(PAGE_DIM)
    z[0] = 1.0
    z[PAGE_SLICES["category"].start + CATEGORIES.index(category)] = 1.0
    z[PAGE_SLICES["premium"].start] = premium_level
    z[PAGE_SLICES["discount"].start] = float(discount)
    return z


@dataclass(frozen=True, eq=False)
class PageFeatures:
    """Pages with features ``z_k`` and one shared linear purchase model (notes §2.2.1).

    Parameters:
        theta_star: the shared weights, shape ``(CONTEXT_DIM * PAGE_DIM,)``; ``theta_star .
            x_{t,k}`` must lie in [0, 1] for every visitor and page (checked exactly).
        pages: the feature vector ``z_k`` of each page, shape ``(K, PAGE_DIM)`` (see
            :func:`encode_page`).
        profits: profit of a purchase on each page, shape ``(K,)``, non-negative.

    The context is ``x_{t,k} = vec(outer(x_t, z_k))`` for every page, shape ``(K, 78)``; the
    expected reward of page ``k`` is ``profit_k * theta_star . x_{t,k}``. Draw an instance with
    :meth:`random`.

    Example:
        >>> env = PageFeatures.random(n_pages=4, seed=0)
        >>> contexts = env.sample_context(np.random.default_rng(0))
        >>> contexts.shape, env.context_shape
        ((4, 78), (4, 78))
        >>> bool(np.allclose(env.expected_rewards(contexts), contexts @ env.theta_star))
        True
    """

    theta_star: FloatArray
    pages: FloatArray
    profits: FloatArray

    def __post_init__(self) -> None:
        theta_star = read_only(self.theta_star, "theta_star", ndim=1)
        if theta_star.shape != (CONTEXT_DIM * PAGE_DIM,):
            raise ValueError(
                f"theta_star must have shape ({CONTEXT_DIM * PAGE_DIM},), got {theta_star.shape}"
            )
        pages = read_only(self.pages, "pages", ndim=2)
        if pages.shape[0] < 1 or pages.shape[1] != PAGE_DIM:
            raise ValueError(f"pages must have shape (K, {PAGE_DIM}), got {pages.shape}")
        # Page k's purchase probability is linear in the visitor, with weights W z_k.
        low, high = linear_score_range(pages @ theta_star.reshape(CONTEXT_DIM, PAGE_DIM).T)
        if low.min() < 0.0 or high.max() > 1.0:
            raise ValueError(
                "theta_star . x_{t,k} is a probability and must lie in [0, 1] for every visitor "
                f"and page; it ranges over [{low.min():.3g}, {high.max():.3g}]"
            )
        object.__setattr__(self, "theta_star", theta_star)
        object.__setattr__(self, "pages", pages)
        object.__setattr__(self, "profits", check_profits(self.profits, n_arms=pages.shape[0]))

    @classmethod
    def random(
        cls, n_pages: int = 5, seed: int = 0, profits: ArrayLike | None = None
    ) -> PageFeatures:
        """Pages and shared weights drawn from ``seed``, with a best page that varies by visitor.

        Categories are spread over the pages (all three appear once ``K >= 3``), premium level
        ``~ U(0, 1)`` and discount a fair coin. In ``W`` each visitor segment favours one
        category (gender, country, daypart), older or younger visitors favour premium pages, and
        one device favours discounts. ``W >= 0``, ``W[bias, bias] = 0.01`` and each block of
        :data:`BLOCK_CAPS` lies in ``[0, cap]``; a visitor has at most one non-zero coordinate in
        each group, in [0, 1], and so has a page, so each block adds a term in ``[0, cap]`` to
        ``x_t^T W z_k`` and ``p`` lies in ``[0.01, 0.01 + sum(caps)] = [0.01, 0.95]``.

        Parameters:
            n_pages: number of pages ``K``.
            seed: seed of this instance's pages and weights (not of the visitors or rewards).
            profits: profit of a purchase on each page; 1.0 for every page by default.

        Example:
            >>> env = PageFeatures.random(n_pages=5, seed=0)
            >>> env.pages.shape
            (5, 6)
        """
        n_pages = check_n_pages(n_pages)
        rng = np.random.default_rng(seed)
        W = np.zeros((CONTEXT_DIM, PAGE_DIM))
        W[0, 0] = P_FLOOR
        for (visitor_group, page_group), cap in BLOCK_CAPS.items():
            rows, columns = FEATURE_SLICES[visitor_group], PAGE_SLICES[page_group]
            W[rows, columns] = segment_weights(
                rng, rows.stop - rows.start, columns.stop - columns.start, cap
            )
        categories = rng.permutation(len(CATEGORIES))[np.arange(n_pages) % len(CATEGORIES)]
        premiums = rng.uniform(0.0, 1.0, size=n_pages)
        discounts = rng.random(n_pages) < 0.5
        pages = np.array(
            [
                encode_page({"category": CATEGORIES[c], "premium": float(q), "discount": bool(d)})
                for c, q, d in zip(categories, premiums, discounts, strict=True)
            ]
        )
        return cls(
            theta_star=W.ravel(),
            pages=pages,
            profits=np.ones(n_pages) if profits is None else np.asarray(profits, dtype=float),
        )

    @property
    def n_arms(self) -> int:
        return int(self.pages.shape[0])

    @property
    def context_dim(self) -> int:
        return CONTEXT_DIM * PAGE_DIM

    @property
    def context_shape(self) -> tuple[int, ...]:
        return (self.n_arms, self.context_dim)

    @property
    def feature_names(self) -> tuple[str, ...]:
        """The name of each coordinate of ``x_{t,k}``: ``"<visitor feature>*<page feature>"``."""
        return tuple(f"{v}*{z}" for v in FEATURE_NAMES for z in PAGE_FEATURE_NAMES)

    def sample_visitor(self, rng: np.random.Generator) -> Visitor:
        """One visitor as a dict of named features (see :func:`~.visitors.sample_visitor`)."""
        return sample_visitor(rng)

    def contexts(self, features: Mapping[str, object]) -> FloatArray:
        """``vec(outer(x_t, z_k))`` for every page ``k``, shape ``(K, 78)``, of a visitor dict."""
        return self._contexts(encode(features))

    def sample_context(self, rng: np.random.Generator) -> FloatArray:
        """The per-page contexts of the next visitor: ``contexts(sample_visitor(rng))``."""
        return self.contexts(sample_visitor(rng))

    def purchase_probabilities(self, context: FloatArray | None) -> FloatArray:
        """``theta_star . x_{t,k}`` for every page ``k``, shape ``(K,)``."""
        p: FloatArray = check_context(context, self.context_shape) @ self.theta_star
        return p

    def expected_rewards(self, context: FloatArray | None) -> FloatArray:
        """``profit_k * theta_star . x_{t,k}`` for every page ``k``, shape ``(K,)``."""
        rewards: FloatArray = self.profits * self.purchase_probabilities(context)
        return rewards

    def sample_reward(
        self, context: FloatArray | None, arm: int, rng: np.random.Generator
    ) -> float:
        """``profit_arm * Bernoulli(theta_star . x_{t,arm})``."""
        p = self.purchase_probabilities(context)
        arm = check_arm(arm, self.n_arms)
        return profit_if_bought(self.profits[arm], p[arm], rng)

    def context_gap(self) -> float:
        """The exact per-round loss of the best single page against the per-visitor best page.

        See :func:`~.visitors.context_gap`; computed over :func:`~.visitors.all_visitors`.
        """
        X, weights = all_visitors()
        W = self.theta_star.reshape(CONTEXT_DIM, PAGE_DIM)
        return context_gap(self.profits * (X @ W @ self.pages.T), weights)

    def _contexts(self, x: FloatArray) -> FloatArray:
        outer: FloatArray = x[None, :, None] * self.pages[:, None, :]
        return outer.reshape(self.n_arms, CONTEXT_DIM * PAGE_DIM)
