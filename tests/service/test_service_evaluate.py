"""Offline evaluation end to end: the service logs a simulated run, the log is exported, and
``sdm evaluate`` on the export and ``POST /v1/policies/{name}/evaluate`` give the same numbers.
"""

from __future__ import annotations

import json
import uuid
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from typer.testing import CliRunner

from sdm_core.bandits import EpsilonGreedy, LinUCB
from sdm_core.cli import app
from sdm_core.envs import ContextualVisitors, LandingPageMDP
from sdm_core.ope import evaluate_log
from sdm_core.ope.targets import FixedDistribution
from tests.servers import Service, running
from tests.service.test_service_api import assert_problem

ARMS = ["spring-sale", "new-arrivals", "bestsellers"]
ENV = ContextualVisitors.random(n_pages=3, seed=0, link="linear")
EVENTS = 1500


def logged_run(client: httpx.Client, events: int = EVENTS) -> str:
    """A policy that decides uniformly at random (exploration 1), driven by simulated
    visitors: the log replay and IPS are at their best on."""
    name = f"eval-{uuid.uuid4().hex[:8]}"
    body = {
        "name": name,
        "algorithm": "linucb",
        "arms": ARMS,
        "context_dim": ENV.context_dim,
        "exploration": 1.0,
    }
    assert client.post("/v1/policies", json=body).status_code == 201
    rng = np.random.default_rng(11)
    for i in range(events):
        x = ENV.sample_context(rng)
        decision = client.post(
            f"/v1/policies/{name}/decide", json={"context": x.tolist(), "event_id": f"v{i}"}
        ).json()
        reward = ENV.sample_reward(x, ARMS.index(decision["arm"]), rng)
        response = client.post(
            f"/v1/policies/{name}/rewards", json={"event_id": f"v{i}", "reward": reward}
        )
        assert response.json()["status"] == "accepted"
    return name


def candidates() -> list[dict[str, Any] | str]:
    """A LinUCB trained on other visitors (good), a policy stuck on the worst page (bad), and a
    LinUCB that learns from the log (replay and progressive validation)."""
    rng = np.random.default_rng(5)
    trained = LinUCB(n_arms=3, context_dim=ENV.context_dim)
    for _ in range(3000):
        x = ENV.sample_context(rng)
        arm = trained.select(x, rng).arm
        trained.update(x, arm, ENV.sample_reward(x, arm, rng))
    contexts = np.stack([ENV.sample_context(rng) for _ in range(5000)])
    worst = int(np.argmin(np.mean([ENV.expected_rewards(x) for x in contexts], axis=0)))
    stuck = EpsilonGreedy(n_arms=3, epsilon=0.0)
    stuck.update(None, worst, 1.0)
    for arm in set(range(3)) - {worst}:
        stuck.update(None, arm, 0.0)
    return [
        {**trained.to_dict(), "label": "trained-linucb"},
        {**stuck.to_dict(), "label": "worst-page"},
        "linucb:label=learning-linucb",
    ]


@pytest.fixture(scope="module")
def logged(embedded_service: Service) -> str:
    with embedded_service.client() as client:
        return logged_run(client)


