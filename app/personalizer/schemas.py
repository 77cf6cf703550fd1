"""Request and response bodies of Microsoft's Personalizer REST API (v1.0 and
2022-09-01-preview), field for field as its public reference (the ``Personalizer.json`` swagger
of ``Azure/azure-rest-api-specs``) defines them: camelCase names, the same required fields and
limits. Unknown fields are ignored, as the service did.
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

from pydantic import BaseModel, ConfigDict, Field, StringConstraints

Id = Annotated[str, StringConstraints(min_length=1, max_length=256)]
#: The most slots of a multi-slot rank or reward: each slot is a decision and a status header.
MAX_SLOTS = 50
#: Event and slot ids go in URL paths and name a slot's event ``<eventId>/<slotId>``: no "/".
PathId = Annotated[str, StringConstraints(min_length=1, max_length=256, pattern=r"^[^/]+$")]
#: Personalizer's feature lists: JSON objects, nested objects being namespaces.
Features = list[dict[str, Any]]
#: Rewards and the default reward: "must be between -1 and 1".
RewardValue = Annotated[float, Field(ge=-1.0, le=1.0, allow_inf_nan=False)]


class Body(BaseModel):
    model_config = ConfigDict(extra="ignore", populate_by_name=True)


class RankableAction(Body):
    id: Id
    features: Features


class RankRequest(Body):
    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "contextFeatures": [{"timeOfDay": "Morning"}],
                    "actions": [
                        {"id": "NewsArticle", "features": [{"type": "News"}]},
                        {"id": "SportsArticle", "features": [{"type": "Sports"}]},
                        {"id": "EntertainmentArticle", "features": [{"type": "Entertainment"}]},
                    ],
                    "excludedActions": ["SportsArticle"],
                    "eventId": "75269AD0-BFEE-4598-8196-C57383D38E10",
                    "deferActivation": False,
                }
            ]
        }
    )

    context_features: Features | None = Field(None, alias="contextFeatures")
    actions: list[RankableAction] = Field(min_length=1)
    excluded_actions: list[str] | None = Field(None, alias="excludedActions")
    event_id: PathId | None = Field(None, alias="eventId")
    defer_activation: bool = Field(False, alias="deferActivation")


class RankedAction(Body):
    id: str
    probability: float


class RankResponse(Body):
    ranking: list[RankedAction]
    event_id: str = Field(serialization_alias="eventId")
    reward_action_id: str = Field(serialization_alias="rewardActionId")


class RewardRequest(Body):
    value: RewardValue


class SlotRequest(Body):
    id: PathId
    features: Features | None = None
    excluded_actions: list[str] | None = Field(None, alias="excludedActions")
    baseline_action: Id = Field(alias="baselineAction")


class MultiSlotRankRequest(Body):
    context_features: Features | None = Field(None, alias="contextFeatures")
    actions: list[RankableAction] = Field(min_length=1)
    slots: list[SlotRequest] = Field(min_length=1, max_length=MAX_SLOTS)
    event_id: PathId | None = Field(None, alias="eventId")
    defer_activation: bool = Field(False, alias="deferActivation")


class SlotResponse(Body):
    id: str
    reward_action_id: str | None = Field(None, serialization_alias="rewardActionId")


class MultiSlotRankResponse(Body):
    slots: list[SlotResponse]
    event_id: str = Field(serialization_alias="eventId")


class SlotReward(Body):
    slot_id: PathId = Field(alias="slotId")
    value: RewardValue


class MultiSlotRewardRequest(Body):
    reward: list[SlotReward] = Field(min_length=1, max_length=MAX_SLOTS)


class ServiceConfiguration(Body):
    """The loop's settings. sdm acts on the first four (see app/personalizer/loop.py); the others
    are kept and returned as given."""

    reward_wait_time: str = Field(alias="rewardWaitTime", examples=["PT10M"])
    default_reward: RewardValue = Field(alias="defaultReward")
    reward_aggregation: Literal["earliest", "sum"] = Field(alias="rewardAggregation")
    exploration_percentage: float = Field(alias="explorationPercentage", ge=0.0, le=1.0)
    model_export_frequency: str = Field(alias="modelExportFrequency", examples=["PT5M"])
    log_retention_days: int = Field(alias="logRetentionDays", ge=-1)
    log_mirror_enabled: bool | None = Field(None, alias="logMirrorEnabled")
    log_mirror_sas_uri: str | None = Field(None, alias="logMirrorSasUri")
    learning_mode: Literal["Online", "Apprentice", "LoggingOnly"] | None = Field(
        None, alias="learningMode"
    )
    model_retrain_days: int | None = Field(None, alias="modelRetrainDays", ge=0)
    is_auto_optimization_enabled: bool | None = Field(None, alias="isAutoOptimizationEnabled")
    auto_optimization_frequency: str | None = Field(None, alias="autoOptimizationFrequency")
    auto_optimization_start_date: datetime | None = Field(None, alias="autoOptimizationStartDate")
    last_configuration_edit_date: datetime | None = Field(None, alias="lastConfigurationEditDate")


class PolicyContract(Body):
    name: Annotated[str, StringConstraints(max_length=256)]
    arguments: Annotated[str, StringConstraints(max_length=1024)]
