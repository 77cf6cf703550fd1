"""What the dashboard reads: the policies at a glance, each policy's time series, and its latest
offline evaluations against baselines.

Same keys as the rest of the API: the overview and the series need a client key (they show what
``GET .../stats`` shows), the evaluations an admin key (they read the log, as
``POST .../evaluate`` does).
"""

from __future__ import annotations

import functools
import json
import math
import time
import uuid
from typing import Annotated, Any

import numpy as np
from fastapi import APIRouter, Query
from pydantic import BaseModel, ConfigDict, Field

from app.api.deps import SettingsDep, StoreDep
from app.api.evaluate import CandidateConfig, EvaluateRequest, evaluate_policy
from app.api.events import joined_records
from app.api.policies import existing_config
from app.api.problems import problems
from app.auth import AdminKey, ClientKey
from app.errors import bad_input
from app.policy_config import PolicyConfig
from app.schemas import PolicyName
from app.store.redis_store import ARM_STATISTICS, PolicyKeys, RedisStore, text, unpack
from app.timeseries import SeriesSettings, SeriesStore, series_points
from sdm_core.learner import Z_95
from sdm_core.policies import make_policy

router = APIRouter(tags=["dashboard"])
#: Evaluations kept per policy (the newest); each is kept this long at most.
EVALUATIONS_KEPT = 10
EVALUATIONS_TTL_SECONDS = 30 * 86_400


@functools.cache
def series_settings() -> SeriesSettings:
    """The time series' settings, read from the environment once per process."""
    return SeriesSettings()


def evaluations_key(name: str) -> str:
    return f"{PolicyKeys(name).prefix}:evaluations"


@router.get(
    "/v1/dashboard/policies",
    dependencies=[ClientKey],
    responses=problems(401, 503),
    summary="Every policy at a glance: settings, decisions, rewards, last activity",
)
async def overview(store: StoreDep) -> list[dict[str, Any]]:
    policies = await store.list_policies()
    pipe = store.client.pipeline(transaction=False)
    for config, _ in policies:
        keys = PolicyKeys(config.name)
        pipe.hgetall(keys.counters)
        pipe.hmget(keys.model, list(ARM_STATISTICS))
    replies = await pipe.execute()
    latest = await SeriesStore(store, series_settings()).latest([c.name for c, _ in policies])
    rows = []
    for (config, version), counts, model, snapshot in zip(
        policies, replies[::2], replies[1::2], latest, strict=True
    ):
        counters = {text(key): int(value) for key, value in counts.items()}
        n_raw, s_raw = model
        learned = reward = 0.0
        if n_raw is not None and s_raw is not None:
            learned = float(unpack(n_raw, (config.n_arms,)).sum())
            reward = float(unpack(s_raw, (config.n_arms,)).sum())
        decisions = counters.get("decisions", 0)
        rows.append(
            {
                "name": config.name,
                "algorithm": config.algorithm,
                "arms": list(config.arms),
                "exploration": config.exploration,
                "reward_wait_seconds": config.reward_wait_seconds,
                "model_version": version,
                "decisions": decisions,
                "accepted": counters.get("accepted", 0),
                "defaulted": counters.get("defaulted", 0),
                "reward_rate": counters.get("accepted", 0) / decisions if decisions else None,
                "reward_per_decision": reward / learned if learned else None,
                "last_activity": None if snapshot is None else snapshot.active,
                "created_at": config.created_at,
            }
        )
    return rows


@router.get(
    "/v1/policies/{name}/series",
    dependencies=[ClientKey],
    responses=problems(401, 404, 503),
    summary="The policy's time series: per bucket, decisions, reward outcomes, reward per "
    "decision, and each arm's share and learned mean with its 95% interval",
)
async def policy_series(
    name: PolicyName,
    store: StoreDep,
    since: Annotated[
        float | None, Query(ge=0, description="Only buckets from this Unix time on.")
    ] = None,
) -> dict[str, Any]:
    config = await existing_config(store, name)
    settings = series_settings()
    snapshots = await SeriesStore(store, settings).snapshots(name, since)
    points = series_points(snapshots, config, settings.bucket_seconds)
    first = 0 if since is None else int(since // settings.bucket_seconds) * settings.bucket_seconds
    return {
        "policy": name,
        "arms": list(config.arms),
        "bucket_seconds": settings.bucket_seconds,
        "interval_seconds": settings.interval_seconds,
        "retention_seconds": settings.retention_seconds,
        "points": [p for p in points if since is None or p["bucket"] >= first],
    }


# -- offline evaluations against baselines ------------------------------------------------------


class EvaluationRequest(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [{"candidates": ["linucb:alpha=0.5"], "bootstrap": 100, "fixed_arm": "a"}]
        },
    )

    candidates: list[CandidateConfig] = Field(default_factory=list, max_length=18)
    estimators: list[str] | None = None
    bootstrap: int = Field(100, ge=0, le=2000)
    seed: int = 0
    max_events: int | None = Field(None, ge=1)
    fixed_arm: str | None = Field(
        None, description="The arm of the fixed baseline (default: the most decided one)."
    )


