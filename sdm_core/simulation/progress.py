"""A rich progress bar over the rounds of a simulation, handed to the runner as a callback."""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager

from rich.console import Console
from rich.progress import (
    BarColumn,
    MofNCompleteColumn,
    Progress,
    TextColumn,
    TimeElapsedColumn,
    TimeRemainingColumn,
)

from sdm_core.simulation.loop import ProgressCallback


@contextmanager
def progress_bar(
    total: int | None, description: str = "simulating", console: Console | None = None
) -> Iterator[ProgressCallback]:
    """A bar over ``total`` rounds (rounds x seeds x policies; ``None``: unknown) on stderr; yields
    its callback.

    The bar is drawn only on a terminal; elsewhere (a log file, a test) the callback does nothing.

    >>> with progress_bar(10, console=Console(quiet=True)) as advance:
    ...     advance(10)
    """
    console = console or Console(stderr=True)
    if not console.is_terminal:
        yield _ignore
        return
    with Progress(
        TextColumn("[progress.description]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        TimeRemainingColumn(),
        console=console,
        transient=True,
    ) as bar:
        task = bar.add_task(description, total=total)

        def advance(rounds: int) -> None:
            bar.advance(task, rounds)

        yield advance


def _ignore(rounds: int) -> None:
    """The progress callback when there is no terminal to draw on."""
