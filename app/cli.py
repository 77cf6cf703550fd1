"""``sdm serve``: the decision service's command, contributed to the ``sdm`` command line."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from sdm_core.usage import fail, needs_extra


def serve(
    host: Annotated[str, typer.Option(help="Address to listen on.")] = "127.0.0.1",
    port: Annotated[int, typer.Option(help="Port to listen on.")] = 8000,
    workers: Annotated[int, typer.Option(help="Worker processes sharing the state.")] = 1,
    data_dir: Annotated[Path, typer.Option(help="Data directory of the embedded Redis.")] = Path(
        ".sdm"
    ),
    redis_url: Annotated[
        str | None,
        typer.Option(help="External Redis 6.2+ (redis://host:port/0); default: embedded."),
    ] = None,
    access_log: Annotated[bool, typer.Option(help="Log every request.")] = False,
) -> None:
    """Run the decision service (HTTP API at /v1, OpenAPI docs at /docs)."""
    try:
        from app.server import serve as run_service  # the library never needs the service
    except ImportError as error:
        needs_extra("serve", "service", error)

    try:
        run_service(host, port, workers, data_dir, redis_url, access_log)
    except ValueError as error:
        fail(str(error))
