"""Contextual visitors of the landing-page example (notes §2.2): who visits changes what sells.

A visitor is a flat dict of named features, ``{"age": 31, "gender": "f", "country": "fr",
"hour": 14, "device": "mobile"}``, and the same visitor as a vector ``x`` of ``CONTEXT_DIM = 13``
coordinates by this fixed encoding (:data:`FEATURE_NAMES` names each coordinate)::

    index  name                feature
    0      bias                always 1
    1      age                 (age - 18) / 62, so ages 18..80 map onto [0, 1]
    2-3    gender=f|m          one-hot
    4-6    country=us|fr|in    one-hot
    7-10   daypart=night|morning|afternoon|evening
                               one-hot of the hour's 6-hour bucket: [0, 6), [6, 12), [12, 18),
                               [18, 24)
    11-12  device=mobile|desktop
                               one-hot

Every one-hot group sums to 1, like the bias, so the coordinates are collinear; ridge regression
(LinUCB's ``lam > 0``, notes §2.2.1 Eq. 5) is unaffected.

:class:`ContextualVisitors` gives each page ``k`` a weight vector ``theta_k``; a visitor ``x``
shown page ``k`` buys with probability ``p = theta_k . x`` (``link="linear"``, the model LinUCB
assumes) or ``p = sigmoid(theta_k . x)`` (``link="logistic"``), and the reward is
``profit_k * Bernoulli(p)``.
"""

from __future__ import annotations

import bisect
import itertools
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cache
from typing import Literal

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
from sdm_core.learner import FloatArray

Link = Literal["linear", "logistic"]
LINKS: tuple[Link, ...] = ("linear", "logistic")
#: A visitor as a flat dict of named features (see the module docstring).
Visitor = dict[str, int | str]

AGE_RANGE = (18, 80)
GENDERS = ("f", "m")
COUNTRIES = ("us", "fr", "in")
DAYPARTS = ("night", "morning", "afternoon", "evening")
HOURS_PER_DAYPART = 6
DEVICES = ("mobile", "desktop")
#: The features a visitor dict must have, exactly.
FEATURES = ("age", "gender", "country", "hour", "device")
_VOCABULARIES = {"gender": GENDERS, "country": COUNTRIES, "device": DEVICES}

#: The name of each coordinate of the visitor vector.
FEATURE_NAMES: tuple[str, ...] = (
    "bias",
    "age",
    *(f"gender={value}" for value in GENDERS),
    *(f"country={value}" for value in COUNTRIES),
    *(f"daypart={value}" for value in DAYPARTS),
    *(f"device={value}" for value in DEVICES),
)
CONTEXT_DIM = len(FEATURE_NAMES)
#: The coordinates of each feature group of the visitor vector.
FEATURE_SLICES: dict[str, slice] = {
    "bias": slice(0, 1),
    "age": slice(1, 2),
    "gender": slice(2, 4),
    "country": slice(4, 7),
    "daypart": slice(7, 11),
    "device": slice(11, 13),
}
_ONE_HOT = ("gender", "country", "daypart", "device")

# The population :func:`sample_visitor` draws from: age uniform on 18..80, the categorical
# features independent with these probabilities, more visits in the evening than at night.
GENDER_P = (0.5, 0.5)
COUNTRY_P = (0.5, 0.3, 0.2)
DEVICE_P = (0.6, 0.4)
_HOUR_WEIGHTS = (1, 1, 1, 1, 1, 2, 3, 4, 5, 5, 5, 6, 6, 5, 5, 5, 6, 7, 8, 9, 9, 7, 4, 2)
HOUR_P = tuple(weight / sum(_HOUR_WEIGHTS) for weight in _HOUR_WEIGHTS)

#: The purchase-probability floor and the cap of each feature's effect on it, as drawn by
#: ``ContextualVisitors.random``: ``0.01 + sum(caps) = 0.95`` bounds the linear probability.
P_FLOOR = 0.01
EFFECT_CAPS = {"age": 0.18, "gender": 0.14, "country": 0.22, "daypart": 0.22, "device": 0.18}
#: The logistic instance squashes the linear scores ``s`` as ``sigmoid(6 (s - 1/2))``.
LOGIT_SCALE = 6.0


def _cdf(p: tuple[float, ...]) -> tuple[float, ...]:
    # The last entry is exactly 1 so that a uniform u in [0, 1) always falls inside.
    return (*itertools.accumulate(p[:-1]), 1.0)


_GENDER_CDF, _COUNTRY_CDF, _DEVICE_CDF, _HOUR_CDF = map(
    _cdf, (GENDER_P, COUNTRY_P, DEVICE_P, HOUR_P)
)


