"""The ``sdm`` command line, composed from the commands that packages contribute.

Each command is an entry point of the ``sdm.commands`` group (``name = "module:function"`` or a
Typer app for a group of subcommands), as pytest plugins and Flask's CLI are: the library brings
``simulate`` and ``evaluate``, the service ``serve``, the load tests ``loadtest``. A command's
module is imported only when that command runs (``sdm --help`` imports them all), so ``sdm
serve`` does not import the simulations, and a command whose extra is not installed says which
one to install. Bad input exits with code 2 and a one-line message (:mod:`sdm_core.usage`).
"""

from __future__ import annotations

from importlib.metadata import EntryPoint, entry_points

import typer
from typer import _click as click  # typer's own copy of click, which its groups extend
from typer.core import TyperGroup

from sdm_core.usage import needs_extra

#: The entry-point group of the commands.
GROUP = "sdm.commands"
#: The extra that brings what each command needs beyond the library.
EXTRAS = {"serve": "service", "loadtest": "loadtest", "train": "deep"}


def commands() -> dict[str, EntryPoint]:
    return {point.name: point for point in entry_points(group=GROUP)}


class Commands(TyperGroup):
    """The root group: its commands are the entry points, each loaded when it is needed."""

    def list_commands(self, ctx: click.Context) -> list[str]:
        return sorted(commands())

    def get_command(self, ctx: click.Context, cmd_name: str) -> click.Command | None:
        point = commands().get(cmd_name)
        if point is None:
            return None
        try:
            target = point.load()
        except ImportError as error:
            return unavailable(cmd_name, error)
        if isinstance(target, typer.Typer):
            return typer.main.get_command(target)
        single = typer.Typer(add_completion=False)
        single.command(cmd_name)(target)
        return typer.main.get_command(single)


def unavailable(name: str, error: ImportError) -> click.Command:
    """A stand-in for a command whose dependencies are not installed: it says which extra to
    install, whatever its arguments."""
    extra = EXTRAS.get(name, "all")
    stand_in = typer.Typer(add_completion=False)
    everything = {"allow_extra_args": True, "ignore_unknown_options": True}

    @stand_in.command(name, help=f"(not installed: needs [{extra}])", context_settings=everything)
    def command() -> None:
        needs_extra(name, extra, error)

    return typer.main.get_command(stand_in)


app = typer.Typer(
    name="sdm",
    cls=Commands,
    help="sdm: a decision service and the sequential decision making algorithms of the notes.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def main() -> None:
    """sdm: a decision service and the sequential decision making algorithms of the notes."""


if __name__ == "__main__":
    app(prog_name="sdm")
