"""The episode runner on the landing-page MDP (notes §3, Table 1) and ``sdm simulate --env
landing-mdp``: shapes, seeding, the step contract with Q-learning, exact greedy values, the CLI."""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pytest
from matplotlib import image
from numpy.typing import ArrayLike
from typer.testing import CliRunner

from sdm_core import dp
from sdm_core.cli import app
from sdm_core.envs import LandingPageMDP
from sdm_core.envs.landing_mdp import PROFIT
from sdm_core.learner import Z_95
from sdm_core.simulation.episodes import (
    Learner,
    build_learner,
    compare_episodes,
    greedy_value,
    reference_values,
    run_episodes,
    simulate_episodes,
)
from sdm_core.tabular import QLearning

ENV = LandingPageMDP()
MODEL = ENV.model()
SPECS = ["qlearning", "linucb", "ucb"]
PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
runner = CliRunner()


@dataclass(kw_only=True)
class RecordingQLearning(QLearning):
    """Q-learning that also keeps every step it learned from."""

    steps: list[tuple[int, int, float, int | None]] = field(default_factory=list, init=False)

    def update(
        self, context: ArrayLike | None, arm: int, reward: float, next_state: object = None
    ) -> None:
        assert isinstance(context, int) and (next_state is None or isinstance(next_state, int))
        self.steps.append((context, arm, reward, next_state))
        super().update(context, arm, reward, next_state)


def test_runs_have_one_return_per_episode_and_a_greedy_value_per_checkpoint() -> None:
    runs = compare_episodes(ENV, SPECS, episodes=120, seeds=[3, 5], n_checkpoints=4)
    assert [(run.label, run.setting) for run in runs] == [
        ("qlearning", "SDM"),
        ("linucb", "CB"),
        ("ucb", "MAB"),
    ]
    for run in runs:
        assert run.seeds == (3, 5) and run.episodes == 120
        assert run.returns.shape == (2, 120)
        assert run.checkpoints.tolist() == [0, 30, 60, 90, 120]
        assert run.greedy_value.shape == (2, 5)
        # A purchase ends the episode, so a return is 0 or one category's profit.
        assert set(np.unique(run.returns)) <= {0.0, *PROFIT}
        assert run.returns.any()
        last_12 = run.returns[:, -12:].mean(axis=1)  # the last 10% of the episodes
        assert run.final_return == pytest.approx(last_12.mean())
        assert run.final_return_half_width == pytest.approx(Z_95 * last_12.std(ddof=1) / 2**0.5)
    assert simulate_episodes(ENV, "qlearning:gamma=0", 10, [0]).setting == "CB"  # myopic


def test_same_seeds_reproduce_the_runs_and_other_seeds_differ() -> None:
    first = compare_episodes(ENV, SPECS, episodes=100, seeds=[0, 1], n_checkpoints=2)
    again = compare_episodes(ENV, SPECS, episodes=100, seeds=[0, 1], n_checkpoints=2)
    other = compare_episodes(ENV, SPECS, episodes=100, seeds=[2, 3], n_checkpoints=2)
    for a, b, c in zip(first, again, other, strict=True):
        np.testing.assert_array_equal(a.returns, b.returns)
        np.testing.assert_array_equal(a.greedy_value, b.greedy_value)
        assert not np.array_equal(a.returns, c.returns)
        assert not np.array_equal(a.returns[0], a.returns[1])  # each seed its own visitors


def test_reference_lines_are_the_dp_optimum_and_the_myopic_policy() -> None:
    references = reference_values(MODEL)
    V_star, _ = dp.finite_horizon_value_iteration(MODEL.P, MODEL.R, horizon=ENV.horizon)
    assert references.optimum == pytest.approx(MODEL.initial @ V_star[0], abs=1e-9)
    myopic = dp.one_hot(MODEL.R.argmax(axis=1), ENV.n_actions)
    V_myopic = dp.policy_evaluation(MODEL.P, MODEL.R, myopic, gamma=1.0)
    assert references.myopic == pytest.approx(MODEL.initial @ V_myopic, abs=1e-9)
    assert (round(references.optimum, 3), round(references.myopic, 3)) == (11.331, 7.771)


def test_q_learning_gets_every_step_and_greedy_values_are_exact() -> None:
    """next_state is the state observed next, None on the step that ends the episode (also
    when the last step is truncated); the greedy value is DP's value of the final Q's argmax."""
    learners: list[Learner] = []

    def new_learner(rng: np.random.Generator) -> Learner:
        policy = RecordingQLearning(n_states=ENV.n_states, n_arms=ENV.n_actions, gamma=1.0)
        learners.append(Learner(policy, ENV.n_states))
        return learners[-1]

    run = run_episodes(ENV, new_learner, episodes=400, seeds=[0], label="q", n_checkpoints=1)
    (learner,) = learners
    assert isinstance(learner.policy, RecordingQLearning)
    steps = learner.policy.steps
    ends = [i for i, step in enumerate(steps) if step[3] is None]
    assert len(ends) == 400  # one terminal step per episode
    for i, (_, _, _, next_state) in enumerate(steps[:-1]):
        if next_state is not None:
            assert steps[i + 1][0] == next_state  # the next step starts where this one went
    lengths = np.diff([-1, *ends])
    assert lengths.max() == ENV.horizon  # some episodes run to the truncated last step
    last_steps = [step for step in steps if ENV.decode(step[0])["step"] == ENV.horizon - 1]
    assert last_steps and all(step[3] is None for step in last_steps)  # learned as terminal
    rewards = np.array([step[2] for step in steps])
    np.testing.assert_array_equal(
        np.add.reduceat(rewards, [0, *np.add(ends[:-1], 1)]), run.returns[0]
    )
    expected = greedy_value(MODEL, learner.policy.Q.argmax(axis=1))
    assert run.greedy_value[0, -1] == expected
    assert run.greedy_value[0, 0] == pytest.approx(greedy_value(MODEL, np.zeros(126, np.int64)))