def test_the_cli_on_the_export_and_the_endpoint_agree(
    embedded_service: Service, logged: str, tmp_path: Path
) -> None:
    with embedded_service.client() as client:
        export = client.get(f"/v1/policies/{logged}/events").text
        log = tmp_path / "events.jsonl"
        log.write_text(export)
        request = {"candidates": candidates(), "bootstrap": 100, "seed": 3}
        response = client.post(f"/v1/policies/{logged}/evaluate", json=request, timeout=120)
    assert response.status_code == 200, response.text
    served = response.json()
    assert served["events"] == EVENTS

    out = tmp_path / "cli.json"
    plot = tmp_path / "estimates.png"
    args = ["evaluate", "--log", str(log), "--bootstrap", "100", "--seed", "3"]
    args += ["--json", str(out), "--plot", str(plot), "--no-progress"]
    for candidate in candidates():
        args += ["--candidate", candidate if isinstance(candidate, str) else json.dumps(candidate)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "1. trained-linucb" in result.output and plot.stat().st_size > 10_000
    assert json.loads(out.read_text())["candidates"] == served["candidates"]

    ranked = [c["label"] for c in served["candidates"]]
    assert ranked.index("trained-linucb") < ranked.index("worst-page")
    by_label = {c["label"]: c["estimates"] for c in served["candidates"]}
    for estimator in ("ips", "snips", "dm", "dr", "replay"):
        good, bad = by_label["trained-linucb"][estimator], by_label["worst-page"][estimator]
        assert good["value"] > bad["value"], estimator
        assert good["normal_ci"][0] <= good["value"] <= good["normal_ci"][1]
    assert served["candidates"][ranked.index("learning-linucb")]["learning"] is True


def test_evaluation_refuses_what_it_cannot_do(embedded_service: Service, logged: str) -> None:
    with embedded_service.client() as client:
        url = f"/v1/policies/{logged}/evaluate"
        assert_problem(client.post(url, json={"candidates": []}), 422, "candidates")
        bad_estimator = {"candidates": ["ucb"], "estimators": ["pdis"]}
        assert_problem(client.post(url, json=bad_estimator), 422, "estimators")
        unknown = {"candidates": ["nope:x=1"]}
        assert_problem(client.post(url, json=unknown), 422, "candidates")
        missing = {"candidates": [{"policy": "no-such-policy"}]}
        assert_problem(client.post(url, json=missing), 422, "candidates")
        assert_problem(
            client.post("/v1/policies/no-such/evaluate", json={"candidates": ["ucb"]}), 404
        )
        small = logged_run(client, events=20)
        assert_problem(
            client.post(f"/v1/policies/{small}/evaluate", json={"candidates": ["ucb"]}),
            422,
            "name",
        )


def test_a_live_policy_can_be_a_candidate_on_a_log_of_sessions(embedded_service: Service) -> None:
    env = LandingPageMDP()
    name = f"eval-q-{uuid.uuid4().hex[:8]}"
    with embedded_service.client() as client:
        body = {
            "name": name,
            "algorithm": "qlearning",
            "arms": list(env.action_names),
            "n_states": env.n_states,
            "params": {"gamma": 1.0, "alpha": 0.5, "alpha_decay": 0.5},
            "exploration": 0.5,
        }
        assert client.post("/v1/policies", json=body).status_code == 201
        rng = np.random.default_rng(2)
        for episode in range(400):
            state, _ = env.reset(seed=int(rng.integers(2**31)))
            for step in range(env.horizon):
                event = f"s{episode}-{step}"
                decision = client.post(
                    f"/v1/policies/{name}/decide",
                    json={"session_id": f"s{episode}", "state": state, "event_id": event},
                ).json()
                state, reward, terminated, truncated, _ = env.step(
                    env.action_names.index(decision["arm"])
                )
                done = terminated or truncated
                transition = {"done": True} if done else {"next_state": state}
                client.post(
                    f"/v1/policies/{name}/rewards",
                    json={"event_id": event, "reward": reward, **transition},
                ).raise_for_status()
                if done:
                    break
        request = {"candidates": [{"policy": name, "label": "live"}], "bootstrap": 50}
        response = client.post(f"/v1/policies/{name}/evaluate", json=request, timeout=120)
    assert response.status_code == 200, response.text
    (report,) = response.json()["candidates"]
    assert report["label"] == "live" and not report["learning"]
    assert set(report["estimates"]) == {"pdis", "wpdis", "pddr"}
    assert report["estimates"]["pdis"]["n"] == 400


def their_distribution(contexts: np.ndarray) -> np.ndarray:
    """Another system's policy: a softmax of a linear score of the visitor."""
    weights = np.random.default_rng(9).normal(size=(contexts.shape[1], len(ARMS)))
    scores = contexts @ weights
    e = np.exp(scores - scores.max(axis=1, keepdims=True))
    result: np.ndarray = e / e.sum(axis=1, keepdims=True)
    return result


def test_another_systems_policy_gets_the_same_figures_from_the_endpoint_python_and_the_cli(
    embedded_service: Service, logged: str, tmp_path: Path
) -> None:
    """A distribution for every logged decision, sent inline by event id to the endpoint, given
    to ``evaluate_log`` as an array and to ``sdm evaluate`` as a side file: the same figures,
    with the logging policy's observed value and the baselines next to them; and reward
    predictions sent the same way replace the fitted model wherever DM and DR use one."""
    with embedded_service.client() as client:
        export = client.get(f"/v1/policies/{logged}/events").text
    records = [json.loads(line) for line in export.splitlines()]
    ids = [r["event_id"] for r in records]
    pi = their_distribution(np.array([r["context"] for r in records]))
    q = np.clip(0.3 + 0.1 * pi, 0.0, 1.0)  # made-up predictions: only their use is checked
    theirs = {i: dict(zip(ARMS, row, strict=True)) for i, row in zip(ids, pi.tolist(), strict=True)}
    predictions = {i: row for i, row in zip(ids, q.tolist(), strict=True)}
    estimators = ["ips", "snips", "dr", "sndr", "switch_dr", "replay"]
    request = {
        "candidates": [{"label": "theirs", "probabilities": theirs}, "ucb:label=learning-ucb"],
        "estimators": estimators,
        "bootstrap": 50,
        "seed": 2,
        "baseline_arm": ARMS[1],
    }
    with embedded_service.client() as client:
        url = f"/v1/policies/{logged}/evaluate"
        served = client.post(url, json=request, timeout=120)
        predicted = client.post(
            url, json={**request, "reward_predictions": predictions}, timeout=120
        )
    assert served.status_code == 200, served.text
    assert predicted.status_code == 200, predicted.text
    log = tmp_path / "events.jsonl"
    log.write_text(export)
    python = evaluate_log(
        log,
        [FixedDistribution("theirs", pi), "ucb:label=learning-ucb"],
        estimators,
        arm_names=ARMS,
        bootstrap=50,
        seed=2,
        baseline_arm=ARMS[1],
    ).to_dict()
    side = tmp_path / "theirs.jsonl"
    side.write_text("".join(json.dumps({"event_id": i, "p": theirs[i]}) + "\n" for i in ids))
    out = tmp_path / "cli.json"
    args = ["evaluate", "--log", str(log), "--candidate", f"file:{side},label=theirs"]
    args += ["--candidate", "ucb:label=learning-ucb", "--estimators", ",".join(estimators)]
    args += ["--bootstrap", "50", "--seed", "2", "--baseline-arm", ARMS[1], "--json", str(out)]
    result = CliRunner().invoke(app, [*args, "--no-progress"])
    assert result.exit_code == 0, result.output
    cli = json.loads(out.read_text())
    document = served.json()
    for key in ("candidates", "baselines", "logging_policy", "reward_model"):
        assert document[key] == python[key] == cli[key], key
    assert [b["label"] for b in document["baselines"]] == ["uniform random", f"always {ARMS[1]}"]
    assert document["logging_policy"]["n"] == EVENTS
    # the predictions replaced the model: DR is their formula
    by_label = {c["label"]: c for c in predicted.json()["candidates"]}
    rows = np.arange(EVENTS)
    arms = np.array([ARMS.index(r["arm"]) for r in records])
    rewards = np.array([r["reward"] for r in records])
    propensities = np.array([r["propensity"] for r in records])
    dr = (pi * q).sum(1) + pi[rows, arms] / propensities * (rewards - q[rows, arms])
    assert by_label["theirs"]["estimates"]["dr"]["value"] == pytest.approx(dr.mean(), rel=1e-12)
    assert predicted.json()["reward_model"]["model"]["kind"] == "supplied"


def test_the_endpoint_can_evaluate_a_time_range(embedded_service: Service, logged: str) -> None:
    with embedded_service.client() as client:
        records = [
            json.loads(line)
            for line in client.get(f"/v1/policies/{logged}/events").text.splitlines()
        ]
        middle = records[len(records) // 2]["timestamp"]
        request = {"candidates": ["ucb"], "estimators": ["ips"], "bootstrap": 0, "since": middle}
        response = client.post(f"/v1/policies/{logged}/evaluate", json=request, timeout=120)
        assert response.status_code == 200, response.text
        later = sum(r["timestamp"] >= middle for r in records)
        assert response.json()["events"] == later and response.json()["since"] == middle
        bad: dict[str, Any] = {"candidates": ["ucb"], "baseline_arm": "nope"}
        assert_problem(
            client.post(f"/v1/policies/{logged}/evaluate", json=bad), 422, "baseline_arm"
        )
        bad = {"candidates": ["ucb"], "estimators": ["switch_dr:lambda=big"]}
        assert_problem(client.post(f"/v1/policies/{logged}/evaluate", json=bad), 422, "estimators")
        bad = {"candidates": ["ucb"], "estimators": ["dr"], "reward_predictions": {"v0": [0.1] * 3}}
        response = client.post(f"/v1/policies/{logged}/evaluate", json=bad, timeout=60)
        assert_problem(response, 422, "reward_predictions")
        assert "no values for event 'v1'" in response.json()["detail"]
        # a date and time without a zone is UTC, as sdm evaluate reads it
        k = len(records) // 3
        between = (records[k - 1]["timestamp"] + records[k]["timestamp"]) / 2
        naive = datetime.fromtimestamp(between, UTC).replace(tzinfo=None).isoformat()
        request = {**request, "since": naive}
        response = client.post(f"/v1/policies/{logged}/evaluate", json=request, timeout=120)
        assert response.status_code == 200, response.text
        assert response.json()["events"] == len(records) - k
        url = f"/v1/policies/{logged}/evaluate"
        infinite = '{"candidates": ["ucb"], "since": Infinity}'  # what Python's json writes
        headers = {"content-type": "application/json"}
        assert_problem(client.post(url, content=infinite, headers=headers), 422)
        far = client.post(url, json={"candidates": ["ucb"], "since": 1e300})  # past any stream id
        assert_problem(far, 422, "name")
        assert "has 0 decisions" in far.json()["detail"]
        # the events of the range are the ones counted against the minimum of 100
        late = records[-50]["timestamp"]
        response = client.post(
            f"/v1/policies/{logged}/evaluate", json={"candidates": ["ucb"], "since": late}
        )
        assert_problem(response, 422, "name")
        assert (
            "50 decisions with a learned reward in its log in the time range asked for"
            in (response.json()["detail"])
        )


def test_the_time_budget_covers_the_export(tmp_path: Path) -> None:
    """``SDM_EVALUATE_TIMEOUT_SECONDS`` bounds the whole request: an export that runs past it
    is stopped there (a 503 that says so), not only the estimation after it."""
    service = Service(tmp_path / "service", env={"SDM_EVALUATE_TIMEOUT_SECONDS": "0.000001"})
    with running(service), service.client() as client:
        name = logged_run(client, events=120)
        response = client.post(f"/v1/policies/{name}/evaluate", json={"candidates": ["ucb"]})
    assert_problem(response, 503, "max_events")
    assert "while exporting the log" in response.json()["detail"]
    assert response.headers["retry-after"] == "1"
