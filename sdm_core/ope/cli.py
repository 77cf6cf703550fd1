"""The offline-evaluation commands: ``sdm evaluate`` (candidate policies on a logged-decision
file) and ``sdm log convert`` (a log's Parquet form, read in a fraction of the time)."""

from __future__ import annotations

import json
import math
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TaskID,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from sdm_core.cli_errors import fail
from sdm_core.ope import evaluate as evaluation
from sdm_core.ope.cache import PerEvent, convert_log
from sdm_core.ope.estimators import split_estimators
from sdm_core.ope.logs import CHUNK_SIZE, LogFormatError
from sdm_core.ope.report import evaluation_tables, plot_estimates

log_app = typer.Typer(
    name="log",
    help="Logged decisions: convert a log to its columnar form.",
    no_args_is_help=True,
    add_completion=False,
)


@log_app.callback()
def log_group() -> None:
    """Logged decisions: convert a log to its columnar form."""
    # A callback keeps ``log`` a group of subcommands (``sdm log convert``): a Typer app with a
    # single command and no callback would be that command itself.


class _Bar(evaluation.Progress):
    """A rich bar per pass over the log, on stderr (drawn only on a terminal)."""

    def __init__(self, progress: Progress) -> None:
        self.progress = progress
        self.task: TaskID | None = None

    def stage(self, description: str, events: int | None) -> None:
        if self.task is not None:
            self.progress.remove_task(self.task)
        self.task = self.progress.add_task(description, total=events)

    def advance(self, events: int) -> None:
        if self.task is not None:
            self.progress.advance(self.task, events)


