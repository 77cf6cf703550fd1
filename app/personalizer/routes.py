"""The Personalizer REST API, in both published forms, on the loop of ``loop.py``:

- v1.0: ``/personalizer/v1.0/rank``, ``/personalizer/v1.0/events/{eventId}/reward``, ...
- 2022-09-01-preview: ``/personalizer/rank?api-version=2022-09-01-preview``, ..., which adds
  multi-slot rank, reward and activate under ``/personalizer/multislot/``.

Status codes are the reference's: 201 for a rank, 204 for a reward or an activation, 200 for
the configurations. As in Personalizer, a well-formed reward or activation is answered 204
whatever became of it (a reward for an unknown event was never rejected there); the outcome is
in the ``X-Sdm-Status`` header (accepted, duplicate, late, inactive, unknown; activated,
active, late, unknown) and in the policy's statistics.
"""

from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Depends, Path, Query, Request, Response

from app.auth import AdminKey, ClientKey
from app.personalizer.loop import PersonalizerLoop, invalid
from app.personalizer.schemas import (
    MultiSlotRankRequest,
    MultiSlotRankResponse,
    MultiSlotRewardRequest,
    PolicyContract,
    RankRequest,
    RankResponse,
    RewardRequest,
    ServiceConfiguration,
    SlotResponse,
)

API_VERSION = "2022-09-01-preview"
EventIdPath = Annotated[str, Path(alias="eventId", min_length=1, max_length=256)]
ERRORS: dict[int | str, dict[str, Any]] = {
    "default": {
        "description": 'Personalizer\'s error body: {"error": {"code", "message", "target"}}',
    }
}


async def get_loop(request: Request) -> PersonalizerLoop:
    loop: PersonalizerLoop = request.app.state.personalizer
    return loop


LoopDep = Annotated[PersonalizerLoop, Depends(get_loop)]


async def check_api_version(api_version: Annotated[str, Query(alias="api-version")]) -> None:
    if api_version != API_VERSION:
        raise invalid(
            "BadRequest",
            f"api-version {api_version!r} is not served; use {API_VERSION}, or the v1.0 routes "
            "under /personalizer/v1.0",
            "api-version",
        )


#: What a reward, an activation or a reset answers: 204 and no body.
NO_CONTENT: dict[str, Any] = {"status_code": 204, "response_class": Response}


def outcome(status: str) -> Response:
    return Response(status_code=204, headers={"X-Sdm-Status": status})


