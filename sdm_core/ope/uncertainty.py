"""How far to trust an offline estimate: the intervals and the effective sample size that every
estimator of :mod:`sdm_core.ope` reports, accumulated in one pass, chunk by chunk.

An estimator here is a function of means of per-unit contributions (a unit is an event, a
matched event in replay, a session for the sequential estimators). Two intervals, both at 95%:

- normal: ``V +- 1.96 se`` with ``se = sqrt(var / n)`` the standard error of the mean of the
  contributions, whose mean and covariance are merged block by block (Chan, Golub and LeVeque
  1979). An estimator that is a ratio of means gets its ``var`` by the delta method.
- bootstrap: the percentile interval of the Poisson bootstrap (Hanley and MacGibbon 2006;
  Chamandy et al. 2012). Each unit ``i`` gets an independent Poisson(1) weight ``z_ib`` in each
  replicate ``b``; a replicate's estimate is the estimator applied to the weighted means
  ``sum_i z_ib X_i / sum_i z_ib``. Unlike resampling ``n`` of ``n``, this needs no pass knowing
  ``n`` and streams in ``O(replicates)`` memory. ``z_ib`` is a function of the seed, a stable
  key of the unit (its position in the log, or a hash of its session id) and ``b`` only, so the
  interval does not depend on how the log is cut into chunks, nor, with keys that are ids, on
  the order of the units.

The effective sample size of importance weights ``w_i`` is Kong's (1992)
``(sum w)^2 / sum w^2``.

References:
    Tony F. Chan, Gene H. Golub and Randall J. LeVeque. "Updating formulae and a pairwise algorithm
    for computing sample variances." Stanford technical report, 1979.
    James A. Hanley and Brenda MacGibbon. "Creating non-parametric bootstrap samples using Poisson
    frequencies." Computer Methods and Programs in Biomedicine, 2006.
    Nicholas Chamandy, Omkar Muralidharan, Amir Najmi and Siddartha Naidu. "Estimating Uncertainty
    for Massive Data Streams." Google technical report, 2012.
    Guy L. Steele, Doug Lea and Christine H. Flood. "Fast splittable pseudorandom number
    generators." OOPSLA 2014 (SplitMix64).
    Augustine Kong. "A note on importance sampling using standardized weights." Technical report
    348, University of Chicago, 1992.

>>> bootstrap = PoissonBootstrap(replicates=1000, columns=1, seed=0)
>>> bootstrap.add(np.full((5000, 1), 2.0), np.arange(5000, dtype=np.uint64))
>>> bool(np.allclose(bootstrap.means(), 2.0))  # every replicate's mean of a constant
True
>>> round(float(bootstrap.weights.mean()) / 5000, 2)  # E[z] = 1
1.0
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray

from sdm_core.learner import (
    Z_95,  # the library's one normal quantile
    FloatArray,
)
from sdm_core.ope.hashing import seeded, splitmix64
from sdm_core.ope.numerics import thin_matmul

#: The effective sample size below which an estimate is flagged: this share of ``n`` (or the
#: estimator's own floor, whichever is larger).
ESS_SHARE = 0.01

#: SplitMix64's increment (the golden ratio): consecutive words of one unit's stream.
_GOLDEN = np.uint64(0x9E3779B97F4A7C15)


def check_bootstrap(bootstrap: int) -> None:
    """A ValueError unless ``bootstrap``, a number of replicates, is a non-negative integer."""
    if isinstance(bootstrap, bool) or not isinstance(bootstrap, int) or bootstrap < 0:
        raise ValueError(f"bootstrap must be a non-negative integer, got {bootstrap!r}")


def standard_error(variance: float, n: int) -> float:
    """``sqrt(variance / n)``, the standard error of a mean of ``n`` contributions; NaN below 2."""
    return math.sqrt(variance / n) if n >= 2 else math.nan


def normal_interval(value: float, se: float) -> tuple[float, float]:
    """``value +- 1.96 se``."""
    return value - Z_95 * se, value + Z_95 * se


def percentile_interval(replicates: FloatArray) -> tuple[float, float]:
    """The 2.5% and 97.5% percentiles of the finite replicates (NaN if there are none: a
    replicate whose units all drew weight 0 has no estimate)."""
    finite = replicates[np.isfinite(replicates)]
    if not finite.size:
        return math.nan, math.nan
    low, high = np.percentile(finite, [2.5, 97.5])
    return float(low), float(high)


def effective_sample_size(sum_w: float, sum_w2: float) -> float:
    """Kong's ``(sum w)^2 / sum w^2`` of importance weights; 0 without any weight."""
    return sum_w**2 / sum_w2 if sum_w2 > 0.0 else 0.0


