"""The Personalizer-compatible API end to end: real HTTP through uvicorn, on the embedded Redis.

The reference's own request and response examples (``tests/data/personalizer_reference.json``)
are replayed against a fresh server, then the semantics Personalizer documents are checked one
by one: excluded actions, the same eventId, deferred activation, default rewards, reward
aggregation, multi-slot ranks, the API key header and the error bodies.
"""

from __future__ import annotations

import json
import time
import uuid
from pathlib import Path
from typing import Any

import httpx
import pytest
from typer.testing import CliRunner

from sdm_core.cli import app as cli
from tests.servers import Service, wait_until

REFERENCE = json.loads(
    (Path(__file__).parents[1] / "data" / "personalizer_reference.json").read_text()
)
V1 = "/personalizer/v1.0"
PREVIEW = "?api-version=2022-09-01-preview"
CLIENT_KEY, ADMIN_KEY = "client-key-1-4f8a2c", "admin-key-1-9b3e7d"


@pytest.fixture
def personalizer(embedded_service: Service) -> Service:
    """This module's service (fresh: no policy exists until the first Personalizer call)."""
    return embedded_service


def articles(*kinds: str) -> list[dict[str, Any]]:
    return [{"id": f"{kind}Article", "features": [{"type": kind}]} for kind in kinds]


def rank(client: httpx.Client, **body: Any) -> dict[str, Any]:
    body = {"actions": articles("News", "Sports", "Entertainment"), **body}
    response = client.post(f"{V1}/rank", json=body)
    assert response.status_code == 201, response.text
    ranked: dict[str, Any] = response.json()
    return ranked


def configure(client: httpx.Client, **changes: Any) -> dict[str, Any]:
    config = {**client.get(f"{V1}/configurations/service").json(), **changes}
    response = client.put(f"{V1}/configurations/service", json=config)
    assert response.status_code == 200, response.text
    updated: dict[str, Any] = response.json()
    return updated


def assert_error(response: httpx.Response, status: int, code: str) -> dict[str, Any]:
    """Personalizer's error body: {"error": {"code", "message"}} and the x-ms-error-code header."""
    assert response.status_code == status, response.text
    error: dict[str, Any] = response.json()["error"]
    assert error["code"] == code and error["message"], error
    assert response.headers["x-ms-error-code"] == code
    return error


def stats(client: httpx.Client) -> dict[str, Any]:
    body: dict[str, Any] = client.get("/v1/policies/personalizer/stats").json()
    return body


def assert_ranking(ranked: dict[str, Any], request: dict[str, Any]) -> None:
    """A ranking as the reference defines it: every action once, probabilities summing to 1,
    excluded actions at probability 0, and the action to show one that may be shown."""
    ids = [action["id"] for action in request["actions"]]
    excluded = set(request.get("excludedActions") or ())
    ranking = ranked["ranking"]
    assert sorted(item["id"] for item in ranking) == sorted(ids)
    assert sum(item["probability"] for item in ranking) == pytest.approx(1.0)
    for item in ranking:
        assert 0.0 <= item["probability"] <= 1.0
        assert (item["probability"] == 0.0) == (item["id"] in excluded), item
    assert ranked["rewardActionId"] == ranking[0]["id"] and ranked["rewardActionId"] not in excluded
    if request.get("eventId"):
        assert ranked["eventId"] == request["eventId"]


def assert_like(ours: Any, theirs: Any, path: str = "") -> None:
    """``ours`` has the reference response's shape: the same keys, with values of its types."""
    if isinstance(theirs, dict):
        assert isinstance(ours, dict), path
        assert set(theirs) <= set(ours), f"{path}: missing {set(theirs) - set(ours)}"
        for key, value in theirs.items():
            assert_like(ours[key], value, f"{path}.{key}")
    elif isinstance(theirs, list):
        assert isinstance(ours, list) and len(ours) == len(theirs), path
        for mine, reference in zip(ours, theirs, strict=True):
            assert_like(mine, reference, path)
    elif isinstance(theirs, bool):
        assert isinstance(ours, bool), path
    elif isinstance(theirs, int | float):
        assert isinstance(ours, int | float) and not isinstance(ours, bool), path
    else:
        assert isinstance(ours, str), path


