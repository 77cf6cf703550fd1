"""The ``sdm`` command line, end to end: ``sdm simulate`` writes what the runner computes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from matplotlib import image
from typer.testing import CliRunner

from sdm_core.cli import app
from sdm_core.envs import make_env
from sdm_core.simulation import compare

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
runner = CliRunner()


def test_help_lists_the_commands() -> None:
    result = runner.invoke(app, ["--help"])
    assert result.exit_code == 0
    assert "simulate" in result.stdout
    result = runner.invoke(app, ["simulate", "--help"])
    assert result.exit_code == 0
    for option in ("--env", "--env-param", "--env-seed", "--policy", "--horizon", "--seeds"):
        assert option in result.stdout


def test_simulate_writes_the_runners_numbers_and_a_real_png(tmp_path: Path) -> None:
    plot, data = tmp_path / "regret.png", tmp_path / "regret.json"
    args = ["simulate", "--env", "landing-pages", "--env-param", "n_pages=4", "--env-seed", "3"]
    args += ["--policy", "ucb", "--policy", "etc:m=20,label=ETC m=20"]
    args += ["--horizon", "400", "--seeds", "4", "--no-progress"]
    result = runner.invoke(app, [*args, "--plot", str(plot), "--json", str(data)])
    assert result.exit_code == 0, result.output

    expected = compare(
        make_env("landing-pages", seed=3, n_pages=4),
        ["ucb", "etc:m=20,label=ETC m=20"],
        400,
        range(4),
    )
    document = json.loads(data.read_text())
    assert document["env"] == "landing-pages"
    assert (document["env_params"], document["env_seed"]) == ({"n_pages": 4}, 3)
    assert (document["horizon"], document["seeds"]) == (400, [0, 1, 2, 3])
    assert [p["label"] for p in document["policies"]] == ["ucb", "ETC m=20"]
    for written, curves in zip(document["policies"], expected, strict=True):
        assert written["mean_regret"] == curves.mean.tolist()
        assert written["lower"] == curves.lower.tolist()
        assert written["upper"] == curves.upper.tolist()
        assert written["final_regret_mean"] == curves.final_regret
        assert written["final_regret_ci95"] == [curves.lower[-1], curves.upper[-1]]
        assert written["mean_reward_per_round"] == curves.mean_reward_per_round
        assert written["total_reward"] == curves.total_reward.tolist()
        assert curves.final_regret > 0.0
        # the table shows the same final regret and interval
        assert curves.label in result.stdout
        assert f"{curves.final_regret:.1f}" in result.stdout
        assert f"[{curves.lower[-1]:.1f}, {curves.upper[-1]:.1f}]" in result.stdout

    assert plot.read_bytes().startswith(PNG_SIGNATURE)
    pixels = image.imread(plot)
    assert pixels.shape[:2] == (500, 800)  # 8 x 5 inches at 100 dpi
    assert np.ptp(pixels[..., :3]) > 0.5  # something is drawn on the white canvas


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--env", "casino"], "error: unknown environment 'casino'; choose one of landing-pages"),
        (["--policy", "foo"], "error: bad policy spec 'foo': unknown algorithm 'foo'"),
        (["--policy", "ucb:delta"], "error: bad policy spec 'ucb:delta': 'delta' is not key=value"),
        (["--policy", "ucb:delta=2"], "error: policy 'ucb:delta=2': delta must be in (0, 1)"),
        (["--horizon", "0"], "error: --horizon must be at least 1 round, got 0"),
        (["--seeds", "0"], "error: --seeds must be at least 1, got 0"),
        (["--policy", "linucb"], "error: linucb needs a context, but the environment has none"),
        (["--env-param", "n_pages"], "error: --env-param expects key=value, got 'n_pages'"),
        (["--env-param", "n_pages=0"], "error: cannot build environment 'landing-pages'"),
        (["--plot", "/no/such/dir/regret.png"], "error: --plot: directory '/no/such/dir'"),
    ],
)
def test_bad_input_exits_2_with_a_one_line_message(args: list[str], message: str) -> None:
    result = runner.invoke(app, ["simulate", "--horizon", "10", "--seeds", "2", *args])
    assert result.exit_code == 2
    assert result.stderr.startswith(message)
    assert result.stderr.count("\n") == 1
    assert "Traceback" not in result.output
    assert result.stdout == ""


@pytest.mark.parametrize(
    ("env", "expected"),
    [
        ("landing-pages", ["etc", "ucb", "epsilon_greedy", "thompson"]),
        ("page-features", ["etc", "ucb", "epsilon_greedy", "thompson", "linucb"]),
    ],
)
def test_default_policies_suit_the_environment(
    env: str, expected: list[str], tmp_path: Path
) -> None:
    data = tmp_path / "regret.json"
    args = ["simulate", "--env", env, "--horizon", "30", "--seeds", "2", "--json", str(data)]
    result = runner.invoke(app, args)
    assert result.exit_code == 0, result.output
    assert [p["label"] for p in json.loads(data.read_text())["policies"]] == expected
