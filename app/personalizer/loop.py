"""The Personalizer loop: Rank, Reward and Activate on one ordinary sdm policy.

A Personalizer resource is one learning loop. Here it is the policy named
``SDM_PERSONALIZER_POLICY`` (``personalizer``), created from :data:`DEFAULT_CONFIGURATION` by the
first call that needs it, so a fresh service answers Rank at once. Its events, statistics, log
and offline evaluation are those of any policy (``/v1/policies/personalizer/...``).

- **The learner** is LinUCB with one shared model over per-action contexts (notes §2.2.1,
  Algorithm 3, with Li et al.'s ``x_{t,k}`` holding action features):
  :func:`sdm_core.features.action_contexts` crosses the context features with each action's
  (strings one-hot), so what is learned about a feature carries over to every action that has
  it, including actions never seen before. ``explorationPercentage`` is the uniform exploration
  mixed into every decision, so each ranking's probabilities are exact propensities.
- **The policy's arms are positions** in the request's list of actions (``SDM_PERSONALIZER_
  MAX_ACTIONS`` of them, 50 as Personalizer allows): action ids change from request to request,
  and the shared model needs only their features. The log names the chosen action by its id.
- **Rewards** join by event id with the policy's reward wait, default reward and aggregation:
  ``earliest`` learns the first reward at once and ignores later ones; ``sum`` adds up every
  reward within the wait and learns the sum at the deadline. A decision without a reward by
  then learns ``defaultReward``.
- **Deferred activation**: a decision ranked with ``deferActivation`` awaits nothing and ignores
  rewards until Activate starts its reward wait; never activated, it is never learned.
- **Multi-slot**: the slots are filled in order, each with its own event (``<eventId>/<slotId>``),
  from the actions no earlier slot took and the slot does not exclude; the slot's features are
  crossed with the actions', so positions can favour kinds of action. Offline evaluation sees
  each slot's decision as an event of its own.
"""

from __future__ import annotations

import dataclasses
import time
import uuid
from collections.abc import Sequence
from datetime import UTC, datetime, timedelta
from typing import Any

import numpy as np
from pydantic import TypeAdapter, ValidationError

from app.engine import CachedPolicy, DecisionEngine, EventDraw
from app.errors import ProblemError
from app.personalizer.schemas import (
    PolicyContract,
    RankableAction,
    RankedAction,
    ServiceConfiguration,
    SlotRequest,
)
from app.policy_config import PolicyConfig
from app.settings import Settings
from app.store.redis_store import ActivateStatus, PolicyNotFoundError
from sdm_core.features import action_contexts

#: A fresh loop's settings: Personalizer's defaults (10 minutes' wait, default reward 0, 20%
#: exploration, the first reward counts).
DEFAULT_CONFIGURATION = ServiceConfiguration.model_validate(
    {
        "rewardWaitTime": "PT10M",
        "defaultReward": 0.0,
        "rewardAggregation": "earliest",
        "explorationPercentage": 0.2,
        "modelExportFrequency": "PT1M",
        "logRetentionDays": 90,
        "learningMode": "Online",
    }
)
#: "Reward wait time should be between 5 seconds and 2 days" (2022-09-01-preview reference).
REWARD_WAIT_SECONDS = (5.0, 172_800.0)
SLOT_SEPARATOR = "/"
DURATION = TypeAdapter(timedelta)


def invalid(code: str, message: str, target: str | None = None) -> ProblemError:
    """A 400 with one of Personalizer's error codes (``InvalidRankRequest``, ...)."""
    return ProblemError(400, code, message, target, extra={"code": code})


def seconds_of(duration: str, field: str) -> float:
    """An ISO 8601 duration (``PT10M``) or a .NET TimeSpan (``00:10:00``) in seconds."""
    try:
        return DURATION.validate_python(duration).total_seconds()
    except ValidationError:
        raise invalid(
            "InvalidServiceConfiguration",
            f"{field} must be an ISO 8601 duration such as PT10M, got {duration!r}",
            field,
        ) from None