def add_single_slot_routes(router: APIRouter) -> None:
    """Rank, Reward, Activate and the configurations: the same in both forms."""

    @router.post(
        "/rank",
        status_code=201,
        dependencies=[ClientKey],
        response_model=RankResponse,
        summary="Rank actions",
        description="The action to show (rewardActionId) and every action's probability. "
        "Excluded actions are ranked last with probability 0; the same eventId answers the "
        "same ranking.",
    )
    async def rank(body: RankRequest, loop: LoopDep) -> RankResponse:
        event_id, ranking, chosen = await loop.rank(
            body.context_features,
            body.actions,
            body.excluded_actions or (),
            body.event_id,
            body.defer_activation,
        )
        return RankResponse(ranking=ranking, event_id=event_id, reward_action_id=chosen)

    @router.post(
        "/events/{eventId}/reward",
        dependencies=[ClientKey],
        **NO_CONTENT,
        summary="Report the reward of a ranked event",
    )
    async def reward(event_id: EventIdPath, body: RewardRequest, loop: LoopDep) -> Response:
        return outcome(await loop.reward(event_id, body.value))

    @router.post(
        "/events/{eventId}/activate",
        dependencies=[ClientKey],
        **NO_CONTENT,
        summary="Activate an event ranked with deferActivation",
    )
    async def activate(event_id: EventIdPath, loop: LoopDep) -> Response:
        return outcome(await loop.activate(event_id))

    @router.get(
        "/configurations/service",
        dependencies=[ClientKey],
        response_model=ServiceConfiguration,
        response_model_exclude_none=True,
        summary="Read the loop's settings",
    )
    async def read_configuration(loop: LoopDep) -> ServiceConfiguration:
        return await loop.configuration()

    @router.put(
        "/configurations/service",
        dependencies=[AdminKey],
        response_model=ServiceConfiguration,
        response_model_exclude_none=True,
        summary="Change the loop's settings",
        description="rewardWaitTime, rewardAggregation (earliest or sum) and "
        "explorationPercentage take effect for new events, and defaultReward for every wait "
        "that ends after the change, in every process within SDM_MODEL_REFRESH_SECONDS; the "
        "other fields are kept and returned.",
    )
    async def update_configuration(
        body: ServiceConfiguration, loop: LoopDep
    ) -> ServiceConfiguration:
        return await loop.configure(body)

    @router.get(
        "/configurations/policy",
        dependencies=[ClientKey],
        response_model=PolicyContract,
        summary="Read the learning settings",
    )
    async def read_policy(loop: LoopDep) -> PolicyContract:
        return await loop.contract()

    @router.put(
        "/configurations/policy",
        dependencies=[AdminKey],
        response_model=PolicyContract,
        summary="Change the learning settings (not served)",
    )
    async def update_policy(body: PolicyContract) -> PolicyContract:
        raise invalid(
            "InvalidPolicyConfiguration",
            "sdm does not run Vowpal Wabbit arguments: the loop learns with LinUCB (see GET "
            "configurations/policy); compare other learners offline with POST "
            "/v1/policies/{name}/evaluate",
            "arguments",
        )

    @router.delete(
        "/configurations/policy",
        dependencies=[AdminKey],
        response_model=PolicyContract,
        summary="Reset the learning settings to the default",
    )
    async def reset_policy(loop: LoopDep) -> PolicyContract:
        return await loop.contract()  # the learning settings never change from the default

    @router.delete(
        "/model",
        dependencies=[AdminKey],
        **NO_CONTENT,
        summary="Reset the learned model",
    )
    async def reset_model(loop: LoopDep) -> Response:
        await loop.reset_model()
        return Response(status_code=204)


def add_multislot_routes(router: APIRouter) -> None:
    @router.post(
        "/multislot/rank",
        status_code=201,
        dependencies=[ClientKey],
        response_model=MultiSlotRankResponse,
        response_model_exclude_none=True,
        summary="Rank actions for several slots",
        description="Slots are filled in order; an action goes to one slot at most.",
    )
    async def rank_slots(body: MultiSlotRankRequest, loop: LoopDep) -> MultiSlotRankResponse:
        event_id, chosen = await loop.rank_slots(
            body.context_features, body.actions, body.slots, body.event_id, body.defer_activation
        )
        slots = [SlotResponse(id=slot, reward_action_id=action) for slot, action in chosen]
        return MultiSlotRankResponse(slots=slots, event_id=event_id)

    @router.post(
        "/multislot/events/{eventId}/reward",
        dependencies=[ClientKey],
        **NO_CONTENT,
        summary="Report the rewards of some slots of a ranked event",
    )
    async def reward_slots(
        event_id: EventIdPath, body: MultiSlotRewardRequest, loop: LoopDep
    ) -> Response:
        statuses = await loop.reward_slots(
            event_id, [(reward.slot_id, reward.value) for reward in body.reward]
        )
        return outcome(",".join(statuses))

    @router.post(
        "/multislot/events/{eventId}/activate",
        dependencies=[ClientKey],
        **NO_CONTENT,
        summary="Activate every slot of an event ranked with deferActivation",
    )
    async def activate_slots(event_id: EventIdPath, loop: LoopDep) -> Response:
        return outcome(",".join(await loop.activate_slots(event_id)))


v1 = APIRouter(prefix="/personalizer/v1.0", tags=["personalizer v1.0"], responses=ERRORS)
add_single_slot_routes(v1)
preview = APIRouter(
    prefix="/personalizer",
    tags=[f"personalizer {API_VERSION}"],
    dependencies=[Depends(check_api_version)],
    responses=ERRORS,
)
add_single_slot_routes(preview)
add_multislot_routes(preview)
routers = (v1, preview)
