"""Checks and draws shared by the simulated users of notes §2 (not part of the public API)."""

from __future__ import annotations

import numbers

import numpy as np
from numpy.typing import ArrayLike

from sdm_core.envs.base import FloatArray

#: Weight ranges of a segment's favourite and of the other values, as fractions of a block's cap.
FAVOURITE = (0.9, 1.0)
OTHER = (0.0, 0.1)


def read_only(values: ArrayLike, name: str, ndim: int) -> FloatArray:
    """``values`` as a finite, read-only float array of ``ndim`` dimensions (a copy)."""
    try:
        array = np.array(values, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"{name} must be numeric, got {values!r}") from error
    if array.ndim != ndim:
        raise ValueError(f"{name} must have {ndim} dimension(s), got shape {array.shape}")
    if not np.all(np.isfinite(array)):
        raise ValueError(f"{name} must be finite, got {array.tolist()}")
    array.flags.writeable = False
    return array


def check_profits(profits: ArrayLike, n_arms: int) -> FloatArray:
    """``profits`` as a read-only array of ``n_arms`` non-negative profits per purchase."""
    array = read_only(profits, "profits", ndim=1)
    if array.shape != (n_arms,):
        raise ValueError(f"profits must have one entry per page ({n_arms}), got {array.shape[0]}")
    if np.any(array < 0.0):
        raise ValueError(f"profits must be non-negative, got {array.tolist()}")
    return array


def check_n_pages(n_pages: int) -> int:
    """``n_pages`` if it is a positive integer."""
    if isinstance(n_pages, bool) or not isinstance(n_pages, int | np.integer) or n_pages < 1:
        raise ValueError(f"n_pages must be a positive integer, got {n_pages!r}")
    return int(n_pages)


def check_number(
    value: object, name: str, low: float, high: float, *, upper_open: bool = False
) -> float:
    """``value`` as a float if it is a real number in ``[low, high]`` (``[low, high)`` if open)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name} must be a number, got {value!r}")
    number = float(value)
    inside = low <= number < high if upper_open else low <= number <= high
    if not inside:
        closing = ")" if upper_open else "]"
        raise ValueError(f"{name} must lie in [{low:g}, {high:g}{closing}, got {value!r}")
    return number


def check_context(context: FloatArray | None, shape: tuple[int, ...]) -> FloatArray:
    """``context`` as a float array if it has ``shape`` and is finite; a ValueError otherwise."""
    if context is None:
        raise ValueError(f"this environment needs a context of shape {shape}, got None")
    try:
        x = np.asarray(context, dtype=np.float64)
    except (TypeError, ValueError) as error:
        raise ValueError(f"context must be numeric, got {context!r}") from error
    if x.shape != shape:
        raise ValueError(f"context must have shape {shape}, got {x.shape}")
    if not np.all(np.isfinite(x)):
        raise ValueError("context must be finite (no NaN or inf)")
    return x


def check_arm(arm: int, n_arms: int) -> int:
    """``arm`` if it is an integer in ``[0, n_arms)``; a ValueError otherwise."""
    if isinstance(arm, bool) or not isinstance(arm, int | np.integer) or not 0 <= arm < n_arms:
        raise ValueError(f"arm must be an integer in [0, {n_arms}), got {arm!r}")
    return int(arm)


def profit_if_bought(profit: float, p: float, rng: np.random.Generator) -> float:
    """One visit's reward ``profit * Bernoulli(p)``, from a single uniform draw of ``rng``."""
    return float(profit) if rng.random() < p else 0.0


def segment_weights(rng: np.random.Generator, n_rows: int, n_cols: int, cap: float) -> FloatArray:
    """A ``(n_rows, n_cols)`` block of weights in ``[0, cap]`` in which each row has a favourite.

    Each row (a page, or a visitor segment) gets ``cap * U(0.9, 1)`` on its favourite column and
    ``cap * U(0, 0.1)`` on the others. Favourites cycle through a random permutation of the
    columns, so rows favour different columns and every column is some row's favourite once
    there are enough rows; that is what makes the best page differ between visitors. A single
    column is a yes/no choice: a row favours either the column or its absence.
    """
    n_choices = max(n_cols, 2)
    favourite = rng.permutation(n_choices)[np.arange(n_rows) % n_choices]
    weights = cap * rng.uniform(*OTHER, size=(n_rows, n_choices))
    weights[np.arange(n_rows), favourite] = cap * rng.uniform(*FAVOURITE, size=n_rows)
    return weights[:, :n_cols]