def _bar(console: Console) -> Progress:
    return Progress(
        TextColumn("[progress.description]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        transient=True,
        disable=not console.is_terminal,
    )


def _names(text: str | None, option: str) -> list[str] | None:
    if text is None:
        return None
    names = [name.strip() for name in text.split(",") if name.strip()]
    if not names:
        fail(f"{option} names nothing")
    return names


def parse_time(text: str | None, option: str) -> float | None:
    """Seconds since the epoch, from a number of them or an ISO 8601 date and time (UTC unless
    it says otherwise)."""
    if text is None:
        return None
    try:
        return float(text)
    except ValueError:
        pass
    try:
        moment = datetime.fromisoformat(text)
    except ValueError:
        fail(f"{option} {text!r} is neither seconds since the epoch nor an ISO 8601 date")
    return (moment if moment.tzinfo else moment.replace(tzinfo=UTC)).timestamp()


def _utc(seconds: float) -> str:
    return datetime.fromtimestamp(seconds, UTC).strftime("%Y-%m-%d %H:%M:%S UTC")


def _choice(value: str, allowed: tuple[str, ...], option: str) -> str:
    if value not in allowed:
        fail(f"{option} must be one of {', '.join(allowed)}, got {value!r}")
    return value


def evaluate_command(
    log: Annotated[
        Path,
        typer.Option(
            help="Logged decisions: JSON lines (the service's export) or Parquet (sdm log convert)."
        ),
    ],
    candidate: Annotated[
        list[str],
        typer.Option(
            "--candidate",
            "-c",
            help="A candidate policy (repeatable): a spec like linucb:alpha=0.5 (it learns "
            "from the log); a JSON object or .json file with algorithm, params, exploration, "
            "label and optionally state (a fixed policy: a saved to_dict()); or another "
            "system's policy as a distribution for every event: column:NAME (a field of every "
            "logged decision) or file:PATH (a JSON-lines side file, one "
            '{"event_id": ..., "probabilities": {...}} per event in log order); add '
            ",label=... to name it.",
        ),
    ],
    estimators: Annotated[
        str | None,
        typer.Option(
            help="Comma-separated estimators: ips,snips,dm,dr,replay (the default for bandit "
            "logs), clipped_ips, sndr, switch_dr, dr_os (their lambda=<number|auto>, "
            "tuning=mse|slope, delta=...: switch_dr:lambda=auto,tuning=slope); "
            "pdis,wpdis,pddr for sessions (the default: all)."
        ),
    ] = None,
    arms: Annotated[
        str | None,
        typer.Option(help="Comma-separated arm names, if the log has no probabilities."),
    ] = None,
    context_dim: Annotated[
        int | None, typer.Option(help="Hash dict contexts into this many coordinates.")
    ] = None,
    reward_model: Annotated[
        str, typer.Option(help="The reward model of DM and the DR family: ridge or logistic.")
    ] = "ridge",
    reward_structure: Annotated[
        str,
        typer.Option(
            help="auto (pooled over arms with action features, when the log has per-arm "
            "contexts), per_arm or pooled."
        ),
    ] = "auto",
    ridge: Annotated[
        float, typer.Option(help="The reward model's L2 penalty (never on its intercept).")
    ] = 1.0,
    folds: Annotated[int, typer.Option(help="Cross-fitting folds of the reward model.")] = 2,
    fold_seed: Annotated[int, typer.Option(help="Seed of the cross-fitting folds.")] = 0,
    reward_predictions: Annotated[
        str | None,
        typer.Option(
            help="Your own reward predictions for every event and arm instead of a fitted "
            "model: column:NAME or a JSON-lines side file."
        ),
    ] = None,
    baseline_arm: Annotated[
        str | None, typer.Option(help="Also report the policy that always picks this arm.")
    ] = None,
    since: Annotated[
        str | None,
        typer.Option(help="Evaluate events from this time on (ISO 8601, UTC, or epoch seconds)."),
    ] = None,
    until: Annotated[
        str | None, typer.Option(help="Evaluate events before this time (ISO 8601 or seconds).")
    ] = None,
    slot: Annotated[
        str | None,
        typer.Option(help="Logs with slots: evaluate this slot's decisions only."),
    ] = None,
    n_states: Annotated[
        int | None, typer.Option(help="Sessions: the number of states (default: from the log).")
    ] = None,
    gamma: Annotated[float, typer.Option(help="Sessions: the discount factor.")] = 1.0,
    bootstrap: Annotated[
        int, typer.Option(help="Bootstrap replicates for the percentile intervals (0: none).")
    ] = 200,
    seed: Annotated[int, typer.Option(help="Seed of the bootstrap and of replay's draws.")] = 0,
    chunk_size: Annotated[int, typer.Option(help="Events read at a time.")] = CHUNK_SIZE,
    plot: Annotated[
        Path | None, typer.Option(help="Write the estimates and intervals to this PNG.")
    ] = None,
    json_path: Annotated[
        Path | None, typer.Option("--json", help="Write the full results to this JSON file.")
    ] = None,
    progress: Annotated[bool, typer.Option(help="Show progress on stderr.")] = True,
) -> None:
    """Estimate how candidate policies would have done on logged decisions, best first.

    Bandit logs: IPS, SNIPS, DM and DR (Open Bandit Pipeline's definitions), clipped IPS,
    SNDR, Switch-DR and DRos on request, and replay (Li et al. 2011). Logs of sessions:
    per-decision importance sampling, its weighted version and per-decision doubly robust. Each
    estimate comes with 95% normal and bootstrap intervals, its effective sample size, and
    warnings when the log cannot support it; the logging policy's observed value and a
    uniform-random baseline come with every report.
    """
    _choice(reward_model, ("ridge", "logistic"), "--reward-model")
    _choice(reward_structure, ("auto", "per_arm", "pooled"), "--reward-structure")
    console = Console(stderr=True, quiet=not progress)
    try:
        with _bar(console) as bar:
            result = evaluation.evaluate_log(
                log,
                candidate,
                None if estimators is None else split_estimators(estimators),
                arm_names=_names(arms, "--arms"),
                context_dim=context_dim,
                chunk_size=chunk_size,
                reward_model=reward_model,  # type: ignore[arg-type]
                structure=reward_structure,  # type: ignore[arg-type]
                folds=folds,
                ridge=ridge,
                fold_seed=fold_seed,
                reward_predictions=None
                if reward_predictions is None
                else PerEvent.of(reward_predictions),
                baseline_arm=baseline_arm,
                since=parse_time(since, "--since"),
                until=parse_time(until, "--until"),
                slot=slot,
                n_states=n_states,
                gamma=gamma,
                bootstrap=bootstrap,
                seed=seed,
                progress=_Bar(bar),
            )
    except (LogFormatError, ValueError, OSError) as error:
        fail(str(error))
    title = f"Offline evaluation on {log.name}"
    Console().print(evaluation_tables(result, title))
    if plot is not None:
        plot_estimates(result, plot, title)
        typer.echo(f"plot: {plot}")
    if json_path is not None:
        document = result.to_dict(log=str(log), seed=seed, bootstrap=bootstrap)
        json_path.write_text(json.dumps(document, indent=2, allow_nan=False))
        typer.echo(f"results: {json_path}")


@log_app.command("convert")
def convert_command(
    source: Annotated[Path, typer.Argument(help="The log: JSON lines (or Parquet, to join).")],
    target: Annotated[Path, typer.Argument(help="The Parquet file to write.")],
    arms: Annotated[
        str | None,
        typer.Option(help="Comma-separated arm names, if the log has no probabilities."),
    ] = None,
    context_dim: Annotated[
        int | None, typer.Option(help="Hash dict contexts into this many coordinates.")
    ] = None,
    arm_column: Annotated[
        list[str] | None,
        typer.Option(
            help="A field of every decision that gives a value for every arm, kept as an arm "
            "column (repeatable): another system's probabilities, reward predictions."
        ),
    ] = None,
    join: Annotated[
        list[str] | None,
        typer.Option(
            help="NAME=PATH: a JSON-lines side file of values for every arm of every event, "
            "in log order, joined as the arm column NAME (repeatable)."
        ),
    ] = None,
    chunk_size: Annotated[int, typer.Option(help="Events read at a time.")] = CHUNK_SIZE,
    progress: Annotated[bool, typer.Option(help="Show progress on stderr.")] = True,
) -> None:
    """Write a log's columnar (Parquet) form, read back in a fraction of the time.

    The log is parsed once; every later pass of every candidate reads the Parquet file
    (sdm evaluate --log events.parquet), with the slots, the arm columns and the joined side
    files kept as columns.
    """
    if not source.is_file():
        fail(f"no log file {source}")
    joins = {}
    for item in join or []:
        name, equals, path = item.partition("=")
        if not equals or not name or not path:
            fail(f"--join {item!r} is not NAME=PATH")
        if not Path(path).is_file():
            fail(f"--join {item!r}: no side file {path!r}")
        joins[name] = PerEvent(file=Path(path))
    console = Console(stderr=True, quiet=not progress)
    try:
        with _bar(console) as bar:
            task = bar.add_task("converting", total=None)
            summary = convert_log(
                source,
                target,
                arm_names=_names(arms, "--arms"),
                context_dim=context_dim,
                arm_columns=arm_column or [],
                joins=joins,
                chunk_size=chunk_size,
                progress=lambda events: bar.advance(task, events),
            )
    except (LogFormatError, ValueError, OSError) as error:
        fail(str(error))
    span = ""
    if not math.isnan(summary.first_timestamp):
        span = f", from {_utc(summary.first_timestamp)} to {_utc(summary.last_timestamp)}"
    typer.echo(
        f"{target}: {summary.events:,} events ({summary.skipped:,} without a learned reward "
        f"skipped), {len(summary.arm_names)} arms{span}"
        + (f", slots {list(summary.slot_names)}" if summary.slot_names else "")
        + (f", arm columns {list(summary.arm_columns)}" if summary.arm_columns else "")
    )
