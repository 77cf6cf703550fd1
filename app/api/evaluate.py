"""Offline evaluation of candidate policies on a policy's own event log.

The route writes the joined log (what ``GET .../events`` exports) to a temporary JSON-lines file,
at most ``SDM_EVALUATE_MAX_EVENTS`` decisions, and runs :func:`sdm_core.ope.evaluate.evaluate`
on it in a worker thread: the same code and the same file contents as ``sdm evaluate --log`` on
the export, so both give the same numbers. Memory stays flat (the estimators stream the file),
and a run longer than ``SDM_EVALUATE_TIMEOUT_SECONDS`` is stopped with a 503.

A log of multi-slot Personalizer decisions is evaluated as a whole (every slot's decision is an
event) and slot by slot, under ``slots`` (the :data:`MAX_SLOTS` most frequent slots with at
least ``SDM_EVALUATE_MIN_EVENTS`` rewarded decisions); ``slot`` evaluates one slot alone.
"""

from __future__ import annotations

import asyncio
import json
import tempfile
import time
from collections import Counter
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated, Any

from fastapi import APIRouter
from pydantic import BaseModel, ConfigDict, Field

from app.api.deps import SettingsDep, StoreDep
from app.api.events import joined_records
from app.api.problems import problems
from app.auth import AdminKey
from app.errors import ProblemError, bad_input, policy_not_found
from app.policy_config import PolicyConfig
from app.schemas import PolicyName
from app.settings import Settings
from app.store.redis_store import RedisStore
from sdm_core.ope.evaluate import DEFAULT_BANDIT, DEFAULT_SEQUENTIAL, evaluate, reports_document
from sdm_core.ope.logs import LogFormatError, LoggedEvents, read_jsonl
from sdm_core.ope.targets import Candidate, parse_candidate

router = APIRouter(prefix="/v1/policies", tags=["evaluation"])
#: The most slots of a multi-slot log evaluated one by one (each is a pass over the log).
MAX_SLOTS = 20

CandidateConfig = Annotated[
    str | dict[str, Any],
    Field(
        description="A spec (linucb:alpha=0.5, learns from the log), a config object "
        "(algorithm, params, exploration, label, and state for a fixed policy), or "
        '{"policy": "<name>"}: that live policy as it is now.'
    ),
]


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
                    "estimators": ["ips", "snips", "dr", "replay"],
                    "bootstrap": 200,
                }
            ]
        },
    )

    candidates: list[CandidateConfig] = Field(min_length=1, max_length=20)
    estimators: list[str] | None = Field(
        None,
        description="Default: all that apply (ips, snips, dm, dr, replay; sessions: "
        "pdis, wpdis, pddr).",
    )
    bootstrap: int = Field(200, ge=0, le=2000, description="Bootstrap replicates (0: none).")
    seed: int = 0
    gamma: float = Field(1.0, ge=0.0, le=1.0, description="Sessions: the discount factor.")
    max_events: int | None = Field(
        None, ge=1, description="Read at most this many decisions (default: the server's cap)."
    )
    slot: str | None = Field(
        None, description="Multi-slot Personalizer logs: evaluate this slot's decisions only."
    )


class DeadlineExceededError(Exception):
    """The evaluation ran past its time budget."""


