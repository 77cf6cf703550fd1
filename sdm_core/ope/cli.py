"""``sdm evaluate``: offline evaluation of candidate policies on a logged-decision file."""

from __future__ import annotations

import json
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated

import typer
from rich.console import Console

from sdm_core.cli_errors import fail
from sdm_core.ope.evaluate import evaluate, log_shape, reports_document
from sdm_core.ope.logs import CHUNK_SIZE, LogFormatError, LoggedEvents, read_jsonl, read_parquet
from sdm_core.ope.report import estimates_table, plot_estimates
from sdm_core.ope.targets import parse_candidate
from sdm_core.simulation.progress import progress_bar


def evaluate_command(
    log: Annotated[
        Path,
        typer.Option(
            help="Logged decisions: JSON lines (the service's export) or Parquet (.parquet)."
        ),
    ],
    candidate: Annotated[
        list[str],
        typer.Option(
            "--candidate",
            "-c",
            help="A candidate policy (repeatable): a spec like linucb:alpha=0.5 (it learns "
            "from the log), a JSON object or .json file with algorithm, params, exploration, "
            "label and optionally state (a fixed policy).",
        ),
    ],
    estimators: Annotated[
        str | None,
        typer.Option(
            help="Comma-separated estimators: ips,snips,dm,dr,replay for bandit logs (the "
            "default: all), pdis,wpdis,pddr for sessions (the default: all)."
        ),
    ] = None,
    arms: Annotated[
        str | None,
        typer.Option(help="Comma-separated arm names, if the log has no probabilities."),
    ] = None,
    context_dim: Annotated[
        int | None, typer.Option(help="Hash dict contexts into this many coordinates.")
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
    slot: Annotated[
        str | None,
        typer.Option(help="Multi-slot Personalizer logs: evaluate this slot's decisions only."),
    ] = None,
    plot: Annotated[
        Path | None, typer.Option(help="Write the estimates and intervals to this PNG.")
    ] = None,
    json_path: Annotated[
        Path | None, typer.Option("--json", help="Write the full results to this JSON file.")
    ] = None,
    progress: Annotated[bool, typer.Option(help="Show progress on stderr.")] = True,
) -> None:
    """Estimate how candidate policies would have done on logged decisions, best first.

    Bandit logs: IPS, SNIPS, DM and DR (Open Bandit Pipeline's definitions) and replay (Li et
    al. 2011). Logs of sessions: per-decision importance sampling, its weighted version and
    per-decision doubly robust. Each estimate comes with 95% normal and bootstrap intervals,
    its effective sample size, and warnings when the log cannot support it.
    """
    if not log.exists():
        fail(f"no log file {log}")
    if slot is not None and log.suffix == ".parquet":
        fail("--slot reads the JSON-lines export (Parquet logs keep no slots)")
    arm_names = None if arms is None else [arm.strip() for arm in arms.split(",")]

    def source() -> Iterator[LoggedEvents]:
        if log.suffix == ".parquet":
            return read_parquet(log, chunk_size=chunk_size)
        return read_jsonl(
            log, arm_names=arm_names, context_dim=context_dim, chunk_size=chunk_size, slot=slot
        )

    try:
        shape = log_shape(source)
        context = shape.context_shape
        states = n_states or shape.n_states
        candidates = [
            parse_candidate(
                text,
                arm_names=shape.arm_names,
                context_dim=None if context is None else context[-1],
                n_states=states,
            )
            for text in candidate
        ]
        names = None if estimators is None else [e.strip() for e in estimators.split(",")]
        console = Console(stderr=True, quiet=not progress)
        with progress_bar(None, "evaluating", console) as advance:
            reports = evaluate(
                source,
                candidates,
                names,
                sequential=shape.sequential,
                n_states=states,
                gamma=gamma,
                bootstrap=bootstrap,
                seed=seed,
                progress=advance,
            )
    except (LogFormatError, ValueError, OSError) as error:
        fail(str(error))
    title = f"Offline evaluation on {log.name}"
    Console().print(estimates_table(reports, title))
    if plot is not None:
        plot_estimates(reports, plot, title)
        typer.echo(f"plot: {plot}")
    if json_path is not None:
        document = reports_document(reports, log=str(log), seed=seed, bootstrap=bootstrap)
        json_path.write_text(json.dumps(document, indent=2))
        typer.echo(f"results: {json_path}")
