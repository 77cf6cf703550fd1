"""Every algorithm by name, resolved lazily: a name maps to ``module:Class``, imported on first use.

Importing :mod:`sdm_core` (or the service) imports no algorithm, so an algorithm's heavy
dependencies (torch, for the neural ones) are imported only when it is used. The built-in
algorithms are listed here, one line each; a package adds its own through the ``sdm.algorithms``
entry-point group (``name = "package.module:Class"``), as pytest plugins do.

Generic code reads what an algorithm class declares (:class:`sdm_core.learner.DiscretePolicy`:
what it observes, its state, its greedy actions) and never branches on a concrete class.

>>> import numpy as np
>>> policy = make_policy("ucb", n_arms=3, exploration=0.1)
>>> decision = policy.select(None, np.random.default_rng(0))
>>> policy.update(None, decision.arm, 1.0)
>>> restored = policy_from_dict(policy.to_dict())
>>> restored.probabilities().tolist() == policy.probabilities().tolist()
True
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from functools import cache
from importlib.metadata import entry_points
from typing import Any, Literal

from sdm_core.learner import DiscretePolicy

#: The entry-point group through which other packages add algorithms.
ENTRY_POINT_GROUP = "sdm.algorithms"

#: ``online``: learns one transition at a time (bandits, tabular Q-learning), which the service
#: serves; ``trained``: a policy trained on rollouts or datasets (``sdm train``), which decides
#: and can be evaluated but does not learn online.
Family = Literal["online", "trained"]


@dataclass(frozen=True)
class Entry:
    """An algorithm: its name, where its class is (``module:Class``), and its :data:`Family`."""

    name: str
    target: str
    family: Family = "online"

    def load(self) -> type[Any]:
        module, _, attribute = self.target.partition(":")
        cls: type[Any] = getattr(importlib.import_module(module), attribute)
        return cls


BUILT_IN = (
    Entry("etc", "sdm_core.bandits.etc:ExploreThenCommit"),
    Entry("ucb", "sdm_core.bandits.ucb:UCB"),
    Entry("linucb", "sdm_core.bandits.linucb:LinUCB"),
    Entry("epsilon_greedy", "sdm_core.bandits.epsilon_greedy:EpsilonGreedy"),
    Entry("thompson", "sdm_core.bandits.thompson:ThompsonSampling"),
    Entry("qlearning", "sdm_core.tabular.qlearning:QLearning"),
    Entry("mlp_categorical", "sdm_core.rl.mlp_policy:CategoricalMLPPolicy", "trained"),
)
_added: dict[str, Entry] = {}


def register(name: str, target: str, family: Family = "online") -> None:
    """Add (or replace) an algorithm at run time, as the entry-point group does at start."""
    _added[name] = Entry(name, target, family)
    entries.cache_clear()


def unregister(name: str) -> None:
    """Remove an algorithm added with :func:`register`."""
    _added.pop(name, None)
    entries.cache_clear()


@cache
def entries() -> dict[str, Entry]:
    """Every known algorithm by name: built-in, from entry points, then registered."""
    found = {entry.name: entry for entry in BUILT_IN}
    for point in entry_points(group=ENTRY_POINT_GROUP):
        found[point.name] = Entry(point.name, point.value)
    return found | _added


def names(family: Family | None = "online") -> list[str]:
    """The algorithm names of ``family`` (``None``: all), in registration order."""
    return [name for name, entry in entries().items() if family in (None, entry.family)]


def algorithm_class(name: str, family: Family | None = "online") -> type[DiscretePolicy]:
    """The class of algorithm ``name`` of ``family`` (``None``: any; imported now), or a
    ``ValueError`` listing the known ones."""
    entry = entries().get(name)
    if entry is None or family not in (None, entry.family):
        raise ValueError(f"unknown algorithm {name!r}; choose one of {', '.join(names(family))}")
    return policy_class(entry.target)


@cache
def policy_class(target: str) -> type[DiscretePolicy]:
    cls = Entry("", target).load()
    if not (isinstance(cls, type) and issubclass(cls, DiscretePolicy)):
        raise TypeError(f"{target} is not a sdm_core.learner.DiscretePolicy")
    return cls


class Algorithms(Mapping[str, type[DiscretePolicy]]):
    """The online algorithms by name, as a mapping that imports a class only when it is looked
    up (``name in ALGORITHMS`` and iterating over the names import nothing)."""

    def __getitem__(self, name: str) -> type[DiscretePolicy]:
        if name not in names():
            raise KeyError(name)
        return algorithm_class(name)

    def __iter__(self) -> Iterator[str]:
        return iter(names())

    def __len__(self) -> int:
        return len(names())

    def __contains__(self, name: object) -> bool:
        return name in names()


ALGORITHMS = Algorithms()


def make_policy(algorithm: str, **params: Any) -> DiscretePolicy:
    """A new policy of ``algorithm`` with hyperparameters ``params``; a ``ValueError`` names
    what is wrong with them."""
    cls = algorithm_class(algorithm)
    try:
        return cls(**params)
    except TypeError as error:  # an unknown or missing hyperparameter
        raise ValueError(f"bad parameters for {algorithm}: {error}") from None


def policy_from_dict(data: dict[str, Any]) -> DiscretePolicy:
    """Rebuild a policy of any family from :meth:`DiscretePolicy.to_dict` output."""
    cls = algorithm_class(data["algorithm"], family=None)
    try:
        policy = cls(**data["params"])
    except TypeError as error:
        raise ValueError(f"bad parameters for {data['algorithm']}: {error}") from None
    policy.load_state(data["state"])
    return policy
