"""Request and response bodies of the v1 API (with the examples shown in the OpenAPI docs)."""

from __future__ import annotations

from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, FiniteFloat, StringConstraints

PolicyName = Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9][A-Za-z0-9_.\-]{0,63}$")]
EventId = Annotated[str, StringConstraints(pattern=r"^[A-Za-z0-9_.:\-]{1,128}$")]
ArmName = Annotated[str, StringConstraints(min_length=1, max_length=128)]
FeatureValue = FiniteFloat | int | bool | str
Context = list[FiniteFloat] | list[list[FiniteFloat]] | dict[str, FeatureValue]
Algorithm = Literal["etc", "ucb", "linucb", "epsilon_greedy", "thompson"]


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
                }
            ]
        },
    )

    name: PolicyName
    algorithm: Algorithm
    arms: list[ArmName] = Field(min_length=1)
    context_dim: int | None = Field(None, ge=1, description="Context length (linucb: required).")
    params: dict[str, Any] = Field(
        default_factory=dict, description="Hyperparameters of the sdm_core algorithm."
    )
    exploration: float = Field(0.05, ge=0.0, le=1.0, description="Uniform mixing rate.")
    reward_wait_seconds: float = Field(600.0, gt=0, le=30 * 86_400)
    default_reward: FiniteFloat = 0.0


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


class RewardRequest(BaseModel):
    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={"examples": [{"event_id": "visit-8812", "reward": 12.5}]},
    )

    event_id: EventId
    reward: FiniteFloat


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
