"""How every ``sdm`` command reports bad input: one line on stderr and exit code 2."""

from __future__ import annotations

from typing import NoReturn

import typer

#: Exit code for bad input, as for a usage error.
BAD_INPUT = 2


def fail(message: str) -> NoReturn:
    """Print ``error: message`` on stderr and exit with code 2 (bad input)."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(BAD_INPUT)


def needs_extra(command: str, extra: str, error: ImportError) -> NoReturn:
    """Exit 2 saying which extra brings what ``command`` could not import."""
    fail(f"sdm {command} needs the [{extra}] extra ({error}): pip install '.[{extra}]'")
