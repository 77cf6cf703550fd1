"""The random draws the simulated users of notes §2 share: one visit's purchase, and the weight
blocks that give each visitor segment its favourite page."""

from __future__ import annotations

import numpy as np

from sdm_core.learner import FloatArray

#: Weight ranges of a segment's favourite and of the other values, as fractions of a block's cap.
FAVOURITE = (0.9, 1.0)
OTHER = (0.0, 0.1)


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
