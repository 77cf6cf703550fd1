"""``sdm simulate``: policies on simulated users, compared on the same seeds.

It runs bandit policies on a simulated environment over several seeds and reports
their cumulative pseudo-regret (notes §2.1 Eq. 2): a table, optionally a plot like the notes'
Figure 1b and a JSON file of the curves. On a sequential environment (``--env landing-mdp``) it
runs ``--episodes`` episodes instead and compares the rows of notes §3, Table 1 (MAB, CB and SDM
policies) by their return against the optimal and the myopic policy's. Bad input exits with
code 2 and a one-line message.
"""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Annotated, Any

import typer
from rich.console import Console
from rich.table import Table

from sdm_core.envs import BANDIT_ENVS, ENVS, SEQUENTIAL_ENVS, make_env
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
from sdm_core.simulation.episodes import (
    EpisodeCurves,
    EpisodicEnv,
    References,
    check_episode_specs,
    compare_episodes,
    reference_values,
)
from sdm_core.simulation.report import episode_summary, plot_episode_returns
from sdm_core.specs import ParamValue, PolicySpec
from sdm_core.usage import fail

#: Policies compared when no ``--policy`` is given; LinUCB joins them on contextual envs.
DEFAULT_POLICIES = ("etc", "ucb", "epsilon_greedy", "thompson")
CONTEXTUAL_POLICIES = ("linucb",)
#: One policy per row of notes §3, Table 1 (SDM, CB, MAB) on sequential environments.
SEQUENTIAL_POLICIES = ("qlearning", "linucb", "ucb")
DEFAULT_HORIZON = 10_000
DEFAULT_EPISODES = 20_000