def test_a_fresh_service_ranks_at_once_with_personalizers_defaults(personalizer: Service) -> None:
    with personalizer.client() as client:
        assert client.get("/v1/policies/personalizer").status_code == 404
        request = {"actions": articles("News", "Sports"), "contextFeatures": [{"tod": "Evening"}]}
        response = client.post(f"{V1}/rank", json=request)
        assert response.status_code == 201, response.text
        assert_ranking(response.json(), request)
        assert len(response.json()["eventId"]) == 32  # generated
        config = client.get(f"{V1}/configurations/service").json()
        expected = {"rewardWaitTime": "PT10M", "defaultReward": 0.0}
        expected |= {"rewardAggregation": "earliest", "explorationPercentage": 0.2}
        assert {key: config[key] for key in expected} == expected
        policy = client.get("/v1/policies/personalizer").json()
        assert policy["algorithm"] == "linucb" and policy["exploration"] == 0.2


@pytest.mark.parametrize("operation", REFERENCE["operations"], ids=lambda op: op["name"])
def test_the_reference_examples_get_their_status_and_shapes(
    personalizer: Service, operation: dict[str, Any]
) -> None:
    """Each example request of the reference gets the reference's status code and a body of its
    response's shape; rankings follow the reference's rules (our learner picks its own actions,
    so the choices and probabilities are not Microsoft's)."""
    with personalizer.client() as client:
        body: dict[str, Any] = operation.get("request") or {}
        response = client.request(
            operation["method"], operation["path"], json=operation.get("request")
        )
        assert response.status_code == operation["status"], response.text
        if operation["status"] == 204:
            assert response.content == b""
            return
        ours, theirs = response.json(), operation["response"]
        assert_like(ours, theirs)
        if "ranking" in theirs:
            assert_ranking(ours, body)
        if "slots" in theirs:
            assert [slot["id"] for slot in ours["slots"]] == [s["id"] for s in body["slots"]]
            chosen = [slot["rewardActionId"] for slot in ours["slots"]]
            assert len(set(chosen)) == len(chosen)  # an action fills one slot at most
            main = body["slots"][0]
            assert chosen[0] not in main["excludedActions"]
        if "rewardWaitTime" in theirs:  # the settings sent are the settings kept
            echoed = {k: v for k, v in theirs.items() if k != "lastConfigurationEditDate"}
            assert {key: ours[key] for key in echoed} == echoed


def test_excluded_actions_never_rank_first_and_get_probability_zero(
    personalizer: Service,
) -> None:
    kinds = ("News", "Sports", "Entertainment", "Weather", "Travel")
    with personalizer.client() as client:
        configure(client, explorationPercentage=0.5)  # most actions have probability > 0
        for i in range(40):
            excluded = [f"{kind}Article" for kind in kinds if hash((i, kind)) % 3 == 0][:4]
            request = {
                "actions": articles(*kinds),
                "contextFeatures": [
                    {"user": {"visits": i % 7, "tier": "gold" if i % 2 else "free"}}
                ],
                "excludedActions": excluded,
            }
            ranked = rank(client, **request)
            assert_ranking(ranked, request)
            probabilities = {item["id"]: item["probability"] for item in ranked["ranking"]}
            eligible = [f"{kind}Article" for kind in kinds if f"{kind}Article" not in excluded]
            assert min(probabilities[a] for a in eligible) >= 0.5 / len(eligible) - 1e-12


def test_the_same_event_id_answers_the_same_ranking(personalizer: Service) -> None:
    with personalizer.client() as client:
        event_id = str(uuid.uuid4())
        first = rank(client, eventId=event_id, contextFeatures=[{"tod": "Morning"}])
        for _ in range(5):  # the model moves on meanwhile
            other = rank(client, contextFeatures=[{"tod": "Morning"}])
            reward = client.post(f"{V1}/events/{other['eventId']}/reward", json={"value": 1})
            assert reward.status_code == 204
        again = rank(client, eventId=event_id, contextFeatures=[{"tod": "Morning"}])
        assert again == first
        preview = client.post(
            f"/personalizer/rank{PREVIEW}",
            json={"actions": articles("News", "Sports", "Entertainment"), "eventId": event_id},
        )
        assert preview.status_code == 201 and preview.json() == first


