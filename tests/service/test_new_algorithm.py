"""A new algorithm is its file and one registry line: a toy one, defined in the tests and
registered from outside the library (in process, and through the ``sdm.algorithms`` entry
points for a service), runs through simulation, offline evaluation and the service, with no
other file edited. (It learns with the counting update the service already applies in Redis.)
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from sdm_core import policies
from sdm_core.envs import make_env
from sdm_core.ope import evaluate_log
from sdm_core.simulation import simulate
from tests.calls import decide, reward
from tests.servers import REPO, Service, running

TOY = "toy-greedy"
TARGET = "tests.toy_algorithm:GreedyMean"


def plugin_path(directory: Path) -> str:
    """A directory that installs the toy algorithm as a package would: an ``sdm.algorithms``
    entry point in a dist-info, found on ``PYTHONPATH``."""
    info = directory / "sdm_toy-0.1.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text("Metadata-Version: 2.1\nName: sdm-toy\nVersion: 0.1\n")
    (info / "entry_points.txt").write_text(f"[sdm.algorithms]\n{TOY} = {TARGET}\n")
    return os.pathsep.join([str(directory), str(REPO)])


def test_a_toy_algorithm_runs_through_simulation_evaluation_and_the_service(
    tmp_path: Path,
) -> None:
    policies.register(TOY, TARGET)
    try:
        run = simulate(make_env("landing-pages", seed=0), TOY, horizon=300, seeds=range(3))
        assert run.cumulative_regret.shape == (3, 300)
        assert np.all(np.diff(run.cumulative_regret, axis=1) >= 0)  # regret only grows

        service = Service(tmp_path / "service", env={"PYTHONPATH": plugin_path(tmp_path / "p")})
        rng = np.random.default_rng(0)
        with running(service), service.client() as client:
            body = {"name": "toy", "algorithm": TOY, "arms": ["a", "b", "c"], "exploration": 0.2}
            created = client.post("/v1/policies", json=body)
            assert created.status_code == 201, created.text
            for i in range(300):
                decision = decide(client, "toy", event_id=f"t{i}")
                value = float(rng.random() < {"a": 0.2, "b": 0.5, "c": 0.3}[decision["arm"]])
                assert reward(client, "toy", f"t{i}", value) == "accepted"
            stats = client.get("/v1/policies/toy/stats").json()
            assert sum(arm["n"] for arm in stats["arms"].values()) == 300
            log = tmp_path / "toy.jsonl"
            log.write_text(client.get("/v1/policies/toy/events").text)

        evaluation = evaluate_log(log, [TOY, "ucb"], ["ips", "snips"], arm_names=["a", "b", "c"])
        by_label = {report.label: report for report in evaluation.candidates}
        assert set(by_label) == {TOY, "ucb"}
        for report in evaluation.candidates:
            estimate = report.estimates["snips"]
            assert 0.0 <= estimate.value <= 1.0 and np.isfinite(estimate.value)
        assert json.loads(log.read_text().splitlines()[0])["propensity"] > 0
    finally:
        policies.unregister(TOY)
