"""The v1 calls the end-to-end tests make again and again, each asserting its success."""

from __future__ import annotations

from typing import Any

import httpx


def decide(client: httpx.Client, name: str, **body: Any) -> dict[str, Any]:
    """``POST /v1/policies/{name}/decide`` with ``body``: the decision."""
    response = client.post(f"/v1/policies/{name}/decide", json=body)
    assert response.status_code == 200, response.text
    decision: dict[str, Any] = response.json()
    return decision


def reward(client: httpx.Client, name: str, event_id: str, value: float, **step: Any) -> str:
    """``POST /v1/policies/{name}/rewards`` (a session step's ``next_state`` or ``done`` in
    ``step``): the reward's status."""
    response = client.post(
        f"/v1/policies/{name}/rewards", json={"event_id": event_id, "reward": value, **step}
    )
    assert response.status_code == 200, response.text
    return str(response.json()["status"])