def loop_settings(service: ServiceConfiguration) -> dict[str, Any]:
    """The policy settings of the loop settings ``service``, checked as Personalizer does."""
    wait = seconds_of(service.reward_wait_time, "rewardWaitTime")
    if not REWARD_WAIT_SECONDS[0] <= wait <= REWARD_WAIT_SECONDS[1]:
        raise invalid(
            "InvalidRewardWaitTime",
            "rewardWaitTime should be between 5 seconds and 2 days",
            "rewardWaitTime",
        )
    seconds_of(service.model_export_frequency, "modelExportFrequency")
    if service.learning_mode not in (None, "Online"):
        raise invalid(
            "InvalidServiceConfiguration",
            f"learningMode {service.learning_mode} is not served: sdm learns Online (compare "
            "policies offline with POST /v1/policies/{name}/evaluate instead)",
            "learningMode",
        )
    stored = service.model_copy(
        update={"last_configuration_edit_date": datetime.now(UTC), "learning_mode": "Online"}
    )
    return {
        "exploration": service.exploration_percentage,
        "reward_wait_seconds": wait,
        "default_reward": service.default_reward,
        "reward_aggregation": service.reward_aggregation,
        "personalizer": stored.model_dump(mode="json", by_alias=True, exclude_none=True),
    }


def loop_config(settings: Settings, service: ServiceConfiguration) -> PolicyConfig:
    """A new loop's policy: LinUCB with a shared model over the actions' positions."""
    return PolicyConfig(
        name=settings.personalizer_policy,
        algorithm="linucb",
        arms=tuple(str(k) for k in range(settings.personalizer_max_actions)),
        context_dim=settings.personalizer_context_dim,
        params={"shared_model": True},
        created_at=time.time(),
        **loop_settings(service),
    )


def service_configuration(config: PolicyConfig) -> ServiceConfiguration:
    return ServiceConfiguration.model_validate(config.personalizer)


def policy_contract(config: PolicyConfig) -> PolicyContract:
    """The learning settings, in sdm's policy spec form."""
    params = ",".join(f"{key}={value}" for key, value in sorted(config.params.items()))
    arguments = (
        f"{config.algorithm}:{params},context_dim={config.context_dim},"
        f"exploration={config.exploration}"
    )
    return PolicyContract(name=config.name, arguments=arguments)


