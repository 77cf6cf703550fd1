"""Policies: create, list, read, delete, reset, and their statistics."""

from __future__ import annotations

import time

import numpy as np
from fastapi import APIRouter, Response

from app.api.deps import EngineDep, SettingsDep, StoreDep
from app.api.problems import problems
from app.auth import AdminKey, ClientKey
from app.errors import ProblemError, bad_input, policy_not_found
from app.policy_config import PolicyConfig
from app.schemas import (
    ArmStats,
    PolicyCreate,
    PolicyName,
    PolicyOut,
    RewardCounts,
    SessionCounts,
    SessionId,
    SessionOut,
    StateStats,
    StatsResponse,
)
from app.settings import Settings
from app.store.redis_store import RedisStore
from sdm_core.learner import Transition
from sdm_core.policies import algorithm_class

router = APIRouter(prefix="/v1/policies", tags=["policies"])


def policy_out(config: PolicyConfig, version: int) -> PolicyOut:
    return PolicyOut(
        name=config.name,
        algorithm=config.algorithm,
        arms=list(config.arms),
        context_dim=config.context_dim,
        n_states=config.n_states,
        params=config.params,
        exploration=config.exploration,
        reward_wait_seconds=config.reward_wait_seconds,
        default_reward=config.default_reward,
        created_at=config.created_at,
        model_version=version,
    )


def checked_config(body: PolicyCreate, settings: Settings) -> PolicyConfig:
    """The configuration of ``body``, or a 422 naming the field that is wrong."""
    if body.name == settings.personalizer_policy:
        raise ProblemError(
            409,
            "Policy name reserved",
            f"{body.name!r} is the policy of the Personalizer routes (SDM_PERSONALIZER_POLICY), "
            "which create it themselves; choose another name",
            "name",
        )
    if len(body.arms) > settings.max_arms:
        raise bad_input(f"{len(body.arms)} arms; at most {settings.max_arms} are allowed", "arms")
    if len(set(body.arms)) < len(body.arms):
        raise bad_input("arm names must be distinct", "arms")
    if body.context_dim is not None and body.context_dim > settings.max_context_dim:
        raise bad_input(
            f"context_dim {body.context_dim} exceeds the limit of {settings.max_context_dim}",
            "context_dim",
        )
    observes = algorithm_class(body.algorithm).observes
    if observes == "context" and body.context_dim is None:
        raise bad_input(f"{body.algorithm} needs context_dim", "context_dim")
    if (observes == "state") != (body.n_states is not None):
        raise bad_input(
            f"{body.algorithm} {'needs' if observes == 'state' else 'takes no'} n_states: "
            "only policies that decide on session states (qlearning) have one",
            "n_states",
        )
    if observes == "state" and body.context_dim is not None:
        raise bad_input(
            f"{body.algorithm} decides on session states; leave context_dim out", "context_dim"
        )
    if body.n_states is not None and body.n_states > settings.max_states:
        raise bad_input(
            f"n_states {body.n_states} exceeds the limit of {settings.max_states}", "n_states"
        )
    numbers = model_numbers(body)
    if numbers > settings.max_model_numbers:
        raise bad_input(
            f"the model would hold {numbers:,} numbers, more than the limit of "
            f"{settings.max_model_numbers:,} (SDM_MAX_MODEL_NUMBERS): fewer arms, a smaller "
            "context_dim or fewer states",
            "context_dim" if body.context_dim is not None else "n_states",
        )
    for reserved in ("n_arms", "context_dim", "n_states", "exploration"):
        if reserved in body.params:
            raise bad_input(f"{reserved} is a field of the policy, not a parameter", "params")
    config = PolicyConfig(
        name=body.name,
        algorithm=body.algorithm,
        arms=tuple(body.arms),
        context_dim=body.context_dim,
        n_states=body.n_states,
        params=body.params,
        exploration=body.exploration,
        reward_wait_seconds=body.reward_wait_seconds,
        default_reward=body.default_reward,
        created_at=time.time(),
    )
    try:
        policy = config.new_policy()
    except (ValueError, TypeError) as error:
        raise bad_input(str(error), "params") from None
    try:  # the default reward must be one the algorithm can learn
        context = None if body.context_dim is None else [0.0] * body.context_dim
        policy.learn(
            Transition(0 if body.n_states is not None else context, 0, body.default_reward)
        )
    except ValueError as error:
        raise bad_input(str(error), "default_reward") from None
    return config


def model_numbers(body: PolicyCreate) -> int:
    """How many numbers the policy's model holds in Redis (its largest arrays)."""
    K = len(body.arms)
    if algorithm_class(body.algorithm).update_rule == "linucb" and body.context_dim is not None:
        models = 1 if body.params.get("shared_model") is True else K
        return models * body.context_dim**2
    return K * (body.n_states or 1)


async def existing_config(store: RedisStore, name: str) -> PolicyConfig:
    config = await store.get_config(name)
    if config is None:
        raise policy_not_found(name)
    return config


