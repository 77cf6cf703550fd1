"""/metrics adds up every worker process: one scrape gives the whole service's counts."""

from __future__ import annotations

from pathlib import Path

import httpx
from prometheus_client.parser import text_string_to_metric_families

from tests.servers import Service, running


def samples(text: str, name: str, **labels: str) -> float:
    return sum(
        sample.value
        for family in text_string_to_metric_families(text)
        for sample in family.samples
        if sample.name == name and all(sample.labels.get(k) == v for k, v in labels.items())
    )


def test_metrics_sum_over_two_workers(tmp_path: Path) -> None:
    service = Service(tmp_path, workers=2)
    with running(service):
        with service.client() as admin:
            body = {"name": "m", "algorithm": "ucb", "arms": ["a", "b"]}
            assert admin.post("/v1/policies", json=body).status_code == 201
        for i in range(40):  # a new connection each time, so both workers serve some
            with httpx.Client(base_url=service.url) as client:
                event = client.post("/v1/policies/m/decide", json={}).json()["event_id"]
                client.post("/v1/policies/m/rewards", json={"event_id": event, "reward": i % 2})
            with httpx.Client(base_url=service.url) as client:
                client.post("/v1/policies/m/rewards", json={"event_id": "nope", "reward": 1})
        for _ in range(5):  # whichever worker answers the scrape, it reports all of them
            text = httpx.get(f"{service.url}/metrics").text
            assert samples(text, "sdm_decisions_total", policy="m") == 40
            assert samples(text, "sdm_rewards_total", policy="m", status="accepted") == 40
            assert samples(text, "sdm_rewards_total", policy="m", status="unknown") == 40
            decide = samples(
                text,
                "sdm_http_request_duration_seconds_count",
                route="/v1/policies/{name}/decide",
            )
            assert decide == 40