@router.post(
    "/{name}/evaluate",
    dependencies=[AdminKey],
    responses=problems(401, 403, 404, 413, 422, 503),
    summary="Estimate how candidate policies would have done on this policy's log",
    description="Runs the offline estimators of sdm_core.ope on the policy's own logged "
    "decisions, as `sdm evaluate` does on the exported log, and returns every candidate's "
    "estimates (value, 95% normal and bootstrap intervals, effective sample size, diagnostics, "
    "warnings), best first.",
)
async def evaluate_policy(
    name: PolicyName, body: EvaluateRequest, store: StoreDep, settings: SettingsDep
) -> dict[str, Any]:
    config = await store.get_config(name)
    if config is None:
        raise policy_not_found(name)
    sequential = config.kind == "qlearning"
    allowed = DEFAULT_SEQUENTIAL if sequential else DEFAULT_BANDIT
    wrong = [name for name in body.estimators or () if name not in allowed]
    if wrong:
        raise bad_input(
            f"estimators {wrong} do not apply to this log; choose from {allowed}", "estimators"
        )
    limit = min(body.max_events or settings.evaluate_max_events, settings.evaluate_max_events)
    with tempfile.TemporaryDirectory(prefix="sdm-evaluate-") as directory:
        log = Path(directory) / "events.jsonl"
        rewarded, by_slot_count = await export_log(store, name, log, limit)
        if body.slot is not None:
            rewarded = by_slot_count[body.slot]
        if rewarded < settings.evaluate_min_events:
            raise ProblemError(
                422,
                "Log too small",
                f"policy {name!r} has {rewarded} decisions with a learned reward in its log; "
                f"an evaluation needs at least {settings.evaluate_min_events}",
                "name",
            )
        candidates = [await resolve_candidate(store, config, c) for c in body.candidates]
        deadline = time.monotonic() + settings.evaluate_timeout_seconds
        by_slot: dict[str, list[Any]] = {}
        slots = [] if body.slot is not None else slots_to_evaluate(by_slot_count, settings)
        try:
            reports = await asyncio.to_thread(
                run_evaluation, log, config, candidates, body, deadline, body.slot
            )
            for slot in slots:
                by_slot[slot] = await asyncio.to_thread(
                    run_evaluation, log, config, candidates, body, deadline, slot
                )
        except DeadlineExceededError:
            raise ProblemError(
                503,
                "Evaluation too long",
                f"the evaluation ran past {settings.evaluate_timeout_seconds} s; evaluate fewer "
                "events (max_events), candidates or bootstrap replicates",
                "max_events",
                headers={"Retry-After": "1"},
            ) from None
        except (LogFormatError, ValueError) as error:
            raise bad_input(str(error), "candidates") from None
    document = reports_document(
        reports, policy=name, events=rewarded, seed=body.seed, bootstrap=body.bootstrap
    )
    if body.slot is not None:
        document["slot"] = body.slot
    if by_slot:
        document["slots"] = {
            slot: reports_document(slot_reports) for slot, slot_reports in by_slot.items()
        }
    return document


async def export_log(
    store: RedisStore, name: str, path: Path, limit: int
) -> tuple[int, Counter[str]]:
    """Write the joined log to ``path``: the number of decisions with a learned reward, and the
    number of them in each slot of multi-slot ranks."""
    rewarded, slots = 0, Counter[str]()
    with path.open("w") as file:
        async for record in joined_records(store, name, limit):
            file.write(json.dumps(record) + "\n")  # the lines GET .../events exports
            if record["reward_status"] in ("accepted", "defaulted"):
                rewarded += 1
                if "slot_id" in record:
                    slots[record["slot_id"]] += 1
    return rewarded, slots


def slots_to_evaluate(counts: Counter[str], settings: Settings) -> list[str]:
    """The slots evaluated one by one: the :data:`MAX_SLOTS` most frequent of those with at
    least ``SDM_EVALUATE_MIN_EVENTS`` rewarded decisions (slot ids come from clients)."""
    frequent = counts.most_common(MAX_SLOTS)
    return [slot for slot, n in frequent if n >= settings.evaluate_min_events]


async def resolve_candidate(
    store: RedisStore, config: PolicyConfig, candidate: str | dict[str, Any]
) -> Candidate:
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
        return parse_candidate(
            candidate,
            arm_names=config.arms,
            context_dim=config.context_dim,
            n_states=config.n_states,
        )
    except ValueError as error:
        raise bad_input(str(error), "candidates") from None


def run_evaluation(
    log: Path,
    config: PolicyConfig,
    candidates: list[Candidate],
    body: EvaluateRequest,
    deadline: float,
    slot: str | None,
) -> list[Any]:
    """The evaluation itself (of one slot's decisions if ``slot``), in a worker thread, stopped
    at the ``deadline`` (``time.monotonic()``)."""

    def check_deadline(_: int) -> None:
        if time.monotonic() > deadline:
            raise DeadlineExceededError

    def source() -> Iterator[LoggedEvents]:
        return read_jsonl(log, arm_names=config.arms, context_dim=config.context_dim, slot=slot)

    return evaluate(
        source,
        candidates,
        body.estimators,
        sequential=config.kind == "qlearning",
        n_states=config.n_states,
        gamma=body.gamma,
        bootstrap=body.bootstrap,
        seed=body.seed,
        progress=check_deadline,
    )
