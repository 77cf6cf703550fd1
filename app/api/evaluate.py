"""Offline evaluation of candidate policies on a policy's own event log.

The route writes the joined log (what ``GET .../events`` exports) to a temporary JSON-lines file,
at most ``SDM_EVALUATE_MAX_EVENTS`` decisions, and runs :func:`sdm_core.ope.evaluate_log` on it
in a worker thread: the same call on the same file contents as ``sdm evaluate --log`` on the
export, so both give the same numbers. The log is read once into its columnar cache, memory
stays flat (every pass streams the cache), and a run longer than
``SDM_EVALUATE_TIMEOUT_SECONDS``, the export included, is stopped with a 503. With ``since``, the
export starts at that time (less :data:`EXPORT_MARGIN_SECONDS`), so that the cap on the events
read applies to the range asked for, not to the start of the log.

A candidate is a spec, a config or ``to_dict()``, ``{"policy": "<name>"}`` (that live policy as it
is now), or another system's policy as its distribution for each logged event,
``{"label": ..., "probabilities": {"<event_id>": {"<arm>": p, ...}, ...}}``. Reward predictions
may be given the same way (``reward_predictions``). Every answer has the logging policy's
observed value and a uniform-random baseline (``baseline_arm`` adds one); ``since`` and
``until`` restrict it to a time range. A log of multi-slot decisions is evaluated as a whole
(every slot's decision is an event) and slot by slot, under ``slots`` (the most frequent slots
with at least ``SDM_EVALUATE_MIN_EVENTS`` rewarded decisions, as ``evaluate_log`` picks them);
``slot`` evaluates one slot alone.
"""

from __future__ import annotations

import asyncio
import json
import tempfile
import time
from collections import Counter
from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated, Any, Literal

from fastapi import APIRouter
from pydantic import BaseModel, ConfigDict, Field, FiniteFloat

from app.api.deps import SettingsDep, StoreDep
from app.api.events import joined_records
from app.api.problems import problems
from app.auth import AdminKey
from app.errors import ProblemError, bad_input, policy_not_found
from app.policy_config import PolicyConfig
from app.schemas import PolicyName
from app.store.redis_store import RedisStore
from sdm_core.ope import evaluate_log
from sdm_core.ope.cache import PerEvent
from sdm_core.ope.estimators import parse_estimators
from sdm_core.ope.evaluate import DEFAULT_SEQUENTIAL, Evaluation, Progress
from sdm_core.ope.logs import LogFormatError
from sdm_core.ope.targets import AnyCandidate, candidate_from

router = APIRouter(prefix="/v1/policies", tags=["evaluation"])

#: How much earlier than ``since`` the export starts: the log's entries are stamped by Redis's
#: clock, a decision's ``timestamp`` by its API process's; this covers any skew between them
#: (``evaluate_log`` then keeps exactly the decisions from ``since`` on).
EXPORT_MARGIN_SECONDS = 60.0

CandidateConfig = Annotated[
    str | dict[str, Any],
    Field(
        description="A spec (linucb:alpha=0.5, learns from the log), a config object "
        "(algorithm, params, exploration, label, and state for a fixed policy), "
        '{"policy": "<name>"}: that live policy as it is now, or another system\'s policy: '
        '{"label": "...", "probabilities": {"<event_id>": {"<arm>": 0.2, ...}, ...}}.'
    ),
]
Moment = Annotated[
    FiniteFloat | datetime,
    Field(
        description="Seconds since the epoch, or an ISO 8601 date and time (UTC unless it says)."
    ),
]
#: The latest export start a Redis stream id can hold (its milliseconds are 64-bit).
LATEST_START = 1e15