@router.post(
    "",
    status_code=201,
    dependencies=[AdminKey],
    responses=problems(401, 403, 409, 413, 422, 503),
    summary="Create a policy",
)
async def create_policy(body: PolicyCreate, store: StoreDep, settings: SettingsDep) -> PolicyOut:
    config = checked_config(body, settings)
    if not await store.create_policy(config):
        raise ProblemError(409, "Policy exists", f"a policy named {body.name!r} exists", "name")
    return policy_out(config, 0)


@router.get("", dependencies=[ClientKey], responses=problems(401, 503), summary="List policies")
async def list_policies(store: StoreDep) -> list[PolicyOut]:
    return [policy_out(config, version) for config, version in await store.list_policies()]


@router.get(
    "/{name}", dependencies=[ClientKey], responses=problems(401, 404, 503), summary="Read a policy"
)
async def get_policy(name: PolicyName, store: StoreDep) -> PolicyOut:
    config = await existing_config(store, name)
    version = await store.model_version(name)
    if version is None:
        raise policy_not_found(name)
    return policy_out(config, version[0])


@router.delete(
    "/{name}",
    status_code=204,
    dependencies=[AdminKey],
    responses=problems(401, 403, 404, 503),
    summary="Delete a policy, its model and its log",
)
async def delete_policy(name: PolicyName, store: StoreDep, engine: EngineDep) -> Response:
    if not await store.delete_policy(name):
        raise policy_not_found(name)
    engine.forget(name)
    return Response(status_code=204)


@router.post(
    "/{name}/reset",
    dependencies=[AdminKey],
    responses=problems(401, 403, 404, 503),
    summary="Forget what a policy learned (the log is kept)",
)
async def reset_policy(name: PolicyName, store: StoreDep, engine: EngineDep) -> PolicyOut:
    config = await existing_config(store, name)
    version = await store.reset_policy(config)
    engine.forget(name)
    return policy_out(config, version)


@router.get(
    "/{name}/stats",
    dependencies=[ClientKey],
    responses=problems(401, 404, 503),
    summary="Decisions, learned counts per arm, and reward outcomes",
    response_model_exclude_none=True,
)
async def policy_stats(name: PolicyName, store: StoreDep) -> StatsResponse:
    config = await existing_config(store, name)
    counters = await store.counters(name)
    if config.observes == "state":
        return await session_stats(store, config, counters)
    version, n, s = await store.arm_statistics(config)
    return StatsResponse(
        decisions=counters.get("decisions", 0),
        pending=await store.pending_count(name),
        model_version=version,
        arms=arm_stats(config, n, s, counters),
        rewards=reward_counts(counters),
    )


def arm_stats(
    config: PolicyConfig, n: np.ndarray, s: np.ndarray, counters: dict[str, int]
) -> dict[str, ArmStats]:
    return {
        arm: ArmStats(
            n=float(n[k]), reward_sum=float(s[k]), decisions=counters.get(f"decisions:{k}", 0)
        )
        for k, arm in enumerate(config.arms)
    }


def reward_counts(counters: dict[str, int]) -> RewardCounts:
    return RewardCounts(**{key: counters.get(key, 0) for key in RewardCounts.model_fields})


async def session_stats(
    store: RedisStore, config: PolicyConfig, counters: dict[str, int]
) -> StatsResponse:
    """The bandit statistics plus sessions, and the greedy arm, the action values (``Q``) and
    the visits of every state learned in so far."""
    model = await store.load_model(config)
    if model is None:
        raise policy_not_found(config.name)
    n_states = config.n_states or 0
    policy = config.policy_from_arrays(model.arrays)
    greedy = policy.greedy_actions(np.arange(n_states), n_states)
    Q, visits = model.arrays["Q"], model.arrays["visits"]
    states = {
        str(state): StateStats(
            greedy=config.arms[greedy[state]],
            q=dict(zip(config.arms, Q[state].tolist(), strict=True)),
            visits=dict(zip(config.arms, visits[state].tolist(), strict=True)),
        )
        for state in np.flatnonzero(visits.sum(axis=1))
    }
    return StatsResponse(
        decisions=counters.get("decisions", 0),
        pending=await store.pending_count(config.name),
        model_version=model.version,
        arms=arm_stats(config, model.arrays["n"], model.arrays["reward_sum"], counters),
        rewards=reward_counts(counters),
        sessions=SessionCounts(
            started=counters.get("sessions", 0),
            done=counters.get("sessions_done", 0),
            abandoned=counters.get("sessions_abandoned", 0),
        ),
        states=states,
    )


@router.get(
    "/{name}/sessions/{session_id}",
    dependencies=[ClientKey],
    responses=problems(401, 404, 503),
    summary="A session of a qlearning policy: its status, steps and return",
)
async def get_session(name: PolicyName, session_id: SessionId, store: StoreDep) -> SessionOut:
    await existing_config(store, name)
    fields = await store.session(name, session_id)
    if fields is None:
        raise ProblemError(
            404,
            "Session not found",
            f"policy {name!r} has no session {session_id!r}: it never started, or it expired",
            "session_id",
        )
    return SessionOut(
        session_id=session_id,
        status=fields["status"],
        steps=int(fields["steps"]),
        return_=float(fields.get("return", 0.0)),
        awaiting_event_id=fields["pending"] or None,
        expected_state=int(fields["expect"]) if fields["expect"] else None,
    )