def test_deferred_activation_default_rewards_and_aggregation(personalizer: Service) -> None:
    """One reward wait (5 s, the shortest Personalizer allows) for the documented cases:

    - a reward is learned once (earliest): a second one is a duplicate;
    - a deferred event ignores rewards until activated, and activated without a reward learns
      the default reward; never activated, it is never learned; activated after its wait
      (which starts at the rank, as Personalizer's does) it stays inactive;
    - with aggregation "sum", every reward within the wait is added up (in float64) and learned
      at its end, even if the setting changes meanwhile: an event keeps its aggregation.
    """
    with personalizer.client() as client:
        configure(client, rewardWaitTime="PT5S", defaultReward=-0.25, rewardAggregation="earliest")
        before = stats(client)

        def reward(event_id: str, value: float) -> str:
            response = client.post(f"{V1}/events/{event_id}/reward", json={"value": value})
            assert response.status_code == 204 and response.content == b""
            return response.headers["x-sdm-status"]

        def activate(event_id: str) -> str:
            response = client.post(f"{V1}/events/{event_id}/activate")
            assert response.status_code == 204
            return response.headers["x-sdm-status"]

        rewarded = rank(client)["eventId"]
        assert reward(rewarded, 1.0) == "accepted"
        assert reward(rewarded, 0.5) == "duplicate"
        activated = rank(client, deferActivation=True)["eventId"]
        assert reward(activated, 0.7) == "inactive"
        assert activate(activated) == "activated"
        assert activate(activated) == "active"
        never = rank(client, deferActivation=True)["eventId"]
        assert reward(never, 0.9) == "inactive"
        too_late = rank(client, deferActivation=True)["eventId"]
        silent = rank(client)["eventId"]
        assert reward("no-such-event", 1.0) == "unknown"  # Personalizer answers 204 too
        configure(client, rewardAggregation="sum")
        summed = rank(client)["eventId"]
        summed_deferred = rank(client, deferActivation=True)["eventId"]
        assert reward(summed, 0.1) == "accepted"
        configure(client, rewardAggregation="earliest")  # events keep the aggregation they had
        assert reward(summed, 0.2) == "accepted"
        assert activate(summed_deferred) == "activated"
        assert reward(summed_deferred, 0.125) == "accepted"
        assert reward(summed_deferred, 0.0625) == "accepted"

        def logged() -> dict[str, dict[str, Any]]:
            lines = client.get("/v1/policies/personalizer/events").text.splitlines()
            return {line["event_id"]: line for line in map(json.loads, lines)}

        learned = (rewarded, activated, silent, summed, summed_deferred)
        wait_until(
            lambda: all(logged()[e]["reward_status"] != "pending" for e in learned),
            15,
            "the reward wait to pass",
        )
        assert activate(too_late) == "late" and reward(too_late, 1.0) == "inactive"
        events = logged()
        outcome = {
            event_id: (events[event_id]["reward"], events[event_id]["reward_status"])
            for event_id in (rewarded, activated, never, silent, summed, summed_deferred)
        }
        assert outcome == {
            rewarded: (1.0, "accepted"),
            activated: (-0.25, "defaulted"),
            never: (None, "pending"),
            silent: (-0.25, "defaulted"),
            summed: (0.1 + 0.2, "accepted"),  # float64: 0.30000000000000004
            summed_deferred: (0.1875, "accepted"),
        }
        assert events[rewarded]["duplicate_rewards"] == 1
        assert events[activated]["inactive_rewards"] == 1
        assert events[summed]["received_rewards"] == 2
        assert events[never]["deferred"] and not events[rewarded]["deferred"]
        after = stats(client)
        learned = sum(arm["n"] for arm in after["arms"].values()) - sum(
            arm["n"] for arm in before["arms"].values()
        )
        earned = sum(arm["reward_sum"] for arm in after["arms"].values()) - sum(
            arm["reward_sum"] for arm in before["arms"].values()
        )
        assert learned == 5  # never and too_late were not learned
        assert earned == pytest.approx(1.0 - 0.25 - 0.25 + 0.3 + 0.1875)
        assert after["rewards"]["inactive"] - before["rewards"]["inactive"] == 3
        assert after["model_version"] - before["model_version"] == 5