class EvaluateRequest(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "candidates": [
                        "linucb:alpha=0.5,label=lin-0.5",
                        {"algorithm": "epsilon_greedy", "params": {"epsilon": 0.1}},
                        {"policy": "home-v2"},
                    ],
                    "estimators": ["ips", "snips", "dr", "switch_dr", "replay"],
                    "bootstrap": 200,
                    "baseline_arm": "a",
                }
            ]
        },
    )

    candidates: list[CandidateConfig] = Field(min_length=1, max_length=20)
    estimators: list[str] | None = Field(
        None,
        description="Default: ips, snips, dm, dr, replay (sessions: pdis, wpdis, pddr); also "
        "clipped_ips, sndr, switch_dr, dr_os, with their tuning (switch_dr:lambda=auto).",
    )
    bootstrap: int = Field(200, ge=0, le=2000, description="Bootstrap replicates (0: none).")
    seed: int = 0
    gamma: float = Field(1.0, ge=0.0, le=1.0, description="Sessions: the discount factor.")
    max_events: int | None = Field(
        None, ge=1, description="Read at most this many decisions (default: the server's cap)."
    )
    slot: str | None = Field(
        None, description="Multi-slot logs: evaluate this slot's decisions only."
    )
    reward_model: Literal["ridge", "logistic"] = Field(
        "ridge", description="The reward model of DM and the DR family."
    )
    reward_structure: Literal["auto", "per_arm", "pooled"] = Field(
        "auto", description="Pooled over arms with action features (auto: for per-arm contexts)."
    )
    fold_seed: int = Field(0, description="Seed of the reward model's cross-fitting folds.")
    reward_predictions: dict[str, Any] | None = Field(
        None,
        description='Your own reward predictions instead of a fitted model: {"<event_id>": '
        '{"<arm>": q, ...}, ...}.',
    )
    baseline_arm: str | None = Field(None, description="Also report always this arm.")
    since: Moment | None = Field(None, description="Evaluate the decisions from then on.")
    until: Moment | None = Field(None, description="Evaluate the decisions before then.")


class DeadlineExceededError(Exception):
    """The evaluation ran past its time budget."""


@router.post(
    "/{name}/evaluate",
    dependencies=[AdminKey],
    responses=problems(401, 403, 404, 413, 422, 503),
    summary="Estimate how candidate policies would have done on this policy's log",
    description="Runs sdm_core.ope.evaluate_log on the policy's own logged decisions, as "
    "`sdm evaluate` does on the exported log, and returns every candidate's estimates (value, "
    "95% normal and bootstrap intervals, effective sample size, diagnostics, warnings), best "
    "first, next to the logging policy's observed value and the baselines.",
)
async def evaluate_policy(
    name: PolicyName, body: EvaluateRequest, store: StoreDep, settings: SettingsDep
) -> dict[str, Any]:
    config = await store.get_config(name)
    if config is None:
        raise policy_not_found(name)
    check_options(config, body)
    limit = min(body.max_events or settings.evaluate_max_events, settings.evaluate_max_events)
    deadline = time.monotonic() + settings.evaluate_timeout_seconds  # the export is part of it
    since, until = seconds(body.since), seconds(body.until)
    with tempfile.TemporaryDirectory(prefix="sdm-evaluate-") as directory:
        log = Path(directory) / "events.jsonl"
        try:
            rewarded, by_slot = await export_log(store, name, log, limit, since, until, deadline)
        except DeadlineExceededError as stopped:
            raise too_long(settings.evaluate_timeout_seconds, str(stopped)) from None
        where = "" if since is None and until is None else " in the time range asked for"
        if body.slot is not None:
            if body.slot not in by_slot:
                raise bad_input(f"the log has no decision of slot {body.slot!r}{where}", "slot")
            rewarded = by_slot[body.slot]
        if rewarded < settings.evaluate_min_events:
            raise ProblemError(
                422,
                "Log too small",
                f"policy {name!r} has {rewarded} decisions with a learned reward in its log"
                f"{where}; an evaluation needs at least {settings.evaluate_min_events}",
                "name",
            )
        candidates = [await resolve_candidate(store, config, c, rewarded) for c in body.candidates]
        min_slot_events = settings.evaluate_min_events
        try:
            result = await asyncio.to_thread(
                run_evaluation, log, config, candidates, body, min_slot_events, deadline
            )
        except DeadlineExceededError as stopped:
            raise too_long(settings.evaluate_timeout_seconds, str(stopped)) from None
        except (LogFormatError, ValueError) as error:
            field = "reward_predictions" if str(error).startswith("reward_predictions") else None
            raise bad_input(str(error), field or "candidates") from None
    return result.to_dict(policy=name, seed=body.seed, bootstrap=body.bootstrap)


def too_long(timeout: float, stage: str) -> ProblemError:
    """The 503 of an evaluation that ran past its time budget, saying where it was."""
    return ProblemError(
        503,
        "Evaluation too long",
        f"the evaluation ran past {timeout} s {stage}; evaluate fewer events (max_events, "
        "since, until), candidates or bootstrap replicates",
        "max_events",
        headers={"Retry-After": "1"},
    )


