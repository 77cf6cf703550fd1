"""The v1 API end to end: real HTTP through uvicorn, on the embedded Redis and a separate one."""

from __future__ import annotations

import json
import time
import uuid

import httpx
import pytest

from tests.servers import Service

PROBLEM = "application/problem+json"


def new_policy(client: httpx.Client, **overrides: object) -> str:
    name = overrides.pop("name", None) or f"p-{uuid.uuid4().hex[:10]}"
    body = {"name": name, "algorithm": "ucb", "arms": ["a", "b", "c"], **overrides}
    response = client.post("/v1/policies", json=body)
    assert response.status_code == 201, response.text
    return str(name)


def assert_problem(response: httpx.Response, status: int, field: str | None = None) -> None:
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith(PROBLEM)
    body = response.json()
    assert body["status"] == status and body["title"] and body["detail"]
    if field is not None:
        assert body["field"] == field, body


def test_create_decide_reward_stats_and_events(service: Service) -> None:
    with service.client() as client:
        name = new_policy(client, algorithm="linucb", context_dim=6, exploration=0.1)
        created = client.get(f"/v1/policies/{name}").json()
        assert created["algorithm"] == "linucb" and created["model_version"] == 0
        assert name in [p["name"] for p in client.get("/v1/policies").json()]

        decision = client.post(
            f"/v1/policies/{name}/decide", json={"context": [1, 0, 0.5, 0, 0, 1]}
        ).json()
        assert decision["arm"] in ("a", "b", "c")
        assert decision["propensity"] == decision["probabilities"][decision["arm"]]
        assert sum(decision["probabilities"].values()) == pytest.approx(1.0)
        assert min(decision["probabilities"].values()) >= 0.1 / 3 - 1e-12  # exploration mixing

        reward = client.post(
            f"/v1/policies/{name}/rewards", json={"event_id": decision["event_id"], "reward": 2.5}
        )
        assert reward.json() == {"event_id": decision["event_id"], "status": "accepted"}

        stats = client.get(f"/v1/policies/{name}/stats").json()
        assert stats["decisions"] == 1 and stats["pending"] == 0 and stats["model_version"] == 1
        assert stats["arms"][decision["arm"]] == {"n": 1.0, "reward_sum": 2.5, "decisions": 1}
        assert stats["rewards"]["accepted"] == 1

        lines = client.get(f"/v1/policies/{name}/events").text.splitlines()
        assert len(lines) == 1
        event = json.loads(lines[0])
        assert event["event_id"] == decision["event_id"]
        assert event["propensity"] == decision["propensity"]
        assert event["probabilities"] == decision["probabilities"]
        assert event["context"] == [1, 0, 0.5, 0, 0, 1]
        assert (event["reward"], event["reward_status"]) == (2.5, "accepted")


def test_decisions_follow_the_model_and_the_event_id(service: Service) -> None:
    with service.client() as client:
        name = new_policy(client, algorithm="epsilon_greedy", params={"epsilon": 0.2})
        first = client.post(f"/v1/policies/{name}/decide", json={"event_id": "visit-1"}).json()
        again = client.post(f"/v1/policies/{name}/decide", json={"event_id": "visit-1"}).json()
        assert again == first  # the same event id returns the decision already made
        assert client.get(f"/v1/policies/{name}/stats").json()["decisions"] == 1

        for _ in range(30):
            d = client.post(f"/v1/policies/{name}/decide", json={"excluded_arms": ["a", "c"]})
            assert d.json()["arm"] == "b"
            assert d.json()["probabilities"]["a"] == d.json()["probabilities"]["c"] == 0.0