def test_multislot_rank_reward_and_activate(personalizer: Service) -> None:
    with personalizer.client() as client:
        configure(client, rewardWaitTime="PT10M", rewardAggregation="earliest")
        kinds = ("News", "Sports", "Entertainment", "Weather")
        slots = [
            {"id": "hero", "features": [{"size": "Large"}], "baselineAction": "NewsArticle"},
            {
                "id": "side",
                "features": [{"size": "Small"}],
                "excludedActions": ["WeatherArticle"],
                "baselineAction": "SportsArticle",
            },
            {"id": "footer", "baselineAction": "WeatherArticle"},
        ]
        for deferred in (False, True):
            body = {"actions": articles(*kinds), "slots": slots, "deferActivation": deferred}
            response = client.post(f"/personalizer/multislot/rank{PREVIEW}", json=body)
            assert response.status_code == 201, response.text
            ranked = response.json()
            chosen = {slot["id"]: slot["rewardActionId"] for slot in ranked["slots"]}
            assert list(chosen) == ["hero", "side", "footer"]
            assert len(set(chosen.values())) == 3 and chosen["side"] != "WeatherArticle"
            event_id = ranked["eventId"]
            path = f"/personalizer/multislot/events/{event_id}"
            if deferred:
                activated = client.post(f"{path}/activate{PREVIEW}")
                assert activated.headers["x-sdm-status"] == "activated,activated,activated"
            rewards = {
                "reward": [{"slotId": "hero", "value": 1}, {"slotId": "footer", "value": 0.5}]
            }
            response = client.post(f"{path}/reward{PREVIEW}", json=rewards)
            assert response.status_code == 204
            assert response.headers["x-sdm-status"] == "accepted,accepted"
        with_more_slots = {
            "actions": articles("News"),
            "slots": [
                {"id": "a", "baselineAction": "NewsArticle"},
                {"id": "b", "baselineAction": "SportsArticle"},
            ],
        }
        response = client.post(f"/personalizer/multislot/rank{PREVIEW}", json=with_more_slots)
        assert_error(response, 400, "InvalidRankRequest")  # b's baseline is no action


def test_bad_requests_get_personalizers_error_body_and_change_nothing(
    personalizer: Service,
) -> None:
    with personalizer.client() as client:
        before = stats(client)
        cases = [
            (f"{V1}/rank", {"actions": []}, "InvalidRankRequest", "actions"),
            (f"{V1}/rank", {"actions": articles("News", "News")}, "InvalidRankRequest", "actions"),
            (
                f"{V1}/rank",
                {"actions": articles(*map(str, range(51)))},
                "InvalidRankRequest",
                "actions",
            ),
            (f"{V1}/rank", {"contextFeatures": [{"a": 1}]}, "InvalidRankRequest", "actions"),
            (
                f"{V1}/rank",
                {"actions": articles("News"), "excludedActions": ["NewsArticle"]},
                "InvalidRankRequest",
                "excludedActions",
            ),
            (
                f"{V1}/rank",
                {"actions": articles("News"), "contextFeatures": [{"n": 1e160}]},
                "InvalidRankRequest",
                "contextFeatures",
            ),
            (
                f"{V1}/rank",
                {"actions": articles("News"), "contextFeatures": [{"n": 10**400}]},
                "InvalidRankRequest",
                "contextFeatures",
            ),
            (
                f"{V1}/rank",
                {
                    "actions": [{"id": "a", "features": [{f"f{i}": 1 for i in range(400)}]}],
                    "contextFeatures": [{f"c{i}": 1 for i in range(400)}],
                },
                "InvalidRankRequest",
                "contextFeatures",
            ),
            (
                f"{V1}/rank",
                {"actions": articles("News"), "eventId": "a/b"},
                "InvalidRankRequest",
                "eventId",
            ),
            (
                f"/personalizer/multislot/rank{PREVIEW}",
                {
                    "actions": articles("News", "Sports"),
                    "slots": [
                        {"id": "one", "baselineAction": "NewsArticle"},
                        {"id": "two", "baselineAction": "SportsArticle", "features": [{"v": 1e9}]},
                    ],
                },
                "InvalidRankRequest",
                "contextFeatures",
            ),
            (f"{V1}/events/x/reward", {"value": 2}, "InvalidRewardRequest", "value"),
            (f"{V1}/events/x/reward", {"value": "high"}, "InvalidRewardRequest", "value"),
            (
                "/personalizer/rank?api-version=2019-01-01",
                {"actions": articles("News")},
                "BadRequest",
                "api-version",
            ),
            ("/personalizer/rank", {"actions": articles("News")}, "BadRequest", "api-version"),
        ]
        for path, body, code, target in cases:
            error = assert_error(client.post(path, json=body), 400, code)
            assert error.get("target") == target, (path, error)
        config = client.get(f"{V1}/configurations/service").json()
        for change, code in (
            ({"rewardWaitTime": "PT1S"}, "InvalidRewardWaitTime"),
            ({"rewardWaitTime": "ten minutes"}, "InvalidServiceConfiguration"),
            ({"learningMode": "Apprentice"}, "InvalidServiceConfiguration"),
            ({"rewardAggregation": "average"}, "InvalidServiceConfiguration"),
            ({"explorationPercentage": 1.5}, "InvalidServiceConfiguration"),
        ):
            response = client.put(f"{V1}/configurations/service", json={**config, **change})
            assert_error(response, 400, code)
        policy = {"name": "p", "arguments": "--cb_explore_adf --epsilon 0.1"}
        assert_error(
            client.put(f"{V1}/configurations/policy", json=policy),
            400,
            "InvalidPolicyConfiguration",
        )
        assert_error(client.get(f"{V1}/nothing"), 404, "ResourceNotFound")
        assert client.get(f"{V1}/configurations/service").json() == config
        assert stats(client) == before


