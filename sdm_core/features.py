"""Flat dicts of named features as vectors, by feature hashing, the same in every process.

A flat dict becomes a vector of ``dim`` coordinates by River's ``FeatureHasher`` (the hashing
trick, Weinberger et al. 2009) with a fixed seed, so every API process, every machine and every
offline evaluation maps the same dict to the same vector:

- a string value ``{"country": "fr"}`` is the token ``"country=fr"`` with value 1 (one-hot);
- a number or boolean ``{"age": 31}`` is the token ``"age"`` with that value;
- each token lands on coordinate ``murmurhash3(token) mod dim``, its sign set by the hash.

Choose ``dim`` well above the number of distinct tokens to keep collisions rare, and add a
constant feature (``"bias": 1``) for an intercept.

>>> x = hash_features({"country": "fr", "age": 31, "bias": 1}, 16)
>>> x.shape, int(abs(x).sum())
((16,), 33)
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from functools import cache
from typing import TYPE_CHECKING, Any

import numpy as np
from numpy.typing import NDArray

if TYPE_CHECKING:
    from river.preprocessing import FeatureHasher

HASH_SEED = 0

FeatureValue = float | int | bool | str


@cache
def hasher(n_features: int) -> FeatureHasher:
    """River's hasher for ``n_features`` coordinates. River (and the SciPy it imports, seconds
    of imports) is loaded at the first hashing, not with this module."""
    from river.preprocessing import FeatureHasher

    return FeatureHasher(n_features=n_features, seed=HASH_SEED)


def hash_features(features: Mapping[str, FeatureValue], dim: int) -> NDArray[np.float64]:
    """The hashed vector of a flat dict of features (see the module docstring)."""
    numeric = {k: (float(v) if isinstance(v, bool) else v) for k, v in features.items()}
    vector = np.zeros(dim)
    hashed: dict[int, float] = hasher(dim).transform_one(numeric)  # type: ignore[no-untyped-call]
    for index, value in hashed.items():
        vector[index] = value
    return vector


#: Personalizer-style features: a list of JSON objects, nested objects being namespaces.
FeatureObjects = Sequence[Mapping[str, Any]]
#: The largest magnitude of a feature value: squares of products of two stay far from overflow
#: in LinUCB's ``A += x x^T``, and a larger value is a unit mistake more often than a signal.
MAX_FEATURE_VALUE = 1e6
#: The deepest nesting of objects and lists in a feature (recursion stays far from its limit).
MAX_FEATURE_DEPTH = 32
#: The most crossed tokens one call builds (context and slot tokens times each action's, over
#: all actions): the work is quadratic in the features sent, so it is bounded.
MAX_CROSSED_TOKENS = 100_000


def flatten_features(objects: FeatureObjects | None, prefix: str = "") -> dict[str, float]:
    """Personalizer's feature lists as one flat dict of numeric tokens.

    As Personalizer documents its features: a nested object's keys are joined with dots
    (``{"user": {"tier": "gold"}}`` is the token ``user.tier``; the object is a namespace); a
    string is one-hot (``user.tier=gold`` with value 1), and so is ``null`` (``name=null``); a
    number or boolean is its value (false is 0; at most :data:`MAX_FEATURE_VALUE` in
    magnitude); a list is each of its items, under ``name[i]`` for numbers; names starting with
    ``_`` are ignored. A token given twice adds up.

    >>> flatten_features([{"user": {"tier": "gold", "visits": 3}}, {"mobile": True, "_id": 7}])
    {'user.tier=gold': 1.0, 'user.visits': 3.0, 'mobile': 1.0}
    """
    tokens: dict[str, float] = {}

    def add(name: str, value: object, depth: int = 1) -> None:
        if depth > MAX_FEATURE_DEPTH:
            raise ValueError(
                f"feature {name[:80]!r} is nested more than {MAX_FEATURE_DEPTH} levels deep"
            )
        if isinstance(value, Mapping):
            for key, inner in value.items():
                if not str(key).startswith("_"):
                    add(f"{name}.{key}" if name else str(key), inner, depth + 1)
        elif value is None:
            add(name, "null", depth)
        elif isinstance(value, str):
            token = f"{name}={value}"
            tokens[token] = tokens.get(token, 0.0) + 1.0
        elif isinstance(value, bool | int | float):
            if not abs(value) <= MAX_FEATURE_VALUE:  # also NaN, and ints too large for a float
                raise ValueError(
                    f"feature {name!r} is {str(value)[:40]}: feature values must be finite and "
                    f"at most {MAX_FEATURE_VALUE:g} in magnitude (scale it)"
                )
            tokens[name] = tokens.get(name, 0.0) + float(value)
        elif isinstance(value, list | tuple):
            for i, item in enumerate(value):
                add(name if isinstance(item, str) else f"{name}[{i}]", item, depth + 1)
        else:
            raise ValueError(f"feature {name!r} has a value of type {type(value).__name__}")

    for item in objects or ():
        if not isinstance(item, Mapping):
            raise ValueError(f"features must be JSON objects, got {type(item).__name__}")
        add(prefix, item)
    return tokens


def action_contexts(
    context: FeatureObjects | None,
    actions: Sequence[tuple[str, FeatureObjects | None]],
    dim: int,
    slot: FeatureObjects | None = None,
) -> NDArray[np.float64]:
    """The vectors ``x_{t,k}`` of LinUCB with action features (notes §2.2.1), one row per action.

    Row ``k`` hashes (see :func:`hash_features`) a constant ``bias``, the shared context's
    tokens, action ``k``'s tokens and its id (``action=<id>``), and every product of a context
    token with an action token (``c^a``), as Personalizer crosses every pair of namespaces by
    default. A multi-slot decision adds the slot's tokens and their products with the action's,
    so a page position can favour some kinds of action. ``actions`` are ``(id, features)``
    pairs; the result has shape ``(len(actions), dim)``. A ``ValueError`` beyond
    :data:`MAX_CROSSED_TOKENS` products.

    >>> X = action_contexts([{"device": "mobile"}], [("news", [{"topic": "news"}]),
    ...     ("sport", [{"topic": "sport"}])], 64)
    >>> X.shape, bool((X[0] != X[1]).any())
    ((2, 64), True)
    """
    context_tokens = flatten_features(context)
    slot_tokens = flatten_features(slot, "slot")
    shared = {"bias": 1.0, **context_tokens, **slot_tokens}
    owned = [flatten_features(features, "action") for _, features in actions]
    crossed = (len(context_tokens) + len(slot_tokens)) * sum(len(own) + 1 for own in owned)
    if crossed > MAX_CROSSED_TOKENS:
        raise ValueError(
            f"{crossed} crossed features (context and slot features times each action's); at "
            f"most {MAX_CROSSED_TOKENS}: send fewer features"
        )
    rows = np.zeros((len(actions), dim))
    for k, ((action_id, _), own) in enumerate(zip(actions, owned, strict=True)):
        own[f"action.id={action_id}"] = 1.0
        tokens = {**shared, **own}
        for first in (context_tokens, slot_tokens):
            for name, value in first.items():
                for other, weight in own.items():
                    tokens[f"{name}^{other}"] = value * weight
        rows[k] = hash_features(tokens, dim)
    return rows