def simulate(
    env: Annotated[
        str,
        typer.Option(
            help=f"Environment to simulate: {', '.join(BANDIT_ENVS)} (bandits, run for --horizon "
            "rounds)"
            f" or {', '.join(SEQUENTIAL_ENVS)} (sequential, run for --episodes episodes)."
        ),
    ] = "landing-pages",
    env_param: Annotated[
        list[str] | None,
        typer.Option(
            "--env-param", help="Environment parameter key=value (repeatable), e.g. n_pages=10."
        ),
    ] = None,
    env_seed: Annotated[
        int | None,
        typer.Option(help="Seed of a bandit environment's instance (its arms' true means); 0."),
    ] = None,
    policy: Annotated[
        list[str] | None,
        typer.Option(
            "--policy",
            "-p",
            help="Policy spec algorithm[:key=value,...] (repeatable), e.g. linucb:delta=0.1,lam=2"
            " or ucb:label=UCB. Default: "
            + ", ".join(DEFAULT_POLICIES)
            + " (and linucb on contextual environments); on sequential environments "
            + ", ".join(SEQUENTIAL_POLICIES)
            + ".",
        ),
    ] = None,
    horizon: Annotated[
        int | None,
        typer.Option("--horizon", "-T", help=f"Bandits: rounds T per seed ({DEFAULT_HORIZON})."),
    ] = None,
    episodes: Annotated[
        int | None,
        typer.Option(
            "--episodes", "-E", help=f"Sequential: episodes per seed ({DEFAULT_EPISODES})."
        ),
    ] = None,
    seeds: Annotated[int, typer.Option("--seeds", "-n", help="Seeds N (seeds 0..N-1).")] = 20,
    plot: Annotated[
        Path | None,
        typer.Option(help="Write the regret curves (episode returns if sequential) to this PNG."),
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

    With --env landing-mdp (notes §3): Q-learning (SDM), a contextual bandit on the state (CB) and
    a context-free bandit (MAB) run --episodes episodes; the table gives each policy's mean return
    over the last 10% of episodes, the exact return of its greedy policy, and the optimal and
    myopic returns; --plot draws the moving-average returns.
    """
    if env not in ENVS:
        fail(f"unknown environment {env!r}; choose one of {', '.join(ENVS)}")
    if seeds < 1:
        fail(f"--seeds must be at least 1, got {seeds}")
    for option, path in (("--plot", plot), ("--json", json_path)):
        if path is not None and not path.parent.is_dir():
            fail(f"{option}: directory {str(path.parent)!r} does not exist")
    if env in SEQUENTIAL_ENVS:
        if horizon is not None:
            fail(f"--horizon is for bandit environments; {env} runs --episodes episodes")
        if env_param:
            fail(f"{env} has no parameters; leave out --env-param")
        if env_seed is not None:
            fail(f"{env} is one fixed MDP; leave out --env-seed (--seeds sets the randomness)")
        simulate_sequential(env, policy, episodes, seeds, plot, json_path, progress)
        return
    if episodes is not None:
        fail(
            f"--episodes is for sequential environments ({', '.join(SEQUENTIAL_ENVS)}); "
            f"{env} runs --horizon rounds"
        )
    horizon = DEFAULT_HORIZON if horizon is None else horizon
    env_seed = 0 if env_seed is None else env_seed
    if horizon < 1:
        fail(f"--horizon must be at least 1 round, got {horizon}")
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


def simulate_sequential(
    name: str,
    texts: list[str] | None,
    episodes: int | None,
    seeds: int,
    plot: Path | None,
    json_path: Path | None,
    progress: bool,
) -> None:
    """``sdm simulate`` on a sequential environment: the Table 1 comparison of notes §3."""
    episodes = DEFAULT_EPISODES if episodes is None else episodes
    if episodes < 1:
        fail(f"--episodes must be at least 1, got {episodes}")
    environment: EpisodicEnv = make_env(name)
    try:
        specs = check_episode_specs(environment, texts or list(SEQUENTIAL_POLICIES), episodes)
    except ValueError as error:
        fail(str(error))
    references = reference_values(environment.model())

    started = time.perf_counter()
    try:
        if progress:
            total = len(specs) * seeds * episodes
            with progress_bar(total, f"{name}, {len(specs)} policies") as advance:
                results = compare_episodes(
                    environment, specs, episodes, range(seeds), progress=advance
                )
        else:
            results = compare_episodes(environment, specs, episodes, range(seeds))
    except ValueError as error:
        fail(str(error))
    elapsed = time.perf_counter() - started

    Console().print(episodes_table(results, references, name, elapsed))
    if plot is not None:
        plot_episode_returns(results, plot, references=references, env_name=name)
        typer.echo(f"returns plot written to {plot}")
    if json_path is not None:
        document = {
            "env": name,
            "episodes": episodes,
            "seeds": list(results[0].seeds),
            "optimum": references.optimum,
            "myopic": references.myopic,
            "policies": [
                {"spec": spec.text(), **episode_summary(result)}
                for spec, result in zip(specs, results, strict=True)
            ],
        }
        json_path.write_text(json.dumps(document) + "\n")
        typer.echo(f"results written to {json_path}")


def episodes_table(
    results: list[EpisodeCurves], references: References, env: str, elapsed: float
) -> Table:
    """One row per policy: its Table 1 row, the return of its last 10% of episodes with a 95%
    interval, its greedy policy's exact return, the optimal and myopic returns, % of optimum."""
    first = results[0]
    table = Table(
        title=f"{env}: {first.episodes} episodes, {first.n_seeds} seeds",
        caption="return: mean of the last 10% of episodes ± 95% CI over seeds; greedy: exact "
        f"return of the learned greedy policy (DP), % of opt. its share of the optimum; "
        f"simulated in {elapsed:.1f} s",
    )
    for column in ("policy", "setting", "return", "greedy", "optimum", "myopic", "% of opt."):
        table.add_column(column, justify="left" if column in ("policy", "setting") else "right")
    for result in results:
        half = result.final_return_half_width
        spread = "" if result.n_seeds < 2 else f" ± {half:.2f}"
        table.add_row(
            result.label,
            result.setting,
            f"{result.final_return:.2f}{spread}",
            f"{result.final_greedy_value:.3f}",
            f"{references.optimum:.3f}",
            f"{references.myopic:.3f}",
            f"{100 * result.final_greedy_value / references.optimum:.1f}%",
        )
    return table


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
    """The bandit environment ``name`` of ``ENVS``, or exit 2 with why it cannot be built."""
    params = parse_key_values(env_params, "--env-param")
    try:
        env: BanditEnv = make_env(name, seed=env_seed, **params)
        return env
    except (TypeError, ValueError) as error:
        fail(f"cannot build environment {name!r}: {error}")


def parse_specs(texts: list[str] | None, env: BanditEnv, horizon: int) -> list[PolicySpec]:
    """The ``--policy`` specs, or the default set suited to ``env``; exit 2 on a bad spec."""
    if not texts:
        texts = list(DEFAULT_POLICIES)
        if env.context_shape is not None:
            texts += CONTEXTUAL_POLICIES
    for text in texts:
        if text.partition(":")[0].strip() == "qlearning":
            fail(f"qlearning learns from state transitions; run it on {', '.join(SEQUENTIAL_ENVS)}")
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
