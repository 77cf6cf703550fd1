"""Sessions of a qlearning policy end to end: real HTTP through uvicorn, on both storage setups.

The flow a client follows: decide with a session id and the current state; report the step's
reward with the state it led to (``next_state``) or the end of the session (``done``); decide
again from that state. A session abandoned without a reward is closed after the reward wait
with the default reward as a terminal step.
"""

from __future__ import annotations

import json
import time
import uuid
from typing import Any

import httpx
import pytest

from tests import calls
from tests.calls import reward
from tests.servers import Service
from tests.service.test_service_api import assert_problem

ARMS = ["jackets", "watches", "shoes", "offer"]


def new_session_policy(client: httpx.Client, **overrides: object) -> str:
    name = f"q-{uuid.uuid4().hex[:10]}"
    body = {
        "name": name,
        "algorithm": "qlearning",
        "arms": ARMS,
        "n_states": 10,
        "params": {"gamma": 0.9, "alpha": 0.5},
        "exploration": 0.2,
        **overrides,
    }
    response = client.post("/v1/policies", json=body)
    assert response.status_code == 201, response.text
    return name


def decide(client: httpx.Client, name: str, session: str, state: int) -> dict[str, Any]:
    return calls.decide(client, name, session_id=session, state=state)


def test_a_session_steps_learns_and_shows_its_q_values(service: Service) -> None:
    with service.client() as client:
        name = new_session_policy(client)
        first = decide(client, name, "visit-1", 3)
        assert first["session_id"] == "visit-1" and first["step"] == 0
        assert first["propensity"] == first["probabilities"][first["arm"]] >= 0.2 / 4
        assert reward(client, name, first["event_id"], 0.0, next_state=7) == "accepted"
        session = client.get(f"/v1/policies/{name}/sessions/visit-1").json()
        assert session == {
            "session_id": "visit-1",
            "status": "open",
            "steps": 1,
            "return": 0.0,
            "awaiting_event_id": None,
            "expected_state": 7,
        }
        second = decide(client, name, "visit-1", 7)
        assert second["step"] == 1
        assert (
            client.get(f"/v1/policies/{name}/sessions/visit-1").json()["awaiting_event_id"]
            == (second["event_id"])
        )
        assert reward(client, name, second["event_id"], 40.0, done=True) == "accepted"

        stats = client.get(f"/v1/policies/{name}/stats").json()
        assert stats["sessions"] == {"started": 1, "done": 1, "abandoned": 0}
        assert stats["rewards"]["accepted"] == 2 and stats["model_version"] == 2
        # Q(7, a2) = 0.5 * 40 (terminal); Q(3, a1) = 0.5 * (0 + 0.9 * max Q(7)) = 0 when learned
        # first, since Q(7) was still zero then.
        assert set(stats["states"]) == {"3", "7"}
        assert stats["states"]["7"]["q"][second["arm"]] == 20.0
        assert stats["states"]["7"]["greedy"] == second["arm"]
        assert stats["states"]["3"]["q"][first["arm"]] == 0.0
        assert stats["states"]["3"]["visits"][first["arm"]] == 1.0
        ended = client.get(f"/v1/policies/{name}/sessions/visit-1").json()
        assert ended["status"] == "done" and ended["return"] == 40.0 and ended["steps"] == 2

        lines = client.get(f"/v1/policies/{name}/events").text.splitlines()
        events = [json.loads(line) for line in lines]
        assert [(e["session_id"], e["state"], e["step"]) for e in events] == [
            ("visit-1", 3, 0),
            ("visit-1", 7, 1),
        ]
        assert events[0]["next_state"] == 7 and "done" not in events[0]
        assert events[1]["done"] is True and events[1]["reward"] == 40.0


def test_bad_session_input_gets_4xx_and_changes_nothing(service: Service) -> None:
    with service.client() as client:
        name = new_session_policy(client)
        open_step = decide(client, name, "s-open", 1)
        done_step = decide(client, name, "s-done", 2)
        assert reward(client, name, done_step["event_id"], 5.0, done=True) == "accepted"
        before = client.get(f"/v1/policies/{name}/stats").json()
        url = f"/v1/policies/{name}"

        cases: list[tuple[str, dict[str, Any], int, str]] = [
            ("decide", {"state": 1}, 422, "session_id"),
            ("decide", {"session_id": "s-new"}, 422, "state"),
            ("decide", {"session_id": "s-new", "state": "1"}, 422, "state"),
            ("decide", {"session_id": "s-new", "state": 1.5}, 422, "state"),
            ("decide", {"session_id": "s-new", "state": True}, 422, "state"),
            ("decide", {"session_id": "s-new", "state": 10}, 422, "state"),
            ("decide", {"session_id": "s-new", "state": -1}, 422, "state"),
            ("decide", {"session_id": "s-new", "state": 1, "context": [1.0]}, 422, "context"),
            ("decide", {"session_id": "s-open", "state": 1}, 409, "session_id"),  # awaiting
            ("decide", {"session_id": "s-done", "state": 4}, 409, "session_id"),  # ended
            ("rewards", {"event_id": open_step["event_id"], "reward": 1.0}, 422, "next_state"),
            (
                "rewards",
                {"event_id": open_step["event_id"], "reward": 1, "next_state": 2, "done": True},
                422,
                "next_state",
            ),
            (
                "rewards",
                {"event_id": open_step["event_id"], "reward": 1.0, "next_state": 10},
                422,
                "next_state",
            ),
            (
                "rewards",
                {"event_id": open_step["event_id"], "reward": 1.0, "next_state": "2"},
                422,
                "next_state",
            ),
            ("rewards", {"event_id": "no-such", "reward": 1.0, "done": True}, 404, "event_id"),
            (  # reward after done: a different reward for the step that ended the session
                "rewards",
                {"event_id": done_step["event_id"], "reward": 9.0, "done": True},
                409,
                "event_id",
            ),
            (
                "rewards",
                {"event_id": done_step["event_id"], "reward": 5.0, "next_state": 3},
                409,
                "event_id",
            ),
        ]
        for route, body, status, field in cases:
            assert_problem(client.post(f"{url}/{route}", json=body), status, field)
        assert_problem(client.get(f"{url}/sessions/never-started"), 404, "session_id")

        after = client.get(f"/v1/policies/{name}/stats").json()
        unknown = after["rewards"].pop("unknown") - before["rewards"].pop("unknown")
        assert unknown == 1  # the 404 is counted, as for every unknown event id
        assert after == before  # the same model version, Q-values, sessions and counters
        # A retry of the very same reward is a harmless duplicate, not an error.
        assert reward(client, name, done_step["event_id"], 5.0, done=True) == "duplicate"


