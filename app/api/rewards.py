"""Rewards: what a decision earned."""

from __future__ import annotations

from fastapi import APIRouter

from app.api.deps import EngineDep
from app.api.problems import problems
from app.auth import ClientKey
from app.engine import event_not_found
from app.schemas import PolicyName, RewardRequest, RewardResponse

router = APIRouter(prefix="/v1/policies", tags=["rewards"])


@router.post(
    "/{name}/rewards",
    dependencies=[ClientKey],
    responses=problems(401, 404, 409, 413, 422, 503),
    summary="Report a decision's reward",
    description="The first reward within the reward wait is learned (accepted); another reward "
    "for the same event is not learned again (duplicate); one after the wait is logged but not "
    "learned (late). Unknown or expired event ids get 404 and change nothing. A qlearning "
    "step's reward also says where the step led: next_state, or done: true; the same reward "
    "again is a duplicate, a different one for a step already rewarded gets 409.",
)
async def reward(name: PolicyName, body: RewardRequest, engine: EngineDep) -> RewardResponse:
    status = await engine.reward(name, body.event_id, body.reward, body.next_state, body.done)
    if status == "unknown":
        raise event_not_found(name, body.event_id)
    return RewardResponse(event_id=body.event_id, status=status)