def baselines(config: PolicyConfig, fixed_arm: int) -> list[dict[str, Any]]:
    """A uniform policy and one that always shows ``fixed_arm``, as fixed candidates (policy
    files, as ``to_dict`` writes them): epsilon-greedy with epsilon 1 and, with epsilon 0, a mean
    of 1 for ``fixed_arm`` and 0 for the others; for sessions, Q-learning likewise."""
    K, arm = config.n_arms, config.arms[fixed_arm]
    one_hot = [1.0 if k == fixed_arm else 0.0 for k in range(K)]
    if config.observes == "state":
        n_states = config.n_states or 1
        uniform = make_policy("qlearning", n_states=n_states, n_arms=K, exploration=1.0)
        fixed = make_policy("qlearning", n_states=n_states, n_arms=K, exploration=0.0).to_dict()
        fixed["state"]["Q"] = [one_hot] * n_states
    else:
        uniform = make_policy("epsilon_greedy", n_arms=K, epsilon=1.0)
        fixed = make_policy("epsilon_greedy", n_arms=K, epsilon=0.0).to_dict()
        fixed["state"].update(n=[1.0] * K, reward_sum=one_hot)
    return [{**uniform.to_dict(), "label": "uniform"}, {**fixed, "label": f"always {arm}"}]


async def logging_value(
    store: RedisStore, config: PolicyConfig, limit: int
) -> dict[str, Any] | None:
    """The logging policy's own value on the same log: the mean learned reward per decision (per
    session, for sessions: the return of each ended session), with its 95% normal interval."""
    values: list[float] = []
    returns: dict[str, float] = {}
    async for record in joined_records(store, config.name, limit):
        if record["reward_status"] not in ("accepted", "defaulted"):
            continue
        if config.observes != "state":
            values.append(float(record["reward"]))
            continue
        session = record["session_id"]
        returns[session] = returns.get(session, 0.0) + float(record["reward"])
        if record.get("done"):
            values.append(returns.pop(session))
    if not values:
        return None
    array = np.asarray(values)
    mean = float(array.mean())
    half = Z_95 * float(array.std(ddof=1)) / math.sqrt(len(array)) if len(array) > 1 else 0.0
    return {"value": mean, "normal_ci": [mean - half, mean + half], "n": len(array)}


@router.post(
    "/v1/policies/{name}/evaluations",
    dependencies=[AdminKey],
    responses=problems(401, 403, 404, 413, 422, 503),
    summary="Evaluate candidates offline against the logging policy, a uniform and a fixed "
    "baseline, and keep the result for the dashboard",
    description="Runs `POST /v1/policies/{name}/evaluate` with the candidates and two "
    f"baselines added, computes the logging policy's value on the same log, and keeps the "
    f"{EVALUATIONS_KEPT} latest results (read them with GET).",
)
async def run_evaluation(
    name: PolicyName, body: EvaluationRequest, store: StoreDep, settings: SettingsDep
) -> dict[str, Any]:
    config = await existing_config(store, name)
    if body.fixed_arm is None:
        counters = await store.counters(name)
        fixed = max(range(config.n_arms), key=lambda k: counters.get(f"decisions:{k}", 0))
    elif body.fixed_arm in config.arms:
        fixed = config.arms.index(body.fixed_arm)
    else:
        raise bad_input(f"unknown arm {body.fixed_arm!r}", "fixed_arm")
    request = EvaluateRequest(
        candidates=[*body.candidates, *baselines(config, fixed)],
        estimators=body.estimators,
        bootstrap=body.bootstrap,
        seed=body.seed,
        max_events=body.max_events,
    )
    document = await evaluate_policy(name, request, store, settings)
    limit = min(body.max_events or settings.evaluate_max_events, settings.evaluate_max_events)
    record = {
        "id": uuid.uuid4().hex[:12],
        "at": time.time(),
        "events": document.get("events"),
        "bootstrap": body.bootstrap,
        "baselines": ["uniform", f"always {config.arms[fixed]}"],
        "logging": await logging_value(store, config, limit),
        "candidates": [
            {key: value for key, value in candidate.items() if key != "replay_curve"}
            for candidate in document["candidates"]
        ],
    }
    key = evaluations_key(name)
    pipe = store.client.pipeline(transaction=False)
    pipe.lpush(key, json.dumps(record))
    pipe.ltrim(key, 0, EVALUATIONS_KEPT - 1)
    pipe.expire(key, EVALUATIONS_TTL_SECONDS)
    await pipe.execute()
    return record


@router.get(
    "/v1/policies/{name}/evaluations",
    dependencies=[AdminKey],
    responses=problems(401, 403, 404, 503),
    summary="The latest offline evaluations run with POST .../evaluations, newest first",
)
async def list_evaluations(name: PolicyName, store: StoreDep) -> list[dict[str, Any]]:
    config = await existing_config(store, name)
    records = [json.loads(item) for item in await store.client.lrange(evaluations_key(name), 0, -1)]
    return [record for record in records if record["at"] >= config.created_at]