def test_duplicate_late_and_default_rewards(service: Service) -> None:
    with service.client() as client:
        name = new_policy(client, reward_wait_seconds=0.5, default_reward=-1.0)
        rewarded = client.post(f"/v1/policies/{name}/decide", json={}).json()["event_id"]
        late = client.post(f"/v1/policies/{name}/decide", json={}).json()["event_id"]
        silent = client.post(f"/v1/policies/{name}/decide", json={}).json()["event_id"]
        first = client.post(
            f"/v1/policies/{name}/rewards", json={"event_id": rewarded, "reward": 1}
        )
        second = client.post(
            f"/v1/policies/{name}/rewards", json={"event_id": rewarded, "reward": 9}
        )
        assert (first.json()["status"], second.json()["status"]) == ("accepted", "duplicate")

        time.sleep(1.0)  # past the wait: the sweepers (every 0.1 s) apply the default rewards
        assert (
            client.post(
                f"/v1/policies/{name}/rewards", json={"event_id": late, "reward": 5}
            ).json()["status"]
            == "late"
        )
        stats = client.get(f"/v1/policies/{name}/stats").json()
        assert stats["rewards"] == {
            "accepted": 1,
            "duplicate": 1,
            "late": 1,
            "unknown": 0,
            "defaulted": 2,
            "inactive": 0,
        }
        assert sum(arm["n"] for arm in stats["arms"].values()) == 3  # 1 reward + 2 defaults
        assert sum(arm["reward_sum"] for arm in stats["arms"].values()) == 1 - 2
        statuses = {
            e["event_id"]: (
                e["reward"],
                e["reward_status"],
                e["late_rewards"],
                e["duplicate_rewards"],
            )
            for e in map(json.loads, client.get(f"/v1/policies/{name}/events").text.splitlines())
        }
        assert statuses == {
            rewarded: (1, "accepted", 0, 1),
            late: (-1.0, "defaulted", 1, 0),
            silent: (-1.0, "defaulted", 0, 0),
        }


def test_linucb_learns_from_dict_contexts(service: Service) -> None:
    """Visitors given as feature dicts: LinUCB learns which page suits which visitor."""
    with service.client() as client:
        name = new_policy(
            client, algorithm="linucb", arms=["a", "b"], context_dim=64, exploration=0.0
        )
        visitors = {"a": {"country": "fr", "bias": 1}, "b": {"country": "us", "bias": 1}}
        for i in range(80):  # enough for the confidence widths to fall well below the gap of 1
            best, visitor = list(visitors.items())[i % 2]
            d = client.post(  # fixed event ids: fixed draws, a reproducible run
                f"/v1/policies/{name}/decide", json={"context": visitor, "event_id": f"v{i}"}
            ).json()
            reward = 1.0 if d["arm"] == best else 0.0
            client.post(
                f"/v1/policies/{name}/rewards", json={"event_id": d["event_id"], "reward": reward}
            )
        time.sleep(0.1)  # past the model refresh interval of every process
        for best, visitor in visitors.items():
            d = client.post(f"/v1/policies/{name}/decide", json={"context": visitor}).json()
            assert d["arm"] == best and d["propensity"] == 1.0


def test_unknown_and_bad_input_get_problems_and_change_nothing(service: Service) -> None:
    with service.client() as client:
        name = new_policy(client, algorithm="linucb", context_dim=3)
        before = client.get(f"/v1/policies/{name}/stats").json()
        decide = f"/v1/policies/{name}/decide"
        assert_problem(client.post("/v1/policies/nope/decide", json={}), 404, "name")
        assert_problem(client.post(decide, json={"context": [1, 2]}), 422, "context")
        assert_problem(client.post(decide, json={}), 422, "context")
        assert_problem(
            client.post(
                decide,
                content=b'{"context": [1, 2, NaN]}',
                headers={"content-type": "application/json"},
            ),
            422,
            "context[2]",
        )
        assert_problem(client.post(decide, json={"context": [1, 2, "x"]}), 422)
        assert_problem(
            client.post(decide, json={"context": [1, 2, 3], "excluded_arms": ["z"]}),
            422,
            "excluded_arms",
        )
        assert_problem(
            client.post(decide, json={"context": [1, 2, 3], "excluded_arms": ["a", "b", "c"]}),
            422,
            "excluded_arms",
        )
        assert_problem(
            client.post(decide, json={"context": [1, 2, 3], "event_id": "a b"}), 422, "event_id"
        )
        rewards = f"/v1/policies/{name}/rewards"
        assert_problem(
            client.post(rewards, json={"event_id": "never", "reward": 1}), 404, "event_id"
        )
        assert_problem(
            client.post(rewards, json={"event_id": "x", "reward": "lots"}), 422, "reward"
        )
        assert_problem(client.post(rewards, json={"reward": 1}), 422, "event_id")
        after = client.get(f"/v1/policies/{name}/stats").json()
        assert after["decisions"] == before["decisions"] == 0
        assert after["model_version"] == before["model_version"]
        assert after["rewards"]["unknown"] == 1  # counted, nothing learned