def ess_warning(ess: float, n: int, units: str, floor: float) -> str | None:
    """The warning for an effective sample size below ``floor``, or below :data:`ESS_SHARE`
    of the ``n`` ``units`` (events, sessions); None for one above both."""
    if ess >= max(floor, ESS_SHARE * n):
        return None
    return (
        f"The effective sample size is only {ess:.1f} of {n} {units}: a few large importance "
        "weights dominate the estimate, and its intervals are unreliable."
    )


class StreamingMoments:
    """The means and co-moment matrix of the columns of a stream of ``(m, c)`` blocks.

    Each block's mean and centred cross-products are merged into the running ones (Chan, Golub
    and LeVeque 1979), which keeps the variance accurate where ``sum x^2 - n mean^2`` would
    cancel. ``covariance()`` is the sample covariance (``ddof=1``); with ``diagonal=True`` only
    its diagonal, the variances, is computed (``c`` dot products per block instead of
    ``c (c + 1) / 2``), and the rest of it is NaN.

    >>> moments = StreamingMoments(1)
    >>> for block in ([[1.0], [2.0]], [[3.0], [4.0], [5.0]]):
    ...     moments.add(np.array(block))
    >>> moments.n, moments.mean.tolist(), moments.covariance().tolist()
    (5, [3.0], [[2.5]])
    """

    def __init__(self, columns: int, *, diagonal: bool = False) -> None:
        self.n = 0
        self.diagonal = diagonal
        self.mean = np.zeros(columns)
        self.M2 = np.zeros((columns, columns))
        if diagonal:
            self.M2[~np.eye(columns, dtype=bool)] = np.nan

    def add(self, X: FloatArray | Sequence[FloatArray]) -> None:
        """Merge a block ``(m, c)`` (or its ``c`` columns, each ``(m,)``, which saves a copy)."""
        columns = list(X.T) if isinstance(X, np.ndarray) else list(X)
        m = len(columns[0]) if columns else 0
        if not m:
            return
        block_mean = [float(column.sum()) / m for column in columns]  # Python floats: a
        # float subtracted from an array is quicker than a NumPy scalar, and the same numbers
        centred = [column - mu for column, mu in zip(columns, block_mean, strict=True)]
        c = len(columns)
        M2 = np.full((c, c), np.nan)
        for i in range(c):
            for j in range(i, i + 1) if self.diagonal else range(i + 1):
                # one dot product each: faster than X.T @ X for few columns
                M2[i, j] = M2[j, i] = np.einsum("i,i->", centred[i], centred[j])
        delta = np.array(block_mean) - self.mean
        total = self.n + m
        self.mean = self.mean + delta * (m / total)
        self.M2 = self.M2 + M2 + np.outer(delta, delta) * (self.n * m / total)
        self.n = total

    def covariance(self) -> FloatArray:
        if self.n < 2:
            return np.full_like(self.M2, np.nan)
        covariance: FloatArray = self.M2 / (self.n - 1)
        return covariance


