"""The report's plots: latency per route over time, the bandits' regret, the sessions' return."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from loadtests.locust_stats import History
from loadtests.scenario import SESSIONS
from loadtests.tally import PolicyTally

#: Sessions averaged by the moving-average return.
RETURN_WINDOW = 200


def _figure(rows: int = 1, size: tuple[float, float] = (9.0, 5.0)) -> tuple[Figure, Any]:
    figure = Figure(figsize=size, dpi=100, layout="constrained")
    FigureCanvasAgg(figure)
    return figure, figure.subplots(rows, 1, sharex=True, squeeze=False)[:, 0]


def plot_latency(history: dict[str, History], path: Path) -> Path:
    """p50 and p95 latency of every route over time (Locust's 10-second window)."""
    figure, (top, bottom) = _figure(2, (9.0, 7.0))
    names = sorted(name for name in history if name != "Aggregated")
    t0 = min((series.t[0] for series in history.values() if series.t), default=0.0)
    for name in names:
        series = history[name]
        t = np.asarray(series.t) - t0
        # Locust writes 0 for the window's percentiles before it holds any request.
        started = np.asarray(series.requests_per_second) > 0
        for axes, values in ((top, series.p50_ms), (bottom, series.p95_ms)):
            y = np.array([np.nan if v is None else v for v in values], dtype=float)
            y[~started] = np.nan
            axes.plot(t, y, label=name, linewidth=1.2)
    top.set_title("Latency per route over time (Locust, last 10 s window)")
    top.set_ylabel("p50 (ms)")
    bottom.set_ylabel("p95 (ms)")
    bottom.set_xlabel("seconds since start")
    for axes in (top, bottom):
        axes.set_ylim(bottom=0)
        axes.grid(alpha=0.3)
    if names:
        top.legend(loc="upper left", fontsize="small", ncol=2)
    figure.savefig(path, format="png")
    return path


def plot_regret(tallies: dict[str, PolicyTally], t0: float, path: Path) -> Path:
    """Cumulative pseudo-regret of every bandit policy over time, with a uniform choice's."""
    figure, (axes,) = _figure()
    for key, tally in tallies.items():
        if key == SESSIONS or not tally.series["t"]:
            continue
        s = {name: np.asarray(column, dtype=float) for name, column in tally.series.items()}
        t = s["t"] - t0
        (line,) = axes.plot(t, np.cumsum(s["best"] - s["chosen"]), label=key, linewidth=1.5)
        axes.plot(
            t,
            np.cumsum(s["best"] - s["uniform"]),
            color=line.get_color(),
            linestyle=":",
            linewidth=1.0,
            label=f"uniform on {key}'s visitors",
        )
    axes.set_title("Cumulative regret against the oracle (exact expected rewards)")
    axes.set_xlabel("seconds since start")
    axes.set_ylabel("cumulative pseudo-regret")
    axes.set_ylim(bottom=0)
    axes.grid(alpha=0.3)
    if axes.lines:
        axes.legend(loc="upper left", fontsize="small")
    figure.savefig(path, format="png")
    return path


def plot_returns(
    tally: PolicyTally | None, t0: float, figures: dict[str, Any] | None, path: Path
) -> Path:
    """Moving-average session return over time, with the optimum, myopic and uniform returns."""
    figure, (axes,) = _figure()
    if tally is not None and figures is not None:
        s = {name: np.asarray(column, dtype=float) for name, column in tally.series.items()}
        sampled = (s["sample"] > 0) & (s["done"] > 0)
        t, returns = s["t"][sampled] - t0, s["return"][sampled]
        if returns.size:
            window = max(1, min(RETURN_WINDOW, returns.size // 5))
            average = np.convolve(returns, np.ones(window) / window, mode="valid")
            axes.plot(t[window - 1 :], average, label=f"qlearning ({window}-session average)")
            running = np.cumsum(returns) / np.arange(1, returns.size + 1)
            axes.plot(t, running, color="black", linewidth=1.2, label="qlearning (mean so far)")
        for label, key, style in (
            ("optimum", "optimum_return", "--"),
            ("myopic", "myopic_return", "-."),
            ("uniform (before learning)", "uniform_return", ":"),
        ):
            axes.axhline(figures[key], color="gray", linestyle=style, label=label, linewidth=1)
        if figures.get("greedy_value") is not None:
            axes.axhline(
                figures["greedy_value"],
                color="green",
                linestyle="--",
                linewidth=1,
                label="learned greedy policy (exact)",
            )
        axes.legend(loc="best", fontsize="small")
    axes.set_title("Session return over time (landing-page MDP)")
    axes.set_xlabel("seconds since start")
    axes.set_ylabel("return per session")
    axes.grid(alpha=0.3)
    figure.savefig(path, format="png")
    return path
