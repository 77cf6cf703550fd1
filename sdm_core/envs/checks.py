"""Checks of the simulated users' parameters and inputs (notes §2), shared by the environments:
each raises a ``ValueError`` that names the value."""

from __future__ import annotations

import numbers

import numpy as np
from numpy.typing import ArrayLike

from sdm_core.learner import FloatArray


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