def _poisson_thresholds() -> tuple[FloatArray, NDArray[np.uint8]]:
    """Inversion of Poisson(1) from 32 uniform bits ``u``: ``k = #{j : u >= T_j}`` with
    ``T_j = ceil(2^32 P(K <= j))``; and the value of ``k`` on each range of 2^16 values of ``u``
    sharing its top 16 bits (:data:`_CUT` for the few ranges a threshold cuts, refined from 16
    more bits)."""
    pmf = [math.exp(-1.0) / math.factorial(k) for k in range(40)]
    cdf = np.cumsum(pmf)
    thresholds = np.ceil(cdf * 2.0**32)
    thresholds = thresholds[thresholds < 2.0**32]
    starts = np.arange(2**16) * 2.0**16
    low = np.searchsorted(thresholds, starts, side="right")
    high = np.searchsorted(thresholds, starts + (2**16 - 1), side="right")
    table = np.where(low == high, low, _CUT).astype(np.uint8)  # 64 KiB: it stays in cache
    return thresholds, table


_CUT = 255
_POISSON_THRESHOLDS, _POISSON_TABLE = _poisson_thresholds()


def poisson_weights(seed: int, keys: NDArray[np.uint64], replicates: int) -> FloatArray:
    """``(len(keys), replicates)`` independent Poisson(1) weights; row ``i`` depends only on
    ``seed`` and ``keys[i]``.

    Unit ``i``'s stream is SplitMix64 (Steele, Lea and Flood 2014) started from
    ``mix(keys[i] ^ mix(seed))``. Each of its 64-bit words holds the top 16 bits of four
    replicates' 32-bit uniforms, which decide the inversion into Poisson(1) but for one draw in
    about 5000; that one takes its low 16 bits from ``mix(word ^ (its quarter + 1))``. Exact to
    ``2^-32`` per probability.
    """
    start = seeded(keys, seed)
    counters = np.arange(1, (replicates + 3) // 4 + 1, dtype=np.uint64) * _GOLDEN
    words = splitmix64(start[:, None] + counters)
    high = words.view(np.uint16)  # (m, 4 * words)
    k = np.take(_POISSON_TABLE, high.astype(np.intp))  # intp indices: NumPy's fast path
    cut = np.flatnonzero(k == _CUT)
    z = k.astype(np.float64)
    if cut.size:
        quarter = (cut % 4 + 1).astype(np.uint64)
        low = splitmix64(words.ravel()[cut // 4] ^ quarter) >> np.uint64(48)
        u = high.ravel()[cut] * 2.0**16 + low
        z.ravel()[cut] = np.searchsorted(_POISSON_THRESHOLDS, u, side="right")
    weights: FloatArray = z[:, :replicates]
    return weights


class PoissonBootstrap:
    """Replicate sums ``sum_i z_ib X_i`` and ``sum_i z_ib`` of a stream of ``(m, c)`` blocks,
    with the Poisson(1) weights ``z_ib`` of :func:`poisson_weights` for each row's key.

    Rows are weighted :attr:`BLOCK` at a time, so memory is ``O(replicates (c + BLOCK))``.
    """

    BLOCK = 512  # the (BLOCK, replicates) weights stay in cache

    def __init__(self, replicates: int, columns: int, seed: int) -> None:
        self.replicates, self.seed = replicates, seed
        self.sums = np.zeros((replicates, columns))
        self.weights = np.zeros(replicates)

    def add(self, X: FloatArray, keys: NDArray[np.uint64]) -> None:
        """Add the rows of ``X``, row ``i`` the unit of key ``keys[i]`` (unique per unit)."""
        for start in range(0, len(X), self.BLOCK):
            rows = slice(start, start + self.BLOCK)
            z = poisson_weights(self.seed, keys[rows], self.replicates)
            both = thin_matmul(z.T, np.column_stack([X[rows], np.ones(len(z))]))
            self.sums += both[:, :-1]
            self.weights += both[:, -1]

    def means(self) -> FloatArray:
        """``(replicates, c)``: each replicate's weighted means (NaN if all its weights are 0)."""
        with np.errstate(invalid="ignore", divide="ignore"):
            means: FloatArray = self.sums / self.weights[:, None]
        return means
