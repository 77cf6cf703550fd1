"""Request and response bodies of the v1 API (with the examples shown in the OpenAPI docs)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    ConfigDict,
    Field,
    Strict,
    StringConstraints,
    WithJsonSchema,
)

from app.policy_config import MAX_REWARD
from sdm_core import policies
from sdm_core.features import MAX_FEATURE_VALUE

#: The most named features of a dict context.
MAX_FEATURES = 1000


def served_algorithm(name: str) -> str:
    if name not in policies.names():
        raise ValueError(f"unknown algorithm {name!r}; choose one of {', '.join(policies.names())}")
    return name


PolicyName = Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$")]
EventId = Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9_.:\-]{1,128}$")]
ArmName = Annotated[str, StringConstraints(min_length=1, max_length=128)]
#: A context coordinate or feature value: bounded, so that LinUCB's ``A += x x^T`` cannot overflow.
Coordinate = Annotated[
    float, Field(ge=-MAX_FEATURE_VALUE, le=MAX_FEATURE_VALUE, allow_inf_nan=False)
]
FeatureName = Annotated[str, StringConstraints(min_length=1, max_length=256)]
FeatureValue = (
    Coordinate | Annotated[bool, Strict()] | Annotated[str, StringConstraints(max_length=1024)]
)
Context = (
    list[Coordinate]
    | list[list[Coordinate]]
    | Annotated[dict[FeatureName, FeatureValue], Field(max_length=MAX_FEATURES)]
)
#: A reward: bounded, so that no sum of rewards overflows; a policy of the Personalizer routes
#: takes rewards in [-1, 1] (see ``PolicyConfig.reward_bound``).
Reward = Annotated[float, Field(ge=-MAX_REWARD, le=MAX_REWARD, allow_inf_nan=False)]
#: An algorithm the service can serve: every online algorithm of the registry (its choices in
#: the OpenAPI document are the registry's names when the app was built).
Algorithm = Annotated[
    str,
    AfterValidator(served_algorithm),
    WithJsonSchema({"type": "string", "enum": policies.names()}),
]
SessionId = Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9_.:\-]{1,128}$")]
StateId = Annotated[int, Strict(), Field(ge=0, description="A state id in [0, n_states).")]


class PolicyCreate(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "name": "home",
                    "algorithm": "linucb",
                    "arms": ["spring-sale", "new-arrivals", "bestsellers"],
                    "context_dim": 16,
                    "params": {"delta": 0.05},
                    "exploration": 0.05,
                    "reward_wait_seconds": 600,
                    "default_reward": 0.0,
                },
                {
                    "name": "shop-session",
                    "algorithm": "qlearning",
                    "arms": ["jackets", "watches", "shoes", "offer"],
                    "n_states": 72,
                    "params": {"gamma": 1.0, "alpha": 0.1},
                    "exploration": 0.1,
                    "reward_wait_seconds": 1800,
                },
            ]
        },
    )

    name: PolicyName
    algorithm: Algorithm
    arms: list[ArmName] = Field(min_length=1)
    context_dim: int | None = Field(None, ge=1, description="Context length (linucb: required).")
    n_states: int | None = Field(
        None, ge=1, description="Number of session states (qlearning: required)."
    )
    params: dict[str, Any] = Field(
        default_factory=dict, description="Hyperparameters of the sdm_core algorithm."
    )
    exploration: float = Field(
        0.05,
        ge=0.0,
        le=1.0,
        description="Uniform mixing rate (qlearning: the epsilon of its epsilon-greedy policy).",
    )
    reward_wait_seconds: float = Field(600.0, gt=0, le=30 * 86_400)
    default_reward: Reward = 0.0


class PolicyOut(BaseModel):
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "name": "home",
                    "algorithm": "linucb",
                    "arms": ["spring-sale", "new-arrivals", "bestsellers"],
                    "context_dim": 16,
                    "params": {"delta": 0.05},
                    "exploration": 0.05,
                    "reward_wait_seconds": 600.0,
                    "default_reward": 0.0,
                    "created_at": 1765700000.0,
                    "model_version": 42,
                }
            ]
        }
    )

    name: str
    algorithm: str
    arms: list[str]
    context_dim: int | None
    n_states: int | None = None
    params: dict[str, Any]
    exploration: float
    reward_wait_seconds: float
    default_reward: float
    created_at: float
    model_version: int


class DecideRequest(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {"context": {"age": 31, "country": "fr", "device": "mobile"}},
                {"context": [1.0, 0.2, 0.0], "event_id": "visit-8812", "excluded_arms": ["b"]},
                {"session_id": "visit-8812", "state": 17},
            ]
        },
    )

    context: Context | None = Field(
        None,
        description="A vector of the policy's context_dim, one such vector per arm (linucb), "
        "or a flat dict of named features, hashed into context_dim coordinates.",
    )
    event_id: EventId | None = Field(
        None, description="Your id for this decision; generated if absent."
    )
    excluded_arms: list[ArmName] = Field(default_factory=list)
    session_id: SessionId | None = Field(
        None, description="qlearning: the session this step belongs to (a new id starts one)."
    )
    state: StateId | None = Field(None, description="qlearning: the session's current state.")


class DecideResponse(BaseModel):
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "event_id": "visit-8812",
                    "arm": "a",
                    "propensity": 0.97,
                    "probabilities": {"a": 0.97, "b": 0.0, "c": 0.03},
                    "model_version": 12,
                }
            ]
        }
    )

    event_id: str
    arm: str
    propensity: float
    probabilities: dict[str, float]
    model_version: int
    session_id: str | None = Field(None, description="qlearning: the session of this step.")
    step: int | None = Field(None, description="qlearning: the step's index in its session.")


class RewardRequest(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {"event_id": "visit-8812", "reward": 12.5},
                {"event_id": "step-3", "reward": 0.0, "next_state": 21},
                {"event_id": "step-4", "reward": 35.0, "done": True},
            ]
        },
    )

    event_id: EventId
    reward: Reward
    next_state: StateId | None = Field(
        None, description="qlearning: the state the step led to (the session goes on)."
    )
    done: Annotated[bool, Strict()] = Field(
        False, description="qlearning: the step ended the session."
    )


class RewardResponse(BaseModel):
    model_config = ConfigDict(
        json_schema_extra={"examples": [{"event_id": "visit-8812", "status": "accepted"}]}
    )

    event_id: str
    status: Literal["accepted", "duplicate", "late"] = Field(
        description="accepted: learned; duplicate: this event already had a reward (not learned "
        "again); late: after the reward wait (logged, not learned)."
    )


class ArmStats(BaseModel):
    n: float = Field(description="Rewards learned for this arm (accepted and default).")
    reward_sum: float
    decisions: int


class RewardCounts(BaseModel):
    accepted: int = 0
    duplicate: int = 0
    late: int = 0
    unknown: int = 0
    defaulted: int = 0
    inactive: int = Field(0, description="Rewards for deferred decisions not activated.")


class StateStats(BaseModel):
    greedy: str = Field(description="argmax_a Q(s, a), the arm the greedy policy shows.")
    q: dict[str, float] = Field(description="Q(s, a) per arm.")
    visits: dict[str, float] = Field(description="Q-learning updates of (s, a) per arm.")


class SessionCounts(BaseModel):
    started: int = 0
    done: int = 0
    abandoned: int = 0


class StatsResponse(BaseModel):
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "decisions": 1000,
                    "pending": 12,
                    "model_version": 988,
                    "arms": {
                        "a": {"n": 600, "reward_sum": 71.0, "decisions": 604},
                        "b": {"n": 388, "reward_sum": 20.5, "decisions": 396},
                    },
                    "rewards": {
                        "accepted": 900,
                        "duplicate": 3,
                        "late": 1,
                        "unknown": 2,
                        "defaulted": 88,
                    },
                }
            ]
        }
    )

    decisions: int
    pending: int
    model_version: int
    arms: dict[str, ArmStats]
    rewards: RewardCounts
    sessions: SessionCounts | None = Field(None, description="qlearning only.")
    states: dict[str, StateStats] | None = Field(
        None, description="qlearning only: every state learned in so far, by state id."
    )


class SessionOut(BaseModel):
    model_config = ConfigDict(
        populate_by_name=True,
        json_schema_extra={
            "examples": [
                {
                    "session_id": "visit-8812",
                    "status": "open",
                    "steps": 3,
                    "return": 0.0,
                    "awaiting_event_id": None,
                    "expected_state": 21,
                }
            ]
        },
    )

    session_id: str
    status: Literal["open", "done", "abandoned"]
    steps: int = Field(description="Decisions made in the session.")
    return_: float = Field(alias="return", description="The rewards learned so far, summed.")
    awaiting_event_id: str | None = Field(description="The step whose reward is awaited.")
    expected_state: int | None = Field(description="The state the next decision must start from.")
