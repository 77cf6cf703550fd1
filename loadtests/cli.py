"""``sdm loadtest``: the load test's command, contributed to the ``sdm`` command line."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from sdm_core.usage import fail, needs_extra


def loadtest(
    host: Annotated[
        str | None,
        typer.Option(help="Service to load, e.g. http://10.0.0.5:8000; default: start one here."),
    ] = None,
    users: Annotated[int, typer.Option(help="Simulated users (app front ends).")] = 50,
    spawn_rate: Annotated[float, typer.Option(help="Users started per second.")] = 10.0,
    duration: Annotated[float, typer.Option(help="Seconds of load.")] = 60.0,
    workers: Annotated[
        int, typer.Option(help="API worker processes of the service started here.")
    ] = 1,
    redis_url: Annotated[
        str | None,
        typer.Option(
            help="Redis of the service started here (default: embedded); with --host, the "
            "service's Redis, read for its CPU time only."
        ),
    ] = None,
    api_key: Annotated[
        str | None,
        typer.Option(
            envvar="SDM_LOADTEST_API_KEY", help="With --host: an admin key (creates the policies)."
        ),
    ] = None,
    client_key: Annotated[
        str | None,
        typer.Option(help="With --host: the users' client key (default: --api-key)."),
    ] = None,
    out: Annotated[Path, typer.Option(help="Directory for the report.")] = Path("loadtest-report"),
    locust_processes: Annotated[
        int, typer.Option(help="Locust processes generating the load (>1: a master and workers).")
    ] = 1,
    think_time: Annotated[
        float, typer.Option(help="Mean seconds between two visitors of one user.")
    ] = 0.2,
    seed: Annotated[int, typer.Option(help="Seed of the simulated visitors.")] = 0,
) -> None:
    """Load-test the service with simulated users: speed, CPU, regret, and no reward lost.

    Starts the service (unless --host), creates fresh policies (linucb, thompson, ucb and
    qlearning), runs Locust headless with bandit visitors and Q-learning sessions of sdm_core's
    simulators, waits for the default rewards, and writes report.md, report.json and plots to
    --out. Exit code 1 when the check fails: the server's learned counts must equal what the
    clients sent and were told. Needs locust (pip install '.\\[loadtest]' from the checkout).
    """
    try:  # the library never needs locust
        from loadtests.runner import LoadtestError, LoadtestOptions, run_loadtest
    except ImportError as error:
        needs_extra("loadtest", "loadtest", error)
    options = LoadtestOptions(
        host=host,
        users=users,
        spawn_rate=spawn_rate,
        duration=duration,
        workers=workers,
        redis_url=redis_url,
        api_key=api_key,
        client_key=client_key,
        out=out,
        locust_processes=locust_processes,
        think_time=think_time,
        seed=seed,
    )
    try:
        result = run_loadtest(options, echo=typer.echo)
    except LoadtestError as error:
        fail(str(error))
    if not result.passed:
        raise typer.Exit(1)