class PersonalizerLoop:
    """Rank, Reward and Activate of one loop, on the service's decision engine."""

    def __init__(self, engine: DecisionEngine, settings: Settings) -> None:
        self.engine, self.store, self.settings = engine, engine.store, settings
        self.name = settings.personalizer_policy

    async def policy(self) -> CachedPolicy:
        """The loop's policy, created with the default settings if there is none yet."""
        try:
            cached = await self.engine.cached_policy(self.name)
        except PolicyNotFoundError:
            await self.store.create_policy(loop_config(self.settings, DEFAULT_CONFIGURATION))
            cached = await self.engine.cached_policy(self.name)  # ours, or a racing process's
        if cached.config.personalizer is None:  # a v1 policy took the name before it was reserved
            raise ProblemError(
                409,
                "Policy name taken",
                f"the policy {self.name!r} was created by POST /v1/policies, not by these "
                "routes; delete it, or point SDM_PERSONALIZER_POLICY at another name",
            )
        return cached

    # -- configuration ---------------------------------------------------------------------

    async def configuration(self) -> ServiceConfiguration:
        return service_configuration((await self.policy()).config)

    async def configure(self, service: ServiceConfiguration) -> ServiceConfiguration:
        """New settings for the loop; decisions already made keep the wait they started."""
        current = (await self.policy()).config  # its model's shape stays what it was
        config = dataclasses.replace(current, **loop_settings(service))
        await self.store.update_config(config)
        self.engine.forget(self.name)
        return service_configuration(config)

    async def contract(self) -> PolicyContract:
        return policy_contract((await self.policy()).config)

    async def reset_model(self) -> None:
        """Forget what was learned (Personalizer's Model Reset): a new epoch of the policy."""
        await self.store.reset_policy((await self.policy()).config)
        self.engine.forget(self.name)

    # -- rank ------------------------------------------------------------------------------

    async def rank(
        self,
        context: list[dict[str, Any]] | None,
        actions: Sequence[RankableAction],
        excluded: Sequence[str],
        event_id: str | None,
        deferred: bool,
    ) -> tuple[str, list[RankedAction], str]:
        """Rank ``actions``: the event id, the ranking, and the action to show."""
        cached = await self.policy()
        check_actions(actions, cached.config)
        x = contexts(cached.config, context, actions)
        event_id = event_id or uuid.uuid4().hex
        record = await self.decide(cached, event_id, context, actions, x, set(excluded), deferred)
        ranking = [RankedAction.model_validate(item) for item in record["ranking"]]
        return event_id, ranking, record["arm"]

    async def rank_slots(
        self,
        context: list[dict[str, Any]] | None,
        actions: Sequence[RankableAction],
        slots: Sequence[SlotRequest],
        event_id: str | None,
        deferred: bool,
    ) -> tuple[str, list[tuple[str, str | None]]]:
        """Fill ``slots`` in order: the event id and each slot's action (``None`` when every
        action is taken or excluded). Every slot's input is checked before anything is
        written; the same eventId again answers the slots already recorded as they were."""
        cached = await self.policy()
        check_actions(actions, cached.config)
        check_slots(slots, actions)
        rows = [contexts(cached.config, context, actions, slot) for slot in slots]
        event_id = event_id or uuid.uuid4().hex
        await self.store.remember_slots(
            cached.config, cached.epoch, event_id, [slot.id for slot in slots]
        )
        taken: set[str] = set()
        chosen: list[tuple[str, str | None]] = []
        for slot, x in zip(slots, rows, strict=True):
            excluded = taken | set(slot.excluded_actions or ())
            if all(action.id in excluded for action in actions):
                chosen.append((slot.id, None))
                continue
            record = await self.decide(
                cached,
                slot_event(event_id, slot.id),
                context,
                actions,
                x,
                excluded,
                deferred,
                slot=slot,
                multislot_event_id=event_id,
            )
            taken.add(record["arm"])
            chosen.append((slot.id, record["arm"]))
        return event_id, chosen

    async def decide(
        self,
        cached: CachedPolicy,
        event_id: str,
        context: list[dict[str, Any]] | None,
        actions: Sequence[RankableAction],
        x: np.ndarray,
        excluded: set[str],
        deferred: bool,
        slot: SlotRequest | None = None,
        multislot_event_id: str | None = None,
    ) -> dict[str, Any]:
        """One decision among ``actions`` (their rows ``x``), recorded; the stored one if
        ``event_id`` was ranked before."""
        config, policy = cached.config, cached.policy
        ids = [action.id for action in actions]
        m = len(ids)
        eligible = np.zeros(config.n_arms, dtype=bool)
        eligible[:m] = [action_id not in excluded for action_id in ids]
        if not eligible.any():
            raise invalid(
                "InvalidRankRequest", "every action is excluded; leave one", "excludedActions"
            )
        decision = policy.select(x, EventDraw(event_id), eligible)
        p, scores = decision.probabilities, policy.scores(x)
        # The chosen action first, then by probability and score; excluded ones last (p = 0).
        order = sorted(
            range(m), key=lambda k: (k != decision.arm, not eligible[k], -p[k], -scores[k])
        )
        context_record: dict[str, Any] = {
            "contextFeatures": context,
            "actions": [action.model_dump() for action in actions],
        }
        if slot is not None:
            context_record["slot"] = {"id": slot.id, "features": slot.features}
        record = {
            "event_id": event_id,
            "timestamp": time.time(),
            "arm": ids[decision.arm],
            "propensity": decision.propensity,
            "probabilities": {ids[k]: float(p[k]) for k in range(m)},
            "model_version": cached.version,
            "context": context_record,
            "excluded_arms": [action_id for action_id in ids if action_id in excluded],
            "ranking": [{"id": ids[k], "probability": float(p[k])} for k in order],
            "deferred": deferred,
            "baseline": baseline_of(ids, excluded, slot),
        }
        if slot is not None:
            record.update(slot_id=slot.id, multislot_event_id=multislot_event_id)
        recorded = await self.engine.record(config, decision.arm, x[decision.arm], record, deferred)
        if "ranking" not in recorded:  # the stored decision of a v1 decide
            raise invalid(
                "InvalidRankRequest",
                f"eventId {event_id!r} was decided by POST /v1/policies/{config.name}/decide, "
                "not ranked; use another eventId",
                "eventId",
            )
        return recorded

    # -- rewards and activation -------------------------------------------------------------

    async def reward(self, event_id: str, value: float) -> str:
        """Join ``value`` to its event: accepted, duplicate, late, inactive (deferred and not
        activated: ignored) or unknown. Personalizer answers every well-formed reward alike,
        so the route does too, telling the outcome in a header."""
        await self.policy()  # a reward may be the first call of a fresh service
        return await self.engine.reward(self.name, event_id, value)

    async def reward_slots(self, event_id: str, rewards: Sequence[tuple[str, float]]) -> list[str]:
        return [await self.reward(slot_event(event_id, slot), value) for slot, value in rewards]

    async def activate(self, event_id: str) -> ActivateStatus:
        await self.policy()  # an activation may be the first call of a fresh service
        return await self.store.activate(self.name, event_id)

    async def activate_slots(self, event_id: str) -> list[ActivateStatus]:
        cached = await self.policy()
        slots = await self.store.remembered_slots(self.name, cached.epoch, event_id)
        if slots is None:
            return ["unknown"]
        return [await self.store.activate(self.name, slot_event(event_id, s)) for s in slots]