def check_options(config: PolicyConfig, body: EvaluateRequest) -> None:
    """A 422 naming the field for options that do not fit the policy's log."""
    sequential = config.kind == "qlearning"
    if body.estimators is not None:
        if sequential:
            wrong = [e for e in body.estimators if e not in DEFAULT_SEQUENTIAL]
            if wrong:
                raise bad_input(
                    f"estimators {wrong} do not apply to this log of sessions; choose from "
                    f"{list(DEFAULT_SEQUENTIAL)}",
                    "estimators",
                )
        else:
            try:
                parse_estimators([e for e in body.estimators if e != "replay"] or ["ips"])
            except ValueError as error:
                raise bad_input(f"{error} (or replay)", "estimators") from None
    if body.baseline_arm is not None and body.baseline_arm not in config.arms:
        raise bad_input(
            f"baseline_arm {body.baseline_arm!r} is not an arm of the policy: {list(config.arms)}",
            "baseline_arm",
        )
    since, until = seconds(body.since), seconds(body.until)
    if since is not None and until is not None and not since < until:
        raise bad_input("since must come before until", "since")


def seconds(moment: float | datetime | None) -> float | None:
    """Seconds since the epoch; a date and time without a zone is UTC, as ``sdm evaluate``
    reads it."""
    if isinstance(moment, datetime):
        return (moment if moment.tzinfo else moment.replace(tzinfo=UTC)).timestamp()
    return moment


async def export_log(
    store: RedisStore,
    name: str,
    path: Path,
    limit: int,
    since: float | None,
    until: float | None,
    deadline: float,
) -> tuple[int, Counter[str]]:
    """Write the joined log to ``path``, from ``since`` (less :data:`EXPORT_MARGIN_SECONDS`)
    on: the number of decisions with a learned reward from ``since`` to ``until``, and the
    number of them in each slot of multi-slot ranks. ``DeadlineExceededError`` once
    ``time.monotonic()`` passes ``deadline``."""
    rewarded, slots, read = 0, Counter[str](), 0
    start = None if since is None else min(since - EXPORT_MARGIN_SECONDS, LATEST_START)
    with path.open("w") as file:
        async for record in joined_records(store, name, limit, start):
            if time.monotonic() > deadline:
                raise DeadlineExceededError(f"while exporting the log ({read:,} decisions read)")
            file.write(json.dumps(record) + "\n")  # the lines GET .../events exports
            read += 1
            stamp = record.get("timestamp")
            outside = isinstance(stamp, int | float) and (
                (since is not None and stamp < since) or (until is not None and stamp >= until)
            )
            if record["reward_status"] in ("accepted", "defaulted") and not outside:
                rewarded += 1
                if "slot_id" in record:
                    slots[record["slot_id"]] += 1
    return rewarded, slots


async def resolve_candidate(
    store: RedisStore, config: PolicyConfig, candidate: str | dict[str, Any], events: int
) -> AnyCandidate:
    """The candidate for ``config``'s log; ``{"policy": name}`` is that policy's current model."""
    if isinstance(candidate, dict) and "policy" in candidate:
        other = await store.get_config(str(candidate["policy"]))
        model = None if other is None else await store.load_model(other)
        if other is None or model is None:
            raise bad_input(f"no policy named {candidate['policy']!r}", "candidates")
        if other.arms != config.arms:
            raise bad_input(
                f"policy {other.name!r} has arms {list(other.arms)}, this log {list(config.arms)}",
                "candidates",
            )
        candidate = {
            **other.policy_from_arrays(model.arrays).to_dict(),
            "label": candidate.get("label", other.name),
        }
    try:
        return candidate_from(
            candidate,
            arm_names=config.arms,
            context_dim=config.context_dim,
            n_states=config.n_states,
            n_events=events,
        )
    except ValueError as error:
        raise bad_input(str(error), "candidates") from None


def run_evaluation(
    log: Path,
    config: PolicyConfig,
    candidates: list[AnyCandidate],
    body: EvaluateRequest,
    min_slot_events: int,
    deadline: float,
) -> Evaluation:
    """The evaluation itself, in a worker thread, stopped at the ``deadline``
    (``time.monotonic()``)."""

    class Deadline(Progress):
        def advance(self, events: int) -> None:
            if time.monotonic() > deadline:
                raise DeadlineExceededError("while evaluating the candidates")

    predictions = body.reward_predictions
    return evaluate_log(
        log,
        candidates,
        body.estimators,
        arm_names=config.arms,
        context_dim=config.context_dim,
        reward_model=body.reward_model,
        structure=body.reward_structure,
        fold_seed=body.fold_seed,
        reward_predictions=None if predictions is None else PerEvent(by_event=predictions),
        baseline_arm=body.baseline_arm,
        since=seconds(body.since),
        until=seconds(body.until),
        slot=body.slot,
        min_slot_events=min_slot_events,
        n_states=config.n_states,
        gamma=body.gamma,
        bootstrap=body.bootstrap,
        seed=body.seed,
        progress=Deadline(),
    )