def test_the_subscription_key_header_is_the_api_key(tmp_path: Path) -> None:
    keys = f"client:{CLIENT_KEY},admin:{ADMIN_KEY}"
    service = Service(tmp_path, env={"SDM_API_KEYS": keys})
    service.start()
    try:
        request = {"actions": articles("News", "Sports")}
        with service.client() as anonymous:
            assert_error(anonymous.post(f"{V1}/rank", json=request), 401, "PermissionDenied")
        with service.client(**{"Ocp-Apim-Subscription-Key": CLIENT_KEY}) as client:
            ranked = rank(client, **request)
            reward = client.post(f"{V1}/events/{ranked['eventId']}/reward", json={"value": 1})
            assert reward.headers["x-sdm-status"] == "accepted"
            config = client.get(f"{V1}/configurations/service").json()
            update = client.put(f"{V1}/configurations/service", json=config)
            assert_error(update, 403, "PermissionDenied")  # changing settings is for admins
        with service.client(**{"Ocp-Apim-Subscription-Key": ADMIN_KEY}) as admin:
            assert configure(admin, explorationPercentage=0.1)["explorationPercentage"] == 0.1
            assert sum(arm["n"] for arm in stats(admin)["arms"].values()) == 1
            assert admin.delete(f"{V1}/model").status_code == 204  # forget what was learned
            assert sum(arm["n"] for arm in stats(admin)["arms"].values()) == 0
    finally:
        service.stop()


def test_settings_reach_every_worker(tmp_path: Path, redis_server: Any) -> None:
    """A PUT lands in one process; the others decide with the new exploration within their
    model refresh."""
    service = Service(tmp_path, redis_url=redis_server.url, workers=2)
    service.start()
    request = {"actions": articles("News", "Sports", "Entertainment", "Weather")}
    try:
        with service.client() as client:
            client.delete("/v1/policies/personalizer")
            for _ in range(20):  # News pays: the actions' scores part, no ties
                ranked = rank(client, **request)
                value = float(ranked["rewardActionId"] == "NewsArticle")
                client.post(f"{V1}/events/{ranked['eventId']}/reward", json={"value": value})
            configure(client, explorationPercentage=0.6)
        time.sleep(0.3)
        lowest = []
        for _ in range(30):  # a new connection each time, so both workers answer
            with service.client() as client:
                lowest.append(min(p["probability"] for p in rank(client, **request)["ranking"]))
        assert min(lowest) == pytest.approx(0.6 / 4) and max(lowest) == pytest.approx(0.15)
    finally:
        service.stop()


