"""Regret curves as a PNG plot (like Figure 1b of the notes) and as plain JSON values; the episode
returns of sequential policies (notes §3, Table 1) likewise."""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from sdm_core.dp import FloatArray
from sdm_core.learner import Z_95
from sdm_core.simulation.episodes import EpisodeCurves, References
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


def moving_average(values: FloatArray, window: int) -> FloatArray:
    """The mean of each run of ``window`` consecutive values along the last axis ('valid')."""
    sums = np.cumsum(values, axis=-1)
    sums = np.concatenate([np.zeros((*values.shape[:-1], 1)), sums], axis=-1)
    averages: FloatArray = (sums[..., window:] - sums[..., :-window]) / window
    return averages


def plot_episode_returns(
    results: Sequence[EpisodeCurves],
    path: str | Path,
    *,
    references: References,
    env_name: str,
    window: int | None = None,
    size: tuple[float, float] = (8.0, 5.0),
    dpi: int = 100,
) -> Path:
    """Plot each policy's moving-average episode return with a 95% band over seeds; save a PNG.

    Each policy (notes §3, Table 1: MAB, CB or SDM) is one solid line, the mean over seeds of its
    return averaged over ``window`` episodes (``episodes // 25`` by default), and a dashed line of
    the same colour, the exact return of its greedy policy at the checkpoints. Horizontal lines
    mark the optimal return (value iteration) and the myopic policy's (argmax_a R[s, a]).
    """
    if not results:
        raise ValueError("no results to plot")
    episodes = min(result.episodes for result in results)
    window = max(1, episodes // 25) if window is None else window
    if not 1 <= window <= episodes:
        raise ValueError(f"window must be in [1, {episodes}], got {window}")
    figure = Figure(figsize=size, dpi=dpi, layout="constrained")
    FigureCanvasAgg(figure)
    axes = figure.subplots()
    for result in results:
        averages = moving_average(result.returns[:, :episodes], window)
        x = np.arange(window, episodes + 1)
        mean = averages.mean(axis=0)
        label = f"{result.label} ({result.setting})"
        (line,) = axes.plot(x, mean, label=f"{label}: return", linewidth=1.5)
        if result.n_seeds > 1:
            half = Z_95 * averages.std(axis=0, ddof=1) / np.sqrt(result.n_seeds)
            axes.fill_between(
                x, mean - half, mean + half, color=line.get_color(), alpha=0.2, linewidth=0
            )
        axes.plot(
            result.checkpoints,
            result.greedy_value.mean(axis=0),
            color=line.get_color(),
            linestyle="--",
            linewidth=1.0,
            label=f"{label}: greedy policy (exact)",
        )
    axes.axhline(references.optimum, color="black", linewidth=1.0, label="optimum (DP)")
    axes.axhline(
        references.myopic, color="grey", linestyle=":", linewidth=1.5, label="myopic argmax R"
    )
    n_seeds = results[0].n_seeds
    seeds = f"{n_seeds} seed" if n_seeds == 1 else f"{n_seeds} seeds, 95% band of the mean"
    axes.set_title(f"Return per episode on {env_name} ({window}-episode average, {seeds})")
    axes.set_xlabel("episode")
    axes.set_ylabel("return (sum of rewards per visitor)")
    axes.set_xlim(0, episodes)
    axes.set_ylim(bottom=0)
    axes.grid(alpha=0.3)
    axes.legend(loc="lower right", fontsize="small")
    path = Path(path)
    figure.savefig(path, format="png")
    return path


def episode_summary(result: EpisodeCurves) -> dict[str, Any]:
    """The figures of one sequential policy as JSON values (``None`` for an unknown bound)."""
    return {
        "label": result.label,
        "setting": result.setting,
        "seeds": list(result.seeds),
        "episodes": result.episodes,
        "final_return_mean": result.final_return,
        "final_return_ci95_half_width": _finite(result.final_return_half_width),
        "final_greedy_value": result.final_greedy_value,
        "checkpoints": result.checkpoints.tolist(),
        "greedy_value_mean": result.greedy_value.mean(axis=0).tolist(),
        "mean_return_per_episode": result.returns.mean(axis=0).tolist(),
    }
