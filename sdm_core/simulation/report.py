"""Regret curves as a PNG plot (like Figure 1b of the notes) and as plain JSON values."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from sdm_core.simulation.runner import RegretCurves


def plot_regret(
    results: Sequence[RegretCurves],
    path: str | Path,
    *,
    env_name: str,
    size: tuple[float, float] = (8.0, 5.0),
    dpi: int = 100,
) -> Path:
    """Plot each policy's mean cumulative regret (Eq. 2) with its 95% band; save a PNG.

    One line per policy against the round ``t``, on linear axes, as Figure 1b of notes §2.1
    compares algorithms. The image is ``size * dpi`` pixels (800 x 500 by default). Drawn on
    the Agg canvas directly, so no display and no global pyplot state are involved.
    """
    if not results:
        raise ValueError("no results to plot")
    figure = Figure(figsize=size, dpi=dpi, layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.subplots()
    for result in results:
        t = np.arange(1, result.horizon + 1)
        (line,) = axes.plot(t, result.mean, label=result.label, linewidth=1.5)
        if result.n_seeds > 1:
            axes.fill_between(
                t, result.lower, result.upper, color=line.get_color(), alpha=0.2, linewidth=0
            )
    n_seeds = results[0].n_seeds
    seeds = f"{n_seeds} seed" if n_seeds == 1 else f"{n_seeds} seeds, 95% band of the mean"
    axes.set_title(f"Cumulative regret on {env_name} (mean of {seeds})")
    axes.set_xlabel("round t")
    axes.set_ylabel("cumulative pseudo-regret")
    axes.set_xlim(1, max(result.horizon for result in results))
    axes.set_ylim(bottom=0)
    axes.grid(alpha=0.3)
    axes.legend(loc="upper left")
    path = Path(path)
    figure.savefig(path, format="png")
    return path


def summary(result: RegretCurves) -> dict[str, Any]:
    """The figures of one policy as JSON values: final regret, its 95% interval and the curves.

    A bound that cannot be estimated (one seed) is ``None``.
    """
    return {
        "label": result.label,
        "seeds": list(result.seeds),
        "horizon": result.horizon,
        "final_regret_mean": result.final_regret,
        "final_regret_ci95": [_finite(result.lower[-1]), _finite(result.upper[-1])],
        "regret_per_round": result.final_regret / result.horizon,
        "mean_reward_per_round": result.mean_reward_per_round,
        "total_reward": result.total_reward.tolist(),
        "mean_regret": result.mean.tolist(),
        "lower": [_finite(value) for value in result.lower],
        "upper": [_finite(value) for value in result.upper],
    }


def _finite(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None
