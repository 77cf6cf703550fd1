"""``sdm train ALGO --env ENV --steps N --seeds S [--param k=v] [--save DIR] [--plot PNG]
[--json FILE]``: train a policy-gradient algorithm over seeds, with a progress bar showing the
running return, a learning-curve plot with a 95% band over seeds, and the saved policies.

Each seed's policy is saved in ``DIR/seed-{i}`` (``policy.json`` + ``weights.npz``) and loads
without torch::

    from sdm_core.rl.mlp_policy import load_policy
    policy = load_policy("DIR/seed-0")

:func:`train_command` is the command function (the ``sdm`` app registers it);
``python -m sdm_core.rl.cli train ...`` runs it on its own. Bad input exits with code 2 and a
one-line message, before any training starts.
"""

from __future__ import annotations

import json
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import Annotated, Any

import numpy as np
import typer
from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

from sdm_core.cli_errors import fail
from sdm_core.envs import SEQUENTIAL_ENVS
from sdm_core.rl.algorithms import ALGORITHMS, load, make_config
from sdm_core.rl.curves import LearningCurve, plot_learning_curve
from sdm_core.rl.vec_env import make_env


def parse_params(pairs: list[str]) -> dict[str, str]:
    params: dict[str, str] = {}
    for pair in pairs:
        key, sep, value = pair.partition("=")
        if not sep or not key:
            raise ValueError(f"--param must be key=value, got {pair!r}")
        params[key.strip()] = value.strip()
    return params


@contextmanager
def progress_bar(total: int, console: Console) -> Iterator[Any]:
    """A bar over all env steps of all seeds with the recent mean return; silent off a
    terminal."""
    if not console.is_terminal:
        yield lambda description, done: None
        return
    columns = (
        TextColumn("[progress.description]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
    )
    with Progress(*columns, console=console, transient=True) as bar:
        task = bar.add_task("training", total=total)

        def update(description: str, done: int) -> None:
            bar.update(task, completed=done, description=description)

        yield update


def train_command(
    algorithm: Annotated[str, typer.Argument(help=f"One of: {', '.join(ALGORITHMS)}.")],
    env: Annotated[
        str,
        typer.Option(
            help=f"A Gymnasium id (e.g. CartPole-v1) or an sdm env ({', '.join(SEQUENTIAL_ENVS)})."
        ),
    ] = "CartPole-v1",
    steps: Annotated[int, typer.Option(help="Environment steps per seed.")] = 100_000,
    seeds: Annotated[int, typer.Option(help="Seeds 0..S-1, one run each.")] = 1,
    param: Annotated[
        list[str] | None,
        typer.Option("--param", "-p", help="Hyperparameter key=value (repeatable), e.g. n_envs=8."),
    ] = None,
    save: Annotated[
        Path | None, typer.Option(help="Save each seed's policy in DIR/seed-i.")
    ] = None,
    plot: Annotated[Path | None, typer.Option(help="Write the learning curve to this PNG.")] = None,
    json_path: Annotated[
        Path | None, typer.Option("--json", help="Write curves and evaluations to this JSON file.")
    ] = None,
    eval_episodes: Annotated[
        int, typer.Option(help="Deterministic evaluation episodes per seed after training.")
    ] = 10,
) -> None:
    """Train ALGO on ENV for each seed; print each seed's evaluation return."""
    from sdm_core.rl.evaluation import evaluate

    if steps < 1 or seeds < 1 or eval_episodes < 1:
        fail("--steps, --seeds and --eval-episodes must be positive")
    try:
        config = make_config(algorithm, parse_params(param or []))
        make_env(env).close()
    except (ValueError, ImportError) as error:
        fail(str(error))
    module = load(algorithm)
    console = Console(stderr=True)
    results, evaluations = [], []
    started = time.perf_counter()
    with progress_bar(steps * seeds, console) as update:
        for seed in range(seeds):

            def progress(done: int, recent: float, seed: int = seed) -> None:
                update(f"seed {seed}: return {recent:7.1f}", seed * steps + min(done, steps))

            try:
                result = module.train(env, config, steps=steps, seed=seed, progress=progress)
            except ValueError as error:  # an algorithm that cannot run on this env says so
                fail(str(error))  # at its start, before any step
            evaluation = evaluate(result.policy, env, n_episodes=eval_episodes, seed=10_000 + seed)
            typer.echo(
                f"{algorithm} on {env}, seed {seed}: evaluation return {evaluation} "
                f"after {result.env_steps} steps in {result.seconds:.1f} s"
            )
            if save is not None:
                result.save(save / f"seed-{seed}")
            results.append(result)
            evaluations.append(evaluation)
    curve = LearningCurve.of(
        [r.episodes.steps for r in results], [r.episodes.returns for r in results], steps
    )
    if save is not None:
        typer.echo(
            f"saved policies in {save}/seed-*; load one with "
            f"sdm_core.rl.mlp_policy.load_policy('{save}/seed-0')"
        )
    if plot is not None:
        plot_learning_curve(curve, plot, title=f"{algorithm} on {env}")
        typer.echo(f"wrote {plot}")
    if json_path is not None:
        summary = {
            "algorithm": algorithm,
            "env": env,
            "steps": steps,
            "seeds": seeds,
            "config": {k: list(v) if isinstance(v, tuple) else v for k, v in vars(config).items()},
            "evaluations": [
                {
                    "seed": i,
                    "mean": e.mean,
                    "half_width_95": e.half_width,
                    "returns": e.returns.tolist(),
                }
                for i, e in enumerate(evaluations)
            ],
            "evaluation_mean": float(np.mean([e.mean for e in evaluations])),
            "seconds": time.perf_counter() - started,
            "curve": curve.to_dict(),
        }
        json_path.write_text(json.dumps(summary, indent=2) + "\n")
        typer.echo(f"wrote {json_path}")


app = typer.Typer(add_completion=False, pretty_exceptions_enable=False, no_args_is_help=True)
app.command("train")(train_command)


@app.callback()
def main() -> None:
    """Train RL algorithms (the ``sdm train`` command on its own)."""


if __name__ == "__main__":
    app()