def test_every_slot_of_a_multislot_log_is_evaluated_offline(
    personalizer: Service, tmp_path: Path
) -> None:
    """Each slot's decision is an event of the policy's log: the endpoint estimates candidates
    on all of them and slot by slot, and ``sdm evaluate --slot`` on the export agrees."""
    actions = [{"id": f"a{k}", "features": [{"topic": f"t{k % 3}"}]} for k in range(4)]
    slots: list[dict[str, Any]] = [
        {"id": "top", "features": [{"size": "L"}], "baselineAction": "a0"},
        {"id": "bottom", "baselineAction": "a1"},
    ]
    with personalizer.client() as client:
        for i in range(120):
            body: dict[str, Any] = {
                "contextFeatures": [{"user": {"tier": "gold" if i % 2 else "free"}}]
            }
            body |= {"actions": actions, "slots": slots, "eventId": f"offline-{i}"}
            ranked = client.post(f"/personalizer/multislot/rank{PREVIEW}", json=body).json()
            rewards = [
                {"slotId": slot["id"], "value": float(slot["rewardActionId"] == "a2")}
                for slot in ranked["slots"]
            ]
            url = f"/personalizer/multislot/events/offline-{i}/reward{PREVIEW}"
            assert client.post(url, json={"reward": rewards}).status_code == 204
        request: dict[str, Any] = {
            "candidates": ["linucb:shared_model=true,label=fresh"],
            "estimators": ["ips", "dr"],
            "bootstrap": 20,
            "seed": 1,
        }
        response = client.post("/v1/policies/personalizer/evaluate", json=request, timeout=120)
        assert response.status_code == 200, response.text
        served = response.json()
        export = client.get("/v1/policies/personalizer/events").text
    assert {"top", "bottom"} <= set(served["slots"])  # with the slots of other tests
    for slot in ("top", "bottom"):
        estimates = served["slots"][slot]["candidates"][0]["estimates"]
        assert estimates["ips"]["n"] == 120 and estimates["dr"]["n"] == 120
    assert served["candidates"][0]["estimates"]["ips"]["n"] >= 240  # and other tests' events

    log = tmp_path / "events.jsonl"
    log.write_text(export)
    out = tmp_path / "bottom.json"
    args = ["evaluate", "--log", str(log), "--context-dim", "128", "--slot", "bottom"]
    args += ["--candidate", request["candidates"][0], "--estimators", "ips,dr"]
    args += ["--bootstrap", "20", "--seed", "1", "--json", str(out), "--no-progress"]
    result = CliRunner().invoke(cli, args)
    assert result.exit_code == 0, result.output
    # The same numbers, up to the last bits of sums that BLAS may order differently here.
    assert_same(json.loads(out.read_text())["candidates"], served["slots"]["bottom"]["candidates"])


def assert_same(ours: Any, theirs: Any) -> None:
    if isinstance(theirs, dict):
        assert isinstance(ours, dict) and set(ours) == set(theirs)
        for key in theirs:
            assert_same(ours[key], theirs[key])
    elif isinstance(theirs, list):
        assert isinstance(ours, list) and len(ours) == len(theirs)
        for mine, reference in zip(ours, theirs, strict=True):
            assert_same(mine, reference)
    elif isinstance(theirs, float):
        assert ours == pytest.approx(theirs, rel=1e-9, abs=1e-12)
    else:
        assert ours == theirs


def test_the_loop_keeps_its_model_across_restarts_and_new_settings(tmp_path: Path) -> None:
    """A restart keeps what the loop learned; the loop keeps the shape it was created with
    even if SDM_PERSONALIZER_CONTEXT_DIM changes meanwhile, so its settings still update."""
    request = {"actions": articles("News", "Sports"), "contextFeatures": [{"tod": "Noon"}]}
    first = Service(tmp_path)
    first.start()
    try:
        with first.client() as client:
            ranked = rank(client, **request, eventId="before-restart")
            client.post(f"{V1}/events/before-restart/reward", json={"value": 1})
            learned = stats(client)["model_version"]
    finally:
        first.stop()
    second = Service(tmp_path, env={"SDM_PERSONALIZER_CONTEXT_DIM": "32"})
    second.start()
    try:
        with second.client() as client:
            assert stats(client)["model_version"] == learned == 1
            assert configure(client, explorationPercentage=0.3)["explorationPercentage"] == 0.3
            assert rank(client, **request, eventId="before-restart") == ranked
            assert client.get("/v1/policies/personalizer").json()["context_dim"] == 128
            rank(client, **request)
    finally:
        second.stop()


def test_the_loops_policy_decided_through_the_v1_api(personalizer: Service) -> None:
    """The loop's policy is an ordinary one: v1 decide takes one context row per position
    (its model is shared by them), refuses a dict, and an eventId it used cannot be ranked."""
    with personalizer.client() as client:
        rank(client)  # the loop exists
        policy = client.get("/v1/policies/personalizer").json()
        rows = [[0.0] * policy["context_dim"] for _ in policy["arms"]]
        rows[0][0] = 1.0
        decided = client.post("/v1/policies/personalizer/decide", json={"context": rows})
        assert decided.status_code == 200, decided.text
        event_id = decided.json()["event_id"]
        one_row = {"context": {"tier": "gold"}}
        refused = client.post("/v1/policies/personalizer/decide", json=one_row)
        assert refused.status_code == 422 and refused.json()["field"] == "context"
        again = client.post(f"{V1}/rank", json={"actions": articles("News"), "eventId": event_id})
        assert_error(again, 400, "InvalidRankRequest")
