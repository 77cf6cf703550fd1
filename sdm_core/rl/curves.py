"""Learning curves over seeds: episode returns against environment steps, on a common grid, with
the mean over seeds and its 95% interval; plotted as a PNG.

Example:
    >>> curve = LearningCurve.of([[10, 20, 30]], [[1.0, 2.0, 3.0]], total_steps=30, points=3)
    >>> curve.steps.tolist(), curve.mean.tolist()
    ([10, 20, 30], [1.0, 1.5, 2.0])
"""

from __future__ import annotations

import math
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from sdm_core.learner import Z_95, FloatArray, IntArray


@dataclass(frozen=True)
class LearningCurve:
    """``per_seed[i, j]``: seed ``i``'s mean return over its last ``window`` episodes finished
    by ``steps[j]`` (NaN before its first); ``mean`` and the 95% band over seeds."""

    steps: IntArray
    per_seed: FloatArray
    window: int

    @classmethod
    def of(
        cls,
        episode_steps: Sequence[Sequence[int]],
        episode_returns: Sequence[Sequence[float]],
        total_steps: int,
        points: int = 50,
        window: int = 20,
    ) -> LearningCurve:
        grid = np.unique(np.linspace(total_steps / points, total_steps, points).astype(np.int64))
        rows = []
        for steps, returns in zip(episode_steps, episode_returns, strict=True):
            s, r = np.asarray(steps), np.asarray(returns, dtype=np.float64)
            done = np.searchsorted(s, grid, side="right")  # episodes finished by each point
            rows.append([float(r[max(0, k - window) : k].mean()) if k else math.nan for k in done])
        return cls(steps=grid, per_seed=np.array(rows), window=window)

    @property
    def mean(self) -> FloatArray:
        with warnings.catch_warnings():  # a point where no seed has finished an episode: NaN
            warnings.simplefilter("ignore", RuntimeWarning)
            mean: FloatArray = np.nanmean(self.per_seed, axis=0)
        return mean

    @property
    def half_width(self) -> FloatArray:
        """``1.96 s / sqrt(n)`` over the ``n`` seeds with a value at each point (0 if n < 2)."""
        n = np.sum(~np.isnan(self.per_seed), axis=0)
        with warnings.catch_warnings(), np.errstate(invalid="ignore", divide="ignore"):
            warnings.simplefilter("ignore", RuntimeWarning)
            spread = np.nanstd(self.per_seed, axis=0, ddof=1)
            half: FloatArray = np.where(n > 1, Z_95 * spread / np.sqrt(n), 0.0)
        return half

    def to_dict(self) -> dict[str, Any]:
        def clean(values: FloatArray) -> list[float | None]:
            return [None if math.isnan(v) else float(v) for v in values]

        return {
            "steps": self.steps.tolist(),
            "mean": clean(self.mean),
            "half_width_95": clean(self.half_width),
            "per_seed": [clean(row) for row in self.per_seed],
            "window": self.window,
        }


def plot_learning_curve(
    curve: LearningCurve, path: str | Path, *, title: str, dpi: int = 100
) -> Path:
    """The mean return over seeds against env steps with its 95% band; saved as a PNG."""
    figure = Figure(figsize=(8.0, 5.0), dpi=dpi, layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.subplots()
    (line,) = axes.plot(curve.steps, curve.mean, linewidth=1.5, label="mean over seeds")
    n_seeds = len(curve.per_seed)
    if n_seeds > 1:
        axes.fill_between(
            curve.steps,
            curve.mean - curve.half_width,
            curve.mean + curve.half_width,
            color=line.get_color(),
            alpha=0.2,
            linewidth=0,
            label="95% interval of the mean",
        )
    axes.set_title(f"{title} ({n_seeds} seed{'s' if n_seeds > 1 else ''})")
    axes.set_xlabel("environment steps")
    axes.set_ylabel(f"episode return (mean of the last {curve.window})")
    axes.grid(alpha=0.3)
    axes.legend(loc="lower right")
    path = Path(path)
    figure.savefig(path, format="png")
    return path
