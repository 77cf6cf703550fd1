"""Contexts as the policy's vectors: numeric vectors as given, flat dicts by feature hashing
(:mod:`sdm_core.features`: River's ``FeatureHasher`` with a fixed seed, so every process maps the
same dict to the same vector)."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np

from app.errors import bad_input
from app.policy_config import PolicyConfig
from sdm_core.features import hash_features


def context_vector(
    context: list[float] | list[list[float]] | Mapping[str, float | int | bool | str] | None,
    config: PolicyConfig,
) -> np.ndarray | None:
    """The context as the policy's vector, or a 422 naming ``context`` when it does not fit.

    Policies without a ``context_dim`` ignore the context (it is still logged).
    """
    dim = config.context_dim
    if dim is None:
        return None
    if context is None:
        raise bad_input(f"this policy needs a context of dimension {dim}", "context")
    per_arm = [(config.n_arms, dim)]  # x_{t,k}: one row per arm
    if config.shared_model and isinstance(context, Mapping):
        raise bad_input(
            f"this policy's model is shared by its arms: it needs one context row per arm, "
            f"shape {list(per_arm[0])}",
            "context",
        )
    if isinstance(context, Mapping):
        return hash_features(context, dim)
    try:
        x = np.asarray(context, dtype=np.float64)
    except ValueError:  # rows of different lengths
        raise bad_input("context rows must all have the same length", "context") from None
    shapes = per_arm if config.shared_model else [(dim,), *per_arm]
    if x.shape not in shapes:
        expected = " or ".join(str(list(shape)) for shape in shapes)
        raise bad_input(
            f"context has shape {list(x.shape)}, expected {expected} (or a dict of features)",
            "context",
        )
    return x
