"""Simulated visitors of the landing-page MDP drive a qlearning policy over real HTTP.

Two uvicorn workers share a separate redis-server; four client threads play sessions of
:class:`~sdm_core.envs.LandingPageMDP` through decide and rewards. Some visitors vanish
mid-session (their step gets the default reward after the reward wait), some rewards are sent
twice. The test checks that no step is lost or learned twice, and that the greedy policy the
service learned is worth far more than where it started, and more than the myopic policy.
"""

from __future__ import annotations

import threading
import time
from collections import Counter
from pathlib import Path

import httpx
import numpy as np
import pytest

from sdm_core import dp
from sdm_core.envs import LandingPageMDP
from tests.servers import RedisServer, Service, running, wait_until

EPISODES_PER_CLIENT = 1250
CLIENTS = 4
ABANDON = 0.1  # the share of visitors who vanish before some step's reward
REPEAT = 0.05  # the share of rewards a client sends twice
TALLY_LOCK = threading.Lock()


def play_sessions(url: str, name: str, client_id: int, tally: Counter[str]) -> None:
    env = LandingPageMDP()
    rng = np.random.default_rng(client_id)
    counts: Counter[str] = Counter()
    with httpx.Client(base_url=url, timeout=10) as client:
        for episode in range(EPISODES_PER_CLIENT):
            session = f"c{client_id}-{episode}"
            state, _ = env.reset(seed=int(rng.integers(2**31)))
            counts["sessions"] += 1
            for step in range(env.horizon):
                decision = client.post(
                    f"/v1/policies/{name}/decide",
                    json={"session_id": session, "state": state, "event_id": f"{session}-{step}"},
                )
                decision.raise_for_status()
                if rng.random() < ABANDON / env.horizon:
                    counts["abandoned"] += 1
                    break
                action = env.action_names.index(decision.json()["arm"])
                next_state, reward, terminated, truncated, _ = env.step(action)
                ended = terminated or truncated
                body = {"event_id": f"{session}-{step}", "reward": reward}
                body |= {"done": True} if ended else {"next_state": next_state}
                for _ in range(2 if rng.random() < REPEAT else 1):
                    response = client.post(f"/v1/policies/{name}/rewards", json=body)
                    response.raise_for_status()
                    counts[response.json()["status"]] += 1
                if ended:
                    counts["done"] += 1
                    break
                state = next_state
    with TALLY_LOCK:
        tally.update(counts)


def greedy_value(stats: dict[str, object], env: LandingPageMDP) -> float:
    """The exact expected return of the greedy policy in ``stats`` (unvisited states: arm 0)."""
    actions = np.zeros(env.n_states, dtype=np.int64)
    states = stats["states"]
    assert isinstance(states, dict)
    for state, entry in states.items():
        actions[int(state)] = env.action_names.index(entry["greedy"])
    model = env.model()
    V = dp.policy_evaluation(model.P, model.R, dp.one_hot(actions, env.n_actions), gamma=1.0)
    return model.expected_return(V)


@pytest.mark.slow
def test_sessions_over_http_learn_toward_the_optimum_and_lose_no_step(
    tmp_path: Path, redis_server: RedisServer
) -> None:
    env = LandingPageMDP()
    model = env.model()
    optimum = model.expected_return(dp.value_iteration(model.P, model.R, gamma=1.0).V)
    myopic_actions = model.R.argmax(axis=1)
    myopic = model.expected_return(
        dp.policy_evaluation(model.P, model.R, dp.one_hot(myopic_actions, env.n_actions), 1.0)
    )
    service = Service(tmp_path, redis_url=redis_server.url, workers=2)
    with running(service), service.client() as client:
        name = "shop-sessions"
        created = client.post(
            "/v1/policies",
            json={
                "name": name,
                "algorithm": "qlearning",
                "arms": list(env.action_names),
                "n_states": env.n_states,
                "params": {"gamma": 1.0, "alpha": 0.5, "alpha_decay": 0.5},
                "exploration": 0.3,
                "reward_wait_seconds": 2.0,
                "default_reward": 0.0,
            },
        )
        assert created.status_code == 201, created.text
        start = greedy_value(client.get(f"/v1/policies/{name}/stats").json(), env)

        tally: Counter[str] = Counter()
        threads = [
            threading.Thread(target=play_sessions, args=(service.url, name, i, tally))
            for i in range(CLIENTS)
        ]
        began = time.monotonic()
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        elapsed = time.monotonic() - began
        wait_until(
            lambda: client.get(f"/v1/policies/{name}/stats").json()["pending"] == 0,
            10,
            "default rewards of the abandoned sessions",
        )
        stats = client.get(f"/v1/policies/{name}/stats").json()

    # Nothing lost, nothing learned twice: one TD update per accepted step and per abandoned
    # session's default, and the counts the clients were told are the server's.
    assert tally["abandoned"] > 0 and tally["duplicate"] > 0 and tally["late"] == 0
    assert stats["sessions"] == {
        "started": tally["sessions"],
        "done": tally["done"],
        "abandoned": tally["abandoned"],
    }
    assert stats["rewards"]["accepted"] == tally["accepted"]
    assert stats["rewards"]["duplicate"] == tally["duplicate"]
    assert stats["rewards"]["defaulted"] == tally["abandoned"]
    updates = sum(sum(entry["visits"].values()) for entry in stats["states"].values())
    assert updates == stats["model_version"] == tally["accepted"] + tally["abandoned"]
    assert sum(arm["n"] for arm in stats["arms"].values()) == updates

    # Learning: from an arbitrary start (1.8 per visitor) to at least 75% of the optimum
    # (11.33) and above the myopic policy (7.77). Thread interleaving and each worker's model
    # refresh change the order of updates, so runs differ: over HTTP, 5,000 sessions reached
    # 9.9 to 11.1 in four runs; 3,000 reached 7.9 to 10.7 and failed this bound twice in five
    # (early on, the greedy action of a rarely visited state still flips).
    learned = greedy_value(stats, env)
    print(
        f"{tally['sessions']} sessions in {elapsed:.1f} s; greedy value {start:.2f} -> "
        f"{learned:.2f} (optimum {optimum:.2f}, myopic {myopic:.2f})"
    )
    assert learned >= 0.75 * optimum
    assert learned > myopic > start
