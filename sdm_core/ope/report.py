"""An evaluation as tables a reader scans and a plot of the intervals, for ``sdm evaluate``."""

from __future__ import annotations

import math
from collections.abc import Sequence
from datetime import UTC, datetime
from pathlib import Path

from rich import box
from rich.console import Group, RenderableType
from rich.table import Table
from rich.text import Text

from sdm_core.ope.estimate import Estimate
from sdm_core.ope.evaluate import CandidateReport, Evaluation, Figures
from sdm_core.ope.model_error import ModelReport


def evaluation_tables(evaluation: Evaluation, title: str) -> Group:
    """The log, the logging policy's observed value, the reward model's check, the baselines
    and the candidates (best first), each with its warnings; then each slot's figures."""
    summary = evaluation.summary
    parts: list[RenderableType] = [Text(title, style="bold")]
    about = f"{evaluation.figures.events:,} events evaluated"
    if summary.skipped:
        about += f" ({summary.skipped:,} decisions of the log without a learned reward skipped)"
    if not math.isnan(summary.first_timestamp):
        about += f"; the log runs from {_time(summary.first_timestamp)} to "
        about += _time(summary.last_timestamp)
    if evaluation.since is not None or evaluation.until is not None:
        since = "the start" if evaluation.since is None else _time(evaluation.since)
        until = "the end" if evaluation.until is None else _time(evaluation.until)
        about += f"; restricted to {since} - {until}"
    if evaluation.slot is not None:
        about += f"; slot {evaluation.slot!r} only"
    parts.append(Text(about))
    parts += _figures(evaluation.figures)
    for slot, figures in evaluation.slots.items():
        parts.append(Text(f"\nSlot {slot!r}: {figures.events:,} events", style="bold"))
        parts += _figures(figures)
    return Group(*parts)


def _figures(figures: Figures) -> list[RenderableType]:
    observed = figures.logging_policy
    parts: list[RenderableType] = [
        Text(
            f"Logging policy, observed: {observed.value:.4f} "
            f"(95% CI {_interval(observed.normal_ci)})"
        )
    ]
    if figures.reward_model is not None:
        parts.append(Text(_model_line(figures.reward_model)))
    for rank, report in enumerate(figures.candidates, start=1):
        parts.append(_table(report, f"{rank}. {report.label}"))
    for report in figures.baselines:
        parts.append(_table(report, f"baseline: {report.label}"))
    return parts


def _model_line(report: ModelReport) -> str:
    model = report.model
    name = " ".join(str(model[key]) for key in ("kind", "structure", "column") if key in model)
    where = "held out" if report.held_out else "on the log"
    line = (
        f"Reward model ({name}): RMSE {report.rmse:.4f} against a constant's "
        f"{report.constant_rmse:.4f} ({where}); mean prediction {report.mean_prediction:.4g}, "
        f"mean reward {report.mean_reward:.4g}"
    )
    return "\n".join([line, *(f"  ! {warning}" for warning in report.warnings)])


def _table(report: CandidateReport, title: str) -> Table:
    learned = report.learned
    if learned is not None:
        told = []
        if learned.events is not None:
            told.append(
                f"learned from all {learned.events:,} events as it went (each scored after "
                f"learning the events before its block of {learned.block})"
            )
        if learned.replay_events is not None:
            told.append(f"replay: learned from {learned.replay_events:,} matched events")
        title += " (learns from the log: " + "; ".join(told) + ")"
    table = Table(title=title, box=box.SIMPLE_HEAD, title_justify="left")
    for column in ("estimator", "estimate", "95% CI", "bootstrap 95% CI", "n", "ESS"):
        table.add_column(column, justify="right", no_wrap=True)
    notes: list[str] = []
    for name, estimate in report.estimates.items():
        marks = ""
        for warning in estimate.warnings:
            if warning not in notes:
                notes.append(warning)
            marks += f" [{notes.index(warning) + 1}]"
        table.add_row(
            name + marks,
            f"{estimate.value:.4f}",
            _interval(estimate.normal_ci),
            "-" if estimate.bootstrap_ci is None else _interval(estimate.bootstrap_ci),
            str(estimate.n),
            f"{estimate.effective_sample_size:.0f}",
        )
    if notes:
        table.caption = "\n".join(f"[{i}] {note}" for i, note in enumerate(notes, start=1))
        table.caption_justify = "left"
    return table


def _interval(interval: tuple[float, float]) -> str:
    return f"{interval[0]:.4f} to {interval[1]:.4f}"


def _time(seconds: float) -> str:
    return datetime.fromtimestamp(seconds, UTC).strftime("%Y-%m-%d %H:%M:%S UTC")


def plot_estimates(evaluation: Evaluation, path: Path, title: str) -> None:
    """Each candidate's and baseline's estimate by each estimator, with its 95% normal interval,
    and the logging policy's observed value as a line, as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figures = evaluation.figures
    reports: Sequence[CandidateReport] = [*figures.candidates, *figures.baselines]
    estimators = list(dict.fromkeys(name for r in reports for name in r.estimates))
    width = 0.8 / max(len(reports), 1)
    fig, ax = plt.subplots(figsize=(max(6.0, 1.6 * len(estimators) + 2), 4.5))
    for j, report in enumerate(reports):
        xs: list[float] = []
        ys: list[float] = []
        errors: tuple[list[float], list[float]] = ([], [])
        for i, name in enumerate(estimators):
            if name not in report.estimates:
                continue
            estimate: Estimate = report.estimates[name]
            low, high = estimate.normal_ci
            xs.append(i - 0.4 + width * (j + 0.5))
            ys.append(estimate.value)
            errors[0].append(estimate.value - low)
            errors[1].append(high - estimate.value)
        baseline = report in figures.baselines
        ax.errorbar(
            xs, ys, yerr=errors, fmt="s" if baseline else "o", capsize=4, label=report.label
        )
    ax.axhline(
        figures.logging_policy.value, color="grey", linestyle="--", label="logging (observed)"
    )
    ax.set_xticks(range(len(estimators)), estimators)
    ax.set_ylabel("estimated value (mean reward per decision or return per session)")
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