def contexts(
    config: PolicyConfig,
    context: list[dict[str, Any]] | None,
    actions: Sequence[RankableAction],
    slot: SlotRequest | None = None,
) -> np.ndarray:
    """The rows ``x_{t,k}`` of the actions, one per position (zeros past the actions), or a
    400 for features the model cannot learn from."""
    assert config.context_dim is not None
    x = np.zeros((config.n_arms, config.context_dim))
    pairs = [(action.id, action.features) for action in actions]
    try:
        x[: len(actions)] = action_contexts(
            context, pairs, config.context_dim, None if slot is None else slot.features
        )
    except ValueError as error:
        raise invalid("InvalidRankRequest", str(error), "contextFeatures") from None
    return x


def slot_event(event_id: str, slot_id: str) -> str:
    """The event id of one slot's decision in a multi-slot rank."""
    return f"{event_id}{SLOT_SEPARATOR}{slot_id}"


def baseline_of(ids: list[str], excluded: set[str], slot: SlotRequest | None) -> str | None:
    """The action the application would show without Personalizer: the slot's baselineAction,
    or the first action not excluded (as Personalizer's offline evaluations take it)."""
    if slot is not None:
        return slot.baseline_action
    return next((action_id for action_id in ids if action_id not in excluded), None)


def check_actions(actions: Sequence[RankableAction], config: PolicyConfig) -> None:
    if len(actions) > config.n_arms:
        raise invalid(
            "InvalidRankRequest",
            f"{len(actions)} actions; a rank takes at most {config.n_arms}",
            "actions",
        )
    ids = [action.id for action in actions]
    repeated = sorted({action_id for action_id in ids if ids.count(action_id) > 1})
    if repeated:
        raise invalid("InvalidRankRequest", f"action ids must be unique: {repeated}", "actions")


def check_slots(slots: Sequence[SlotRequest], actions: Sequence[RankableAction]) -> None:
    """Personalizer's rules: unique slot ids, and each slot a unique baselineAction among the
    actions that it does not exclude."""
    ids = {action.id for action in actions}
    slot_ids = [slot.id for slot in slots]
    if len(set(slot_ids)) != len(slot_ids):
        raise invalid("InvalidRankRequest", "slot ids must be unique", "slots")
    baselines = [slot.baseline_action for slot in slots]
    if len(set(baselines)) != len(baselines):
        raise invalid("InvalidRankRequest", "each slot needs its own baselineAction", "slots")
    for slot in slots:
        if slot.baseline_action not in ids:
            raise invalid(
                "InvalidRankRequest",
                f"slot {slot.id!r}: baselineAction {slot.baseline_action!r} is not an action",
                "slots",
            )
        if slot.baseline_action in (slot.excluded_actions or ()):
            raise invalid(
                "InvalidRankRequest",
                f"slot {slot.id!r}: baselineAction must not be excluded",
                "slots",
            )
