"""Checks shared by the bandit and the sequential estimators, with messages that say where."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from sdm_core.learner import FloatArray
from sdm_core.ope.numerics import thin_matmul

#: How far a row of target probabilities may sum from 1.
SUM_TOLERANCE = 1e-6


def check_distributions(pi: FloatArray, row: Callable[[int], str]) -> None:
    """A ValueError unless every row of ``pi`` is a probability distribution (non-negative,
    summing to 1 within :data:`SUM_TOLERANCE`); ``row(i)`` names row ``i`` in the message."""
    if not pi.size:
        return
    if not pi.min() >= 0.0:  # also catches NaN
        i = int(np.flatnonzero(~(pi >= 0.0).all(axis=1))[0])
        raise ValueError(
            f"target probabilities must be non-negative numbers; for {row(i)} they are "
            f"{pi[i].tolist()}"
        )
    sums = thin_matmul(pi, np.ones((pi.shape[1], 1)))[:, 0]
    if not (sums.min() >= 1.0 - SUM_TOLERANCE and sums.max() <= 1.0 + SUM_TOLERANCE):
        i = int(np.flatnonzero(~(np.abs(sums - 1.0) <= SUM_TOLERANCE))[0])
        raise ValueError(
            f"target probabilities must sum to 1 over the arms; for {row(i)} they sum to "
            f"{sums[i]:.6g}"
        )


def check_names(names: Sequence[str] | str, known: Sequence[str]) -> tuple[str, ...]:
    """The names asked for, each once, in order; a ValueError for none or one not ``known``."""
    asked = (names,) if isinstance(names, str) else tuple(names)
    unknown = [name for name in asked if name not in known]
    if unknown:
        raise ValueError(f"unknown estimator(s) {unknown}; expected some of {list(known)}")
    if not asked:
        raise ValueError(f"no estimators asked for; expected some of {list(known)}")
    return tuple(dict.fromkeys(asked))
