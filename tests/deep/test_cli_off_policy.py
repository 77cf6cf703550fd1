"""``sdm train`` with the value-based and off-policy learners: DQN saves a greedy policy, SAC a
squashed one, HER runs on a goal env by name, and their bad parameters exit with code 2."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from typer.testing import CliRunner

from sdm_core.rl.cli import app
from sdm_core.rl.mlp_policy import CategoricalMLPPolicy, SquashedMLPPolicy, load_policy

runner = CliRunner()


def train(*args: str) -> str:
    result = runner.invoke(app, ["train", *args, "--eval-episodes", "2"])
    assert result.exit_code == 0, result.output
    return str(result.output)


def test_dqn_and_sac_through_sdm_train_save_loadable_policies(tmp_path: Path) -> None:
    small = ["-p", "hidden_sizes=16", "-p", "learning_starts=50", "-p", "batch_size=16"]
    out = train(
        "dqn", "--env", "CartPole-v1", "--steps", "300", "--seeds", "2", *small,
        "-p", "double=true", "-p", "dueling=true", "-p", "prioritized=true", "-p", "n_step=3",
        "--save", str(tmp_path / "dqn"), "--json", str(tmp_path / "dqn.json"),
    )  # fmt: skip
    assert out.count("evaluation return") == 2
    summary = json.loads((tmp_path / "dqn.json").read_text())
    assert summary["config"]["dueling"] is True and summary["curve"]["steps"][-1] == 300
    policy = load_policy(tmp_path / "dqn" / "seed-1")
    assert isinstance(policy, CategoricalMLPPolicy) and policy.head == "greedy"
    assert sorted(policy.probabilities(np.zeros(4, np.float32))) == [0.0, 1.0]
    train("sac", "--env", "Pendulum-v1", "--steps", "120", *small, "--save", str(tmp_path / "sac"))
    sac_policy = load_policy(tmp_path / "sac" / "seed-0")
    assert isinstance(sac_policy, SquashedMLPPolicy) and sac_policy.stochastic
    action = sac_policy.act(np.zeros((1, 3), np.float32), np.random.default_rng(0))
    assert action.shape == (1, 1) and abs(float(action[0, 0])) <= 2.0  # Pendulum's bounds


def test_her_through_sdm_train_on_a_goal_env(tmp_path: Path) -> None:
    train(
        "dqn", "--env", "sdm/BitFlipping-v0", "--steps", "200", "-p", "her=future",
        "-p", "her_k=2", "-p", "learning_starts=50", "-p", "hidden_sizes=16",
        "--save", str(tmp_path),
    )  # fmt: skip
    policy = load_policy(tmp_path / "seed-0")
    assert isinstance(policy, CategoricalMLPPolicy) and policy.encoding.kind == "goal"
    obs = {"observation": np.zeros(10), "achieved_goal": np.zeros(10), "desired_goal": np.ones(10)}
    assert policy.act(obs, np.random.default_rng(0)).shape == (1,)


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["dqn", "-p", "her=always"], "her must be one of"),
        (["dqn", "-p", "loss=l1"], "loss must be one of"),
        (["dqn", "--env", "Pendulum-v1", "--steps", "10"], "DQN needs discrete actions"),
        (["sac", "-p", "ent_coef=-1"], "ent_coef must be >= 0"),
        (["td3", "-p", "tau=2"], "tau must be in [0, 1]"),
        (
            ["dqn", "--env", "CartPole-v1", "-p", "her=final", "--steps", "10"],
            "her needs a goal env",
        ),
    ],
)
def test_bad_off_policy_input_exits_with_code_2(args: list[str], message: str) -> None:
    result = runner.invoke(app, ["train", *args])
    assert result.exit_code == 2, result.output
    assert message in result.output