def test_progress_reports_every_episode_of_every_seed_and_policy() -> None:
    reported: list[int] = []
    compare_episodes(ENV, ["ucb", "qlearning"], 250, [0, 1], progress=reported.append)
    assert sum(reported) == 2 * 2 * 250
    assert max(reported) <= 100


@pytest.mark.parametrize(
    ("specs", "episodes", "message"),
    [
        (["qlearning:n_states=3"], 10, "n_states is taken from the environment"),
        (["qlearning:alpha=2"], 10, "policy 'qlearning:alpha=2': alpha must be in (0, 1]"),
        (["ucb", "ucb"], 10, "two policies are labelled 'ucb'"),
        ([], 10, "no policy to compare"),
        (["ucb"], 0, "episodes must be a whole number >= 1"),
        (["thompson"], 50, "policy 'thompson': bernoulli Thompson sampling needs rewards in"),
    ],
)
def test_bad_runs_are_rejected(specs: list[str], episodes: int, message: str) -> None:
    with pytest.raises(ValueError, match=re.escape(message)):
        compare_episodes(ENV, specs, episodes, [0])


def test_build_learner_fills_in_the_environment_and_episodic_defaults() -> None:
    q = build_learner("qlearning:alpha=0.5", ENV, episodes=10).policy
    assert isinstance(q, QLearning)
    assert (q.n_states, q.n_arms, q.gamma, q.alpha, q.alpha_decay) == (126, 4, 1.0, 0.5, 0.8)
    cb = build_learner("linucb", ENV, episodes=10)
    np.testing.assert_array_equal(cb.context(7), np.eye(126)[7])  # the one-hot state
    assert build_learner("ucb", ENV, episodes=10).context(7) is None


# -- the command line ---------------------------------------------------------------------------


def test_simulate_landing_mdp_prints_the_table_and_writes_the_png(tmp_path: Path) -> None:
    plot, data = tmp_path / "mdp.png", tmp_path / "mdp.json"
    args = ["simulate", "--env", "landing-mdp", "--episodes", "300", "--seeds", "2"]
    args += ["--no-progress", "--plot", str(plot), "--json", str(data)]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output

    expected = compare_episodes(ENV, SPECS, 300, range(2))  # the default policies, one per row
    document = json.loads(data.read_text())
    assert (document["episodes"], document["seeds"]) == (300, [0, 1])
    assert document["optimum"] == pytest.approx(11.331, abs=5e-4)
    for written, run in zip(document["policies"], expected, strict=True):
        assert (written["label"], written["setting"]) == (run.label, run.setting)
        assert written["final_return_mean"] == run.final_return
        assert written["greedy_value_mean"] == run.greedy_value.mean(axis=0).tolist()
        row = next(line for line in result.stdout.splitlines() if f" {run.label} " in line)
        assert run.setting in row
        assert f"{run.final_return:.2f} ± {run.final_return_half_width:.2f}" in row
        assert f"{run.final_greedy_value:.3f}" in row
        assert f"{100 * run.final_greedy_value / 11.331053727985:.1f}%" in row
        assert "11.331" in row and "7.771" in row

    assert plot.read_bytes().startswith(PNG_SIGNATURE)
    pixels = image.imread(plot)
    assert pixels.shape[:2] == (500, 800)
    assert np.ptp(pixels[..., :3]) > 0.5


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (
            ["--env", "landing-mdp", "--horizon", "10"],
            "error: --horizon is for bandit environments",
        ),
        (["--episodes", "10"], "error: --episodes is for sequential environments (landing-mdp)"),
        (
            ["--env", "landing-mdp", "--episodes", "0"],
            "error: --episodes must be at least 1, got 0",
        ),
        (["--env", "landing-mdp", "--policy", "foo"], "error: bad policy spec 'foo': unknown"),
        (["--env", "landing-mdp", "-p", "ucb", "-p", "ucb"], "error: two policies are labelled"),
        (["--env", "landing-mdp", "--env-param", "n=1"], "error: landing-mdp has no parameters"),
        (["--env", "landing-mdp", "--env-seed", "1"], "error: landing-mdp is one fixed MDP"),
        (["--env", "landing-mdp", "-p", "thompson"], "error: policy 'thompson': bernoulli"),
        (["--horizon", "10", "--policy", "qlearning"], "error: qlearning learns from state"),
        (["--env", "casino", "--episodes", "5"], "error: unknown environment 'casino'; choose"),
    ],
)
def test_bad_combinations_exit_2_with_a_one_line_message(args: list[str], message: str) -> None:
    result = runner.invoke(app, ["simulate", "--seeds", "2", "--no-progress", *args])
    assert result.exit_code == 2
    assert result.stderr.startswith(message)
    assert result.stderr.count("\n") == 1
    assert "Traceback" not in result.output
    assert result.stdout == ""