def test_a_step_out_of_its_state_is_refused(service: Service) -> None:
    with service.client() as client:
        name = new_session_policy(client)
        step = decide(client, name, "s", 1)
        assert reward(client, name, step["event_id"], 0.0, next_state=6) == "accepted"
        assert_problem(
            client.post(f"/v1/policies/{name}/decide", json={"session_id": "s", "state": 5}),
            409,
            "state",
        )
        assert decide(client, name, "s", 6)["step"] == 1


def test_session_fields_are_refused_by_bandit_policies(service: Service) -> None:
    with service.client() as client:
        name = f"b-{uuid.uuid4().hex[:8]}"
        assert client.post("/v1/policies", json={"name": name, "arms": ARMS, "algorithm": "ucb"})
        bodies = [({"session_id": "s"}, "session_id"), ({"state": 1}, "state")]
        for body, field in bodies:
            assert_problem(client.post(f"/v1/policies/{name}/decide", json=body), 422, field)
        event = client.post(f"/v1/policies/{name}/decide", json={}).json()["event_id"]
        for extra, field in (({"next_state": 1}, "next_state"), ({"done": True}, "done")):
            response = client.post(
                f"/v1/policies/{name}/rewards", json={"event_id": event, "reward": 1.0, **extra}
            )
            assert_problem(response, 422, field)


@pytest.mark.parametrize(
    "body",
    [
        {"algorithm": "qlearning"},  # no n_states
        {"algorithm": "ucb", "n_states": 4},
        {"algorithm": "qlearning", "n_states": 4, "context_dim": 3},
        {"algorithm": "qlearning", "n_states": 4, "params": {"gamma": 1.5}},
        {"algorithm": "qlearning", "n_states": 4, "params": {"n_states": 5}},
    ],
)
def test_bad_qlearning_policies_are_refused(
    embedded_service: Service, body: dict[str, Any]
) -> None:
    with embedded_service.client() as client:
        response = client.post("/v1/policies", json={"name": "bad-q", "arms": ARMS, **body})
        assert response.status_code == 422, response.text
        assert client.get("/v1/policies/bad-q").status_code == 404


def test_an_abandoned_session_is_closed_with_one_default_reward(service: Service) -> None:
    with service.client() as client:
        name = new_session_policy(client, reward_wait_seconds=0.5, default_reward=-1.0)
        step = decide(client, name, "gone", 4)
        assert reward(client, name, step["event_id"], 0.0, next_state=8) == "accepted"
        last = decide(client, name, "gone", 8)
        time.sleep(1.2)  # past the wait: the sweepers (every 0.1 s) close the session
        session = client.get(f"/v1/policies/{name}/sessions/gone").json()
        assert session["status"] == "abandoned" and session["return"] == -1.0
        stats = client.get(f"/v1/policies/{name}/stats").json()
        assert stats["sessions"] == {"started": 1, "done": 0, "abandoned": 1}
        assert stats["rewards"]["defaulted"] == 1 and stats["pending"] == 0
        # One terminal update with the default reward: Q(8, a) = 0.5 * (-1).
        assert stats["states"]["8"]["q"][last["arm"]] == -0.5
        assert stats["states"]["8"]["visits"][last["arm"]] == 1.0
        # The reward that comes after is logged but not learned, and the session stays closed.
        assert reward(client, name, last["event_id"], 30.0, done=True) == "late"
        assert_problem(
            client.post(f"/v1/policies/{name}/decide", json={"session_id": "gone", "state": 8}),
            409,
            "session_id",
        )
        time.sleep(0.3)
        again = client.get(f"/v1/policies/{name}/stats").json()
        assert again["model_version"] == stats["model_version"] == 2
        assert again["rewards"]["defaulted"] == 1 and again["rewards"]["late"] == 1