def test_policy_validation_and_limits(service: Service) -> None:
    with service.client() as client:
        name = new_policy(client)
        assert_problem(
            client.post("/v1/policies", json={"name": name, "algorithm": "ucb", "arms": ["a"]}),
            409,
            "name",
        )
        base = {"name": "q" + uuid.uuid4().hex[:8], "arms": ["a", "b"]}
        assert_problem(
            client.post("/v1/policies", json={**base, "algorithm": "nope"}), 422, "algorithm"
        )
        assert_problem(
            client.post("/v1/policies", json={**base, "algorithm": "linucb"}), 422, "context_dim"
        )
        assert_problem(
            client.post("/v1/policies", json={**base, "algorithm": "ucb", "params": {"delta": 7}}),
            422,
            "params",
        )
        assert_problem(
            client.post("/v1/policies", json={**base, "algorithm": "ucb", "arms": ["a", "a"]}),
            422,
            "arms",
        )
        assert_problem(
            client.post(
                "/v1/policies",
                json={**base, "algorithm": "ucb", "arms": [f"a{i}" for i in range(1001)]},
            ),
            422,
            "arms",
        )
        assert_problem(
            client.post("/v1/policies", json={**base, "algorithm": "linucb", "context_dim": 5000}),
            422,
            "context_dim",
        )
        assert_problem(
            client.post(
                "/v1/policies", json={**base, "algorithm": "thompson", "default_reward": 3}
            ),
            422,
            "default_reward",
        )
        assert_problem(
            client.post("/v1/policies", json={**base, "name": "bad name", "algorithm": "ucb"}),
            422,
            "name",
        )
        huge = b'{"context": [' + b",".join([b"1"] * 600_000) + b"]}"
        assert_problem(
            client.post(
                f"/v1/policies/{name}/decide",
                content=huge,
                headers={"content-type": "application/json"},
            ),
            413,
        )


def test_reset_and_delete(service: Service) -> None:
    with service.client() as client:
        name = new_policy(client)
        event = client.post(f"/v1/policies/{name}/decide", json={}).json()["event_id"]
        client.post(f"/v1/policies/{name}/rewards", json={"event_id": event, "reward": 1})
        pending = client.post(f"/v1/policies/{name}/decide", json={}).json()["event_id"]
        reset = client.post(f"/v1/policies/{name}/reset").json()
        assert reset["model_version"] == 2
        stats = client.get(f"/v1/policies/{name}/stats").json()
        assert all(arm["n"] == 0 for arm in stats["arms"].values()) and stats["pending"] == 0
        assert_problem(  # a decision from before the reset no longer takes rewards
            client.post(f"/v1/policies/{name}/rewards", json={"event_id": pending, "reward": 1}),
            404,
        )
        assert client.delete(f"/v1/policies/{name}").status_code == 204
        assert_problem(client.get(f"/v1/policies/{name}"), 404)
        assert_problem(client.post(f"/v1/policies/{name}/decide", json={}), 404)
        assert_problem(client.delete(f"/v1/policies/{name}"), 404)


def test_operations_endpoints(service: Service) -> None:
    with service.client() as client:
        name = new_policy(client)
        client.post(f"/v1/policies/{name}/decide", json={})
        assert client.get("/healthz").json() == {"status": "ok"}
        assert client.get("/readyz").json() == {"status": "ready"}
        metrics = client.get("/metrics").text
        assert "sdm_decisions_total{arm=" in metrics and f'policy="{name}"' in metrics
        assert (
            'sdm_http_request_duration_seconds_bucket{le="0.005",method="POST",route="/v1/policies/{name}/decide"}'
            in metrics
        )
        spec = client.get("/openapi.json").json()
        for path in (
            "/v1/policies",
            "/v1/policies/{name}/decide",
            "/v1/policies/{name}/rewards",
            "/v1/policies/{name}/events",
            "/v1/policies/{name}/stats",
        ):
            assert path in spec["paths"]
        assert spec["components"]["schemas"]["DecideRequest"]["examples"]
