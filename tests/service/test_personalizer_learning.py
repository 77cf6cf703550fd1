"""The Personalizer loop learns, and its log evaluates offline: simulated visitors with per-page
features (``sdm_core.envs.PageFeatures``) drive Rank and Reward over real HTTP, two uvicorn
workers sharing one Redis.

Why the bounds hold: a page's purchase probability is ``x_t^T W z_k``, bilinear in the visitor
and page features, which is what the loop's crossed features (context x action, notes §2.2.1)
span, apart from the visitor's age and hour entering as raw numbers where the simulator bins
them. In-process runs of the same learner close 83-84% of the gap between the uniform choice and
the oracle over decisions 2,000-3,000 (seeds 0 and 1). Over HTTP the two clients' interleaving
and the workers' cached models (up to ``model_refresh_seconds`` old) vary from run to run: eight
runs closed 66-80% (mean 75%, sd 4.3%); the 66% was a whole-suite run, which a bound of 70%
failed. The test asks for 55%, more than four standard deviations below that mean and still ten
points above what the best single page closes for every visitor (45%): only a policy that
learned per visitor passes.

The offline check compares the DR estimate of the final policy with its value measured on fresh
visitors, ranked with deferred activation and never activated, so they are not learned from. A
95% interval misses the truth in one run of twenty by its very definition (here DR's estimate
was above the truth by 0.9 to 2.2 standard errors in three runs, its interval resting on an
effective sample of about 80 events), so the check allows 3.29 standard errors (the 99.9%
interval), plus the probes' own error.
"""

from __future__ import annotations

import threading
from collections.abc import Iterator
from typing import Any

import numpy as np
import pytest

from sdm_core.envs.page_features import CATEGORIES, PageFeatures, encode_page
from sdm_core.learner import Z_95
from tests.servers import Service

V1 = "/personalizer/v1.0"
Z_999 = 3.29  # the two-sided 99.9% normal quantile
ROUNDS_PER_CLIENT, CLIENTS, PROBES = 1500, 2, 600


@pytest.fixture(scope="module")
def loop(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Service]:
    service = Service(tmp_path_factory.mktemp("personalizer-learning"), workers=2)
    service.start()
    yield service
    service.stop()


def page_actions(env: PageFeatures) -> list[dict[str, Any]]:
    """The env's pages as Personalizer actions: category (one-hot), premium, discount."""
    return [
        {
            "id": f"page-{k}",
            "features": [
                {
                    "category": CATEGORIES[int(np.argmax(z[1:4]))],
                    "premium": float(z[4]),
                    "discount": bool(z[5]),
                }
            ],
        }
        for k, z in enumerate(env.pages)
    ]


def visit(
    service: Service, env: PageFeatures, seed: int, rounds: int, deferred: bool = False
) -> np.ndarray:
    """``rounds`` visitors ranked (and rewarded with a purchase unless ``deferred``); per
    decision, the purchase probability of the page shown, the best page's and the average."""
    rng = np.random.default_rng(seed)
    actions = page_actions(env)
    seen = np.empty((rounds, 3))
    with service.client() as client:
        for i in range(rounds):
            visitor = env.sample_visitor(rng)
            body = {
                "contextFeatures": [{"visitor": dict(visitor)}],
                "actions": actions,
                "deferActivation": deferred,
                "eventId": f"visit-{seed}-{i}",  # seeds the draw: the run repeats
            }
            ranked = client.post(f"{V1}/rank", json=body).json()
            p = env.purchase_probabilities(env.contexts(visitor))
            shown = int(ranked["rewardActionId"].removeprefix("page-"))
            seen[i] = p[shown], p.max(), p.mean()
            if not deferred:
                value = float(rng.random() < p[shown])
                url = f"{V1}/events/{ranked['eventId']}/reward"
                assert client.post(url, json={"value": value}).status_code == 204
    return seen


@pytest.mark.slow
def test_rank_and_reward_approach_the_oracle_and_evaluate_offline(loop: Service) -> None:
    env = PageFeatures.random(n_pages=5, seed=0)
    with loop.client() as client:
        config = client.get(f"{V1}/configurations/service").json()
        config["explorationPercentage"] = 0.05
        assert client.put(f"{V1}/configurations/service", json=config).status_code == 200

    results: list[np.ndarray] = [np.empty(0)] * CLIENTS

    def run(index: int) -> None:
        results[index] = visit(loop, env, seed=100 + index, rounds=ROUNDS_PER_CLIENT)

    threads = [threading.Thread(target=run, args=(i,)) for i in range(CLIENTS)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    last = np.concatenate([seen[-ROUNDS_PER_CLIENT // 3 :] for seen in results])
    shown, oracle, uniform = last.mean(axis=0)
    closed = (shown - uniform) / (oracle - uniform)
    print(f"last third: shown {shown:.4f}, oracle {oracle:.4f}, uniform {uniform:.4f}")
    assert closed >= 0.55, f"closed {closed:.0%} of the gap to the oracle"

    # The final policy's true value, measured on fresh visitors without teaching it anything.
    probes = visit(loop, env, seed=7, rounds=PROBES, deferred=True)
    truth = probes[:, 0].mean()
    with loop.client() as client:
        stats = client.get("/v1/policies/personalizer/stats").json()
        assert stats["rewards"]["accepted"] == CLIENTS * ROUNDS_PER_CLIENT
        body = {
            "candidates": [{"policy": "personalizer", "label": "live"}],
            "estimators": ["ips", "dr"],
            "bootstrap": 0,
        }
        response = client.post("/v1/policies/personalizer/evaluate", json=body, timeout=300)
    assert response.status_code == 200, response.text
    report = response.json()
    assert report["events"] == CLIENTS * ROUNDS_PER_CLIENT  # the deferred probes have no reward
    estimate = report["candidates"][0]["estimates"]["dr"]
    print(f"live policy: true value {truth:.4f}, DR {estimate['value']:.4f} {estimate}")
    low, high = estimate["normal_ci"]
    se = (high - low) / (2 * Z_95)
    # 0.02: the probes' own error (sd 0.15 / sqrt 600)
    assert abs(estimate["value"] - truth) <= Z_999 * se + 0.02


def test_page_actions_describe_the_envs_pages() -> None:
    env = PageFeatures.random(n_pages=4, seed=3)
    for action, z in zip(page_actions(env), env.pages, strict=True):
        np.testing.assert_array_equal(encode_page(action["features"][0]), z)
