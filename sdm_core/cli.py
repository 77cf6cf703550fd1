"""The ``sdm`` command line: one app, one command per task (``sdm simulate``, ...).

``sdm simulate`` runs bandit policies on a simulated environment over several seeds and reports
their cumulative pseudo-regret (notes §2.1 Eq. 2): a table, optionally a plot like the notes'
Figure 1b and a JSON file of the curves. Bad input exits with code 2 and a one-line message.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated, Any, NoReturn

import typer
from rich.console import Console
from rich.table import Table

from sdm_core.envs import ENVS, make_env
from sdm_core.envs.base import BanditEnv
from sdm_core.simulation import (
    RegretCurves,
    check_specs,
    compare,
    parse_value,
    plot_regret,
    progress_bar,
    summary,
)
from sdm_core.simulation.spec import ParamValue, PolicySpec

#: Policies compared when no ``--policy`` is given; LinUCB joins them on contextual envs.
DEFAULT_POLICIES = ("etc", "ucb", "epsilon_greedy", "thompson")
CONTEXTUAL_POLICIES = ("linucb",)
#: Exit code for bad input, as for a usage error.
BAD_INPUT = 2

app = typer.Typer(
    name="sdm",
    help="sdm: a decision service and the sequential decision making algorithms of the notes.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


@app.callback()
def main() -> None:
    """sdm: a decision service and the sequential decision making algorithms of the notes."""


@app.command()
def simulate(
    env: Annotated[
        str, typer.Option(help=f"Environment to simulate: {', '.join(ENVS)}.")
    ] = "landing-pages",
    env_param: Annotated[
        list[str] | None,
        typer.Option(
            "--env-param", help="Environment parameter key=value (repeatable), e.g. n_pages=10."
        ),
    ] = None,
    env_seed: Annotated[
        int, typer.Option(help="Seed of the environment instance (its arms' true means).")
    ] = 0,
    policy: Annotated[
        list[str] | None,
        typer.Option(
            "--policy",
            "-p",
            help="Policy spec algorithm[:key=value,...] (repeatable), e.g. linucb:delta=0.1,lam=2"
            " or ucb:label=UCB. Default: "
            + ", ".join(DEFAULT_POLICIES)
            + " (and linucb on contextual environments).",
        ),
    ] = None,
    horizon: Annotated[int, typer.Option("--horizon", "-T", help="Rounds T per seed.")] = 10_000,
    seeds: Annotated[int, typer.Option("--seeds", "-n", help="Seeds N (seeds 0..N-1).")] = 20,
    plot: Annotated[
        Path | None, typer.Option(help="Write the regret curves to this PNG file.")
    ] = None,
    json_path: Annotated[
        Path | None,
        typer.Option("--json", help="Write the mean curves and final figures to this JSON file."),
    ] = None,
    progress: Annotated[
        bool, typer.Option("--progress/--no-progress", help="Show a progress bar on stderr.")
    ] = True,
) -> None:
    """Compare bandit policies by their cumulative regret on simulated users (notes §2.1 Eq. 2).

    Prints, per policy, the mean final regret over seeds with its 95% confidence interval, the
    regret per round and the reward per round; --plot draws the regret curves. All policies meet
    the same users on the same seeds.
    """
    if horizon < 1:
        fail(f"--horizon must be at least 1 round, got {horizon}")
    if seeds < 1:
        fail(f"--seeds must be at least 1, got {seeds}")
    for option, path in (("--plot", plot), ("--json", json_path)):
        if path is not None and not path.parent.is_dir():
            fail(f"{option}: directory {str(path.parent)!r} does not exist")
    environment = build_env(env, env_param or [], env_seed)
    specs = parse_specs(policy, environment, horizon)

    started = time.perf_counter()
    try:
        if progress:
            total = len(specs) * seeds * horizon
            with progress_bar(total, f"{env}, {len(specs)} policies") as advance:
                results = compare(environment, specs, horizon, range(seeds), progress=advance)
        else:
            results = compare(environment, specs, horizon, range(seeds))
    except ValueError as error:
        fail(str(error))
    elapsed = time.perf_counter() - started

    console = Console()
    console.print(results_table(results, env, env_seed, elapsed))
    if plot is not None:
        plot_regret(results, plot, env_name=env)
        typer.echo(f"regret plot written to {plot}")
    if json_path is not None:
        document = results_document(results, specs, env, env_param or [], env_seed)
        json_path.write_text(json.dumps(document) + "\n")
        typer.echo(f"results written to {json_path}")


@app.command()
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
    from app.server import serve as run_service  # the library never needs the service

    try:
        run_service(host, port, workers, data_dir, redis_url, access_log)
    except ValueError as error:
        fail(str(error))


def fail(message: str) -> NoReturn:
    """Print ``error: message`` on stderr and exit with code 2 (bad input)."""
    typer.echo(f"error: {message}", err=True)
    raise typer.Exit(BAD_INPUT)


def parse_key_values(items: list[str], option: str) -> dict[str, ParamValue]:
    """``["n_pages=10", ...]`` as ``{"n_pages": 10, ...}``, values typed by ``parse_value``."""
    params: dict[str, ParamValue] = {}
    for item in items:
        key, equals, raw = (part.strip() for part in item.partition("="))
        if not equals or not key or not raw:
            fail(f"{option} expects key=value, got {item!r}")
        if key in params:
            fail(f"{option} {key} is given twice")
        params[key] = parse_value(raw)
    return params


def build_env(name: str, env_params: list[str], env_seed: int) -> BanditEnv:
    """The environment ``name`` of the registry, or exit 2 with the reason it cannot be built."""
    if name not in ENVS:
        fail(f"unknown environment {name!r}; choose one of {', '.join(ENVS)}")
    params = parse_key_values(env_params, "--env-param")
    try:
        return make_env(name, seed=env_seed, **params)
    except (TypeError, ValueError) as error:
        fail(f"cannot build environment {name!r}: {error}")


def parse_specs(texts: list[str] | None, env: BanditEnv, horizon: int) -> list[PolicySpec]:
    """The ``--policy`` specs, or the default set suited to ``env``; exit 2 on a bad spec."""
    if not texts:
        texts = list(DEFAULT_POLICIES)
        if env.context_shape is not None:
            texts += CONTEXTUAL_POLICIES
    try:
        return check_specs(env, texts, horizon)
    except ValueError as error:
        fail(str(error))


def results_table(results: list[RegretCurves], env: str, env_seed: int, elapsed: float) -> Table:
    """One row per policy: final regret, its 95% interval, regret / T and reward per round."""
    first = results[0]
    table = Table(
        title=f"{env} (env seed {env_seed}): T = {first.horizon}, {first.n_seeds} seeds",
        caption=f"pseudo-regret of notes §2.1 Eq. 2; simulated in {elapsed:.1f} s",
    )
    table.add_column("policy")
    table.add_column("regret(T)", justify="right")
    table.add_column("95% CI", justify="right")
    table.add_column("regret / T", justify="right")
    table.add_column("reward / round", justify="right")
    for result in results:
        low, high = result.lower[-1], result.upper[-1]
        interval = "n/a (1 seed)" if result.n_seeds < 2 else f"[{low:.1f}, {high:.1f}]"
        table.add_row(
            result.label,
            f"{result.final_regret:.1f}",
            interval,
            f"{result.final_regret / result.horizon:.4f}",
            f"{result.mean_reward_per_round:.4f}",
        )
    return table


def results_document(
    results: list[RegretCurves],
    specs: list[PolicySpec],
    env: str,
    env_params: list[str],
    env_seed: int,
) -> dict[str, Any]:
    """The run as JSON values: its settings and, per policy, :func:`summary` and its spec."""
    return {
        "env": env,
        "env_params": parse_key_values(env_params, "--env-param"),
        "env_seed": env_seed,
        "horizon": results[0].horizon,
        "seeds": list(results[0].seeds),
        "policies": [
            {"spec": spec.text(), **summary(result)}
            for spec, result in zip(specs, results, strict=True)
        ],
    }


if __name__ == "__main__":
    app(prog_name="sdm")
