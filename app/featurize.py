"""Contexts as the policy's vectors: numeric vectors as given, flat dicts by feature hashing.

A flat dict of named features becomes a vector of the policy's ``context_dim`` by River's
``FeatureHasher`` (the hashing trick, Weinberger et al. 2009) with a fixed seed, so every API
process and every machine maps the same dict to the same vector:

- a string value ``{"country": "fr"}`` is the token ``"country=fr"`` with value 1 (one-hot);
- a number or boolean ``{"age": 31}`` is the token ``"age"`` with that value;
- each token lands on coordinate ``murmurhash3(token) mod context_dim``, its sign set by the hash.

Choose ``context_dim`` well above the number of distinct tokens to keep collisions rare, and add
a constant feature (``"bias": 1``) for an intercept.
"""

from __future__ import annotations

from collections.abc import Mapping
from functools import cache

import numpy as np
from river.preprocessing import FeatureHasher

from app.errors import bad_input
from app.policy_config import PolicyConfig

HASH_SEED = 0


@cache
def hasher(n_features: int) -> FeatureHasher:
    return FeatureHasher(n_features=n_features, seed=HASH_SEED)


def hash_features(features: Mapping[str, float | int | bool | str], dim: int) -> np.ndarray:
    """The hashed vector of a flat dict of features (see the module docstring)."""
    numeric = {k: (float(v) if isinstance(v, bool) else v) for k, v in features.items()}
    vector = np.zeros(dim)
    hashed: dict[int, float] = hasher(dim).transform_one(numeric)  # type: ignore[no-untyped-call]
    for index, value in hashed.items():
        vector[index] = value
    return vector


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
    if isinstance(context, Mapping):
        return hash_features(context, dim)
    x = np.asarray(context, dtype=np.float64)
    shapes = [(dim,)] + ([(config.n_arms, dim)] if config.kind == "linucb" else [])
    if x.shape not in shapes:
        expected = " or ".join(str(list(shape)) for shape in shapes)
        raise bad_input(
            f"context has shape {list(x.shape)}, expected {expected} (or a dict of features)",
            "context",
        )
    return x
