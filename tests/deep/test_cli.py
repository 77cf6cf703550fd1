"""``sdm train``: a run over seeds writes a loadable policy per seed, a learning-curve plot and a
JSON summary; bad input exits with code 2 and a one-line message before any training."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from sdm_core.rl.cli import app
from sdm_core.rl.mlp_policy import CategoricalMLPPolicy, load_policy

runner = CliRunner()


def test_train_saves_policies_a_plot_and_a_json_summary(tmp_path: Path) -> None:
    result = runner.invoke(
        app,
        [
            "train",
            "ppo",
            "--env",
            "CartPole-v1",
            "--steps",
            "1024",
            "--seeds",
            "2",
            "--param",
            "n_envs=2",
            "--param",
            "n_steps=128",
            "--param",
            "hidden_sizes=16,16",
            "--save",
            str(tmp_path / "runs"),
            "--plot",
            str(tmp_path / "curve.png"),
            "--json",
            str(tmp_path / "out.json"),
            "--eval-episodes",
            "3",
        ],
    )
    assert result.exit_code == 0, result.output
    assert result.output.count("evaluation return") == 2
    summary = json.loads((tmp_path / "out.json").read_text())
    assert summary["config"]["hidden_sizes"] == [16, 16] and summary["seeds"] == 2
    assert len(summary["curve"]["per_seed"]) == 2 and summary["curve"]["steps"][-1] == 1024
    assert (tmp_path / "curve.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    for seed in (0, 1):
        policy = load_policy(tmp_path / "runs" / f"seed-{seed}")
        assert isinstance(policy, CategoricalMLPPolicy) and policy.hidden_sizes == [16, 16]
        assert policy.probabilities(np.zeros(4, dtype=np.float32)).sum() == pytest.approx(1.0)


def test_train_runs_on_an_sdm_environment(tmp_path: Path) -> None:
    result = runner.invoke(
        app,
        [
            "train",
            "reinforce",
            "--env",
            "landing-mdp",
            "--steps",
            "200",
            "--eval-episodes",
            "5",
            "--save",
            str(tmp_path),
        ],
    )
    assert result.exit_code == 0, result.output
    policy = load_policy(tmp_path / "seed-0")
    assert isinstance(policy, CategoricalMLPPolicy)
    assert policy.probabilities(0).shape == (4,)  # served on the MDP's state ids


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["train", "nosuch"], "unknown algorithm 'nosuch'"),
        (["train", "ppo", "--env", "NoSuchEnv-v9"], "unknown environment 'NoSuchEnv-v9'"),
        (["train", "ppo", "-p", "clip=0.1"], "unknown parameter(s) clip for ppo"),
        (["train", "ppo", "-p", "n_envs=two"], "bad value for n_envs: 'two' is not an integer"),
        (["train", "ppo", "-p", "gamma=1.5"], "gamma must be in [0, 1]"),
        (["train", "ppo", "-p", "objective=adaptive"], "objective must be one of"),
        (["train", "a2c", "-p", "n_envs"], "--param must be key=value"),
        (["train", "trpo", "--steps", "0"], "must be positive"),
    ],
)
def test_bad_input_exits_with_code_2_and_says_what_is_wrong(args: list[str], message: str) -> None:
    result = runner.invoke(app, args)
    assert result.exit_code == 2
    assert message in result.output
