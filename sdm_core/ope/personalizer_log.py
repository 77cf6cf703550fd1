"""Personalizer decisions in a log, read as decisions among positions.

A decision of the service's ``/personalizer`` routes logs the request itself as its ``context``:
``{"contextFeatures": [...], "actions": [{"id", "features"}, ...]}`` (a multi-slot decision
also its ``slot`` and, beside the context, a ``slot_id``), and names its arm and probabilities by
action id. Actions change from event to event, so the arms of such a log are *positions* in the
list of actions (``"0"``, ``"1"``, ... up to :data:`ACTION_POSITIONS`), each with the context row
``x_{t,k}`` of :func:`sdm_core.features.action_contexts` (the very rows the loop learned from),
and the positions past an event's actions are not eligible.

The features are hashed (River's ``FeatureHasher``), so this module imports
:mod:`sdm_core.features` only when it meets a Personalizer decision.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

#: Positions of a Personalizer log unless the caller says otherwise: Personalizer's 50 actions.
ACTION_POSITIONS = 50


def positions(count: int = ACTION_POSITIONS) -> tuple[str, ...]:
    """The arm names of a log of Personalizer decisions: ``"0"``, ``"1"``, ..."""
    return tuple(str(k) for k in range(count))


def actions_of(record: Mapping[str, Any]) -> list[Mapping[str, Any]] | None:
    """The actions of a Personalizer decision, or ``None`` for any other record."""
    context = record.get("context")
    if isinstance(context, Mapping) and "actions" in context:
        return list(context["actions"])
    return None


def positional(
    record: Mapping[str, Any],
    arm_names: Sequence[str],
    context_dim: int | None,
    arm_columns: Sequence[str] = (),
) -> Mapping[str, Any]:
    """A Personalizer decision as a decision among positions ``arm_names``: the chosen
    position, each position's probability (and value in each of ``arm_columns`` given by
    action id), the positions not eligible, and one context row per position (zeros past the
    event's actions). Other records are returned unchanged."""
    actions = actions_of(record)
    if actions is None:
        return record
    if context_dim is None:
        raise ValueError("Personalizer features are hashed: give context_dim")
    if tuple(arm_names) != positions(len(arm_names)):
        raise ValueError("the arms of a log of Personalizer decisions are positions 0, 1, ...")
    from sdm_core.features import action_contexts  # River, only for logs that need hashing

    ids = [str(action["id"]) for action in actions]
    if len(ids) > len(arm_names):
        raise ValueError(f"{len(ids)} actions, more than the {len(arm_names)} positions")
    context = record["context"]
    x = np.zeros((len(arm_names), context_dim))
    slot = context.get("slot") or {}
    pairs = [
        (action_id, action.get("features")) for action_id, action in zip(ids, actions, strict=True)
    ]
    x[: len(ids)] = action_contexts(
        context.get("contextFeatures"), pairs, context_dim, slot.get("features")
    )
    position = {action_id: str(k) for k, action_id in enumerate(ids)}

    def by_position(values: object) -> object:
        """Values by action id as values by position (0 past the event's actions); a list,
        in the order of the actions, padded with zeros."""
        if isinstance(values, Mapping):
            result: dict[str, Any] = {arm: 0.0 for arm in arm_names}
            result.update({position[str(action_id)]: v for action_id, v in values.items()})
            return result
        if isinstance(values, list | tuple):
            return [*values, *[0.0] * (len(arm_names) - len(values))]
        return values

    excluded = [position[str(action_id)] for action_id in record.get("excluded_arms") or ()]
    return {
        **record,
        **{name: by_position(record[name]) for name in arm_columns if name in record},
        "arm": position[str(record["arm"])],
        "probabilities": by_position(record.get("probabilities")),
        "excluded_arms": excluded + list(arm_names[len(ids) :]),
        "context": x,
    }