def sample_visitor(rng: np.random.Generator) -> Visitor:
    """One visitor of the population, as a dict of named features (notes §2.2).

    Parameters:
        rng: the source of randomness (five uniform draws per visitor).

    Example:
        >>> visitor = sample_visitor(np.random.default_rng(0))
        >>> sorted(visitor)
        ['age', 'country', 'device', 'gender', 'hour']
    """
    u_age, u_gender, u_country, u_hour, u_device = rng.random(5)
    n_ages = AGE_RANGE[1] - AGE_RANGE[0] + 1
    return {
        "age": AGE_RANGE[0] + int(u_age * n_ages),
        "gender": GENDERS[bisect.bisect_right(_GENDER_CDF, u_gender)],
        "country": COUNTRIES[bisect.bisect_right(_COUNTRY_CDF, u_country)],
        "hour": bisect.bisect_right(_HOUR_CDF, u_hour),
        "device": DEVICES[bisect.bisect_right(_DEVICE_CDF, u_device)],
    }


def daypart(hour: float) -> str:
    """The 6-hour bucket of ``hour`` in [0, 24): night, morning, afternoon or evening.

    Example:
        >>> daypart(5), daypart(6), daypart(23.5)
        ('night', 'morning', 'evening')
    """
    return DAYPARTS[_daypart_index(hour)]


def _daypart_index(hour: object) -> int:
    return int(check_number(hour, "hour", 0.0, 24.0, upper_open=True) // HOURS_PER_DAYPART)


def encode(features: Mapping[str, object]) -> FloatArray:
    """The visitor vector ``x`` of shape ``(CONTEXT_DIM,)`` (encoding in the module docstring).

    Parameters:
        features: exactly the features of :data:`FEATURES`; age in [18, 80], hour in [0, 24),
            gender, country and device from their fixed vocabularies.

    Raises ValueError naming the feature for a missing or unknown feature, an unknown category or
    an out-of-range number.

    Example:
        >>> x = encode({"age": 49, "gender": "f", "country": "fr", "hour": 20, "device": "mobile"})
        >>> [name for name, value in zip(FEATURE_NAMES, x) if value == 1.0]
        ['bias', 'gender=f', 'country=fr', 'daypart=evening', 'device=mobile']
        >>> float(x[FEATURE_NAMES.index("age")])
        0.5
    """
    missing = [name for name in FEATURES if name not in features]
    unknown = sorted(str(name) for name in features if name not in FEATURES)
    if missing or unknown:
        raise ValueError(
            f"a visitor needs exactly the features {', '.join(FEATURES)}; "
            f"missing: {missing or 'none'}, unknown: {unknown or 'none'}"
        )
    x = np.zeros(CONTEXT_DIM)
    x[0] = 1.0
    age = check_number(features["age"], "age", *AGE_RANGE)
    x[1] = (age - AGE_RANGE[0]) / (AGE_RANGE[1] - AGE_RANGE[0])
    for name, vocabulary in _VOCABULARIES.items():
        value = features[name]
        if not isinstance(value, str) or value not in vocabulary:
            raise ValueError(f"unknown {name} {value!r}; expected one of {list(vocabulary)}")
        x[FEATURE_SLICES[name].start + vocabulary.index(value)] = 1.0
    x[FEATURE_SLICES["daypart"].start + _daypart_index(features["hour"])] = 1.0
    return x


@cache
def _population() -> tuple[FloatArray, FloatArray]:
    ages = range(AGE_RANGE[0], AGE_RANGE[1] + 1)
    # All hours of a daypart encode alike, so one hour stands for its bucket.
    hours = [
        range(part * HOURS_PER_DAYPART, (part + 1) * HOURS_PER_DAYPART)
        for part in range(len(DAYPARTS))
    ]
    dayparts = [(bucket[0], sum(HOUR_P[hour] for hour in bucket)) for bucket in hours]
    rows, weights = [], []
    for age, (gender, p_g), (country, p_c), (hour, p_h), (device, p_d) in itertools.product(
        ages,
        zip(GENDERS, GENDER_P, strict=True),
        zip(COUNTRIES, COUNTRY_P, strict=True),
        dayparts,
        zip(DEVICES, DEVICE_P, strict=True),
    ):
        visitor = {"age": age, "gender": gender, "country": country, "hour": hour}
        rows.append(encode({**visitor, "device": device}))
        weights.append(p_g * p_c * p_h * p_d / len(ages))
    return read_only(rows, "visitors", ndim=2), read_only(weights, "weights", ndim=1)


def all_visitors() -> tuple[FloatArray, FloatArray]:
    """Every distinct visitor vector and its probability under :func:`sample_visitor`.

    Returns ``(X, weights)``: ``X`` of shape ``(N, CONTEXT_DIM)`` (N = 3024 vectors) and weights
    summing to 1, so ``weights @ f(X)`` is the exact mean of ``f`` over visitors.

    Example:
        >>> X, weights = all_visitors()
        >>> X.shape, round(float(weights.sum()), 12)
        ((3024, 13), 1.0)
    """
    return _population()


def context_gap(expected: FloatArray, weights: FloatArray) -> float:
    """How much a context-free policy loses per round: ``E_x[max_k mu_k(x)] - max_k E_x[mu_k(x)]``.

    The per-visitor oracle of notes §2.2 earns ``E_x[max_k mu_k(x)]`` per round. A policy that
    ignores the visitor picks its page independently of ``x_t`` and so earns at most
    ``max_k E_x[mu_k(x)]``, what the best single page earns. Its contextual regret (notes §2.2)
    is therefore at least this gap times T: a context-free bandit such as UCB (notes §2.1.2)
    suffers linear regret however well it learns.

    Parameters:
        expected: expected reward of every page for every visitor, shape ``(N, K)``.
        weights: probability of each visitor, shape ``(N,)``, summing to 1.

    Example:
        >>> context_gap(np.array([[1.0, 0.0], [0.0, 1.0]]), np.array([0.5, 0.5]))
        0.5
    """
    return float(weights @ expected.max(axis=1) - (weights @ expected).max())


def linear_score_range(theta: FloatArray) -> tuple[FloatArray, FloatArray]:
    """The exact minimum and maximum of ``theta_k . x`` over all encodable visitors ``x``.

    The score is the bias weight plus ``age * w_age`` (age in [0, 1]) plus one weight of each
    one-hot group; the groups vary independently, so the extremes add up group by group.

    Parameters:
        theta: weights, shape ``(K, CONTEXT_DIM)``.

    Example:
        >>> low, high = linear_score_range(np.ones((1, CONTEXT_DIM)))
        >>> low.tolist(), high.tolist()
        ([5.0], [6.0])
    """
    w_age = theta[:, FEATURE_SLICES["age"].start]
    low = theta[:, 0] + np.minimum(w_age, 0.0)
    high = theta[:, 0] + np.maximum(w_age, 0.0)
    for name in _ONE_HOT:
        block = theta[:, FEATURE_SLICES[name]]
        low = low + block.min(axis=1)
        high = high + block.max(axis=1)
    return low, high


def _sigmoid(z: FloatArray) -> FloatArray:
    # tanh form: no overflow for large |z|.
    p: FloatArray = 0.5 * (1.0 + np.tanh(0.5 * z))
    return p


@dataclass(frozen=True, eq=False)
class ContextualVisitors:
    """Landing pages whose purchase probability depends on the visitor (notes §2.2).

    Parameters:
        theta: weights ``theta_k`` of each page, shape ``(K, CONTEXT_DIM)``, in probability
            units for ``link="linear"`` (then ``theta_k . x`` must lie in [0, 1] for every
            visitor, checked exactly) and in logits for ``link="logistic"``.
        profits: profit of a purchase on each page, shape ``(K,)``, non-negative.
        link: ``"linear"`` (``p = theta_k . x``, LinUCB's model) or ``"logistic"``
            (``p = sigmoid(theta_k . x)``, which LinUCB only approximates).

    The context is the visitor vector of :func:`encode`, shape ``(CONTEXT_DIM,)``; the expected
    reward of page ``k`` is ``profit_k * p_k(x)``. Draw an instance with :meth:`random`.

    Example:
        >>> env = ContextualVisitors.random(n_pages=3, seed=0)
        >>> rng = np.random.default_rng(0)
        >>> x = env.sample_context(rng)
        >>> x.shape, env.expected_rewards(x).shape
        ((13,), (3,))
        >>> bool(np.allclose(env.expected_rewards(x), env.profits * (env.theta @ x)))
        True
    """

    theta: FloatArray
    profits: FloatArray
    link: Link = "linear"

    def __post_init__(self) -> None:
        theta = read_only(self.theta, "theta", ndim=2)
        if theta.shape[0] < 1 or theta.shape[1] != CONTEXT_DIM:
            raise ValueError(f"theta must have shape (K, {CONTEXT_DIM}), got {theta.shape}")
        if self.link not in LINKS:
            raise ValueError(f"unknown link {self.link!r}; expected one of {list(LINKS)}")
        if self.link == "linear":
            low, high = linear_score_range(theta)
            if low.min() < 0.0 or high.max() > 1.0:
                raise ValueError(
                    "with link='linear', theta_k . x is a probability and must lie in [0, 1] for "
                    f"every visitor; it ranges over [{low.min():.3g}, {high.max():.3g}]"
                )
        object.__setattr__(self, "theta", theta)
        object.__setattr__(self, "profits", check_profits(self.profits, n_arms=theta.shape[0]))

    @classmethod
    def random(
        cls,
        n_pages: int = 5,
        seed: int = 0,
        link: Link = "linear",
        profits: ArrayLike | None = None,
    ) -> ContextualVisitors:
        """Pages that each suit a different segment of visitors, drawn from ``seed``.

        Each page favours one value of every feature (older or younger visitors, one gender,
        country, daypart and device), with favourites spread over the pages, so the best page
        differs between visitors. The linear probability is, for every possible visitor::

            theta_k . x = 0.01 + age term + one weight per categorical feature  in [0.01, 0.95]

        because each categorical weight lies in ``[0, cap]``, the age term lies in ``[0, cap]``
        too (a younger-leaning page has ``w_age < 0`` and its bias raised by ``-w_age``), and the
        caps of :data:`EFFECT_CAPS` sum to 0.94. The logistic instance uses the same scores ``s``
        as ``sigmoid(6 (s - 1/2))``, in [0.05, 0.94].

        Parameters:
            n_pages: number of pages ``K``.
            seed: seed of this instance's weights (not of the visitors or rewards).
            link: ``"linear"`` or ``"logistic"``.
            profits: profit of a purchase on each page; 1.0 for every page by default.

        Example:
            >>> env = ContextualVisitors.random(n_pages=5, seed=0)
            >>> low, high = linear_score_range(env.theta)
            >>> bool(low.min() >= 0.01 and high.max() <= 0.95)
            True
        """
        n_pages = check_n_pages(n_pages)
        rng = np.random.default_rng(seed)
        theta = np.zeros((n_pages, CONTEXT_DIM))
        older, younger = segment_weights(rng, n_pages, 2, EFFECT_CAPS["age"]).T
        w_age = older - younger
        theta[:, FEATURE_SLICES["age"]] = w_age[:, None]
        theta[:, 0] = P_FLOOR + np.maximum(-w_age, 0.0)
        for name in _ONE_HOT:
            columns = FEATURE_SLICES[name]
            n_values = columns.stop - columns.start
            theta[:, columns] = segment_weights(rng, n_pages, n_values, EFFECT_CAPS[name])
        if link == "logistic":
            theta = LOGIT_SCALE * theta
            theta[:, 0] -= LOGIT_SCALE / 2.0
        return cls(
            theta=theta,
            profits=np.ones(n_pages) if profits is None else np.asarray(profits, dtype=float),
            link=link,
        )

    @property
    def n_arms(self) -> int:
        return int(self.theta.shape[0])

    @property
    def context_shape(self) -> tuple[int, ...]:
        return (CONTEXT_DIM,)

    @property
    def context_dim(self) -> int:
        return CONTEXT_DIM

    @property
    def feature_names(self) -> tuple[str, ...]:
        """The name of each coordinate of the context vector."""
        return FEATURE_NAMES

    def sample_visitor(self, rng: np.random.Generator) -> Visitor:
        """One visitor as a dict of named features (see :func:`sample_visitor`)."""
        return sample_visitor(rng)

    def encode(self, features: Mapping[str, object]) -> FloatArray:
        """The context vector of a visitor dict (see :func:`encode`)."""
        return encode(features)

    def sample_context(self, rng: np.random.Generator) -> FloatArray:
        """``encode(sample_visitor(rng))``: the next visitor's vector, shape ``(CONTEXT_DIM,)``."""
        return encode(sample_visitor(rng))

    def purchase_probabilities(self, context: FloatArray | None) -> FloatArray:
        """The probability that the visitor ``context`` buys on each page, shape ``(K,)``."""
        return self._probabilities(check_context(context, self.context_shape))

    def expected_rewards(self, context: FloatArray | None) -> FloatArray:
        """``profit_k * p_k(x)`` for every page ``k``, shape ``(K,)``."""
        rewards: FloatArray = self.profits * self.purchase_probabilities(context)
        return rewards

    def sample_reward(
        self, context: FloatArray | None, arm: int, rng: np.random.Generator
    ) -> float:
        """``profit_arm * Bernoulli(p_arm(x))`` for the visitor ``context`` shown page ``arm``."""
        p = self.purchase_probabilities(context)
        arm = check_arm(arm, self.n_arms)
        return profit_if_bought(self.profits[arm], p[arm], rng)

    def context_gap(self) -> float:
        """The exact per-round loss of the best single page against the per-visitor best page.

        See :func:`context_gap`; computed over :func:`all_visitors`.
        """
        X, weights = all_visitors()
        return context_gap(self.profits * self._probabilities(X), weights)

    def _probabilities(self, X: FloatArray) -> FloatArray:
        scores: FloatArray = X @ self.theta.T
        return scores if self.link == "linear" else _sigmoid(scores)
