"""Every policy with the uniform decision API, by algorithm name: the bandits of notes §2
(:mod:`sdm_core.bandits`) and tabular Q-learning of notes §9.2.1 (:mod:`sdm_core.tabular`).

>>> import numpy as np
>>> policy = make_policy("ucb", n_arms=3, exploration=0.1)
>>> decision = policy.select(None, np.random.default_rng(0))
>>> policy.update(None, decision.arm, 1.0)
>>> restored = policy_from_dict(policy.to_dict())
>>> restored.probabilities().tolist() == policy.probabilities().tolist()
True
"""

from __future__ import annotations

from typing import Any

from sdm_core.bandits import (
    UCB,
    EpsilonGreedy,
    ExploreThenCommit,
    LinUCB,
    ThompsonSampling,
)
from sdm_core.learner import DiscretePolicy
from sdm_core.tabular import QLearning

ALGORITHMS: dict[str, type[DiscretePolicy]] = {
    cls.algorithm: cls
    for cls in (ExploreThenCommit, UCB, LinUCB, EpsilonGreedy, ThompsonSampling, QLearning)
}


def make_policy(algorithm: str, **params: Any) -> DiscretePolicy:
    """A new policy of ``algorithm`` (one of :data:`ALGORITHMS`) with hyperparameters ``params``."""
    try:
        cls = ALGORITHMS[algorithm]
    except KeyError:
        raise ValueError(
            f"unknown algorithm {algorithm!r}; choose one of {', '.join(ALGORITHMS)}"
        ) from None
    try:
        return cls(**params)
    except TypeError as error:  # an unknown or missing hyperparameter
        raise ValueError(f"bad parameters for {algorithm}: {error}") from None


def policy_from_dict(data: dict[str, Any]) -> DiscretePolicy:
    """Rebuild a policy from :meth:`DiscretePolicy.to_dict` output."""
    policy = make_policy(data["algorithm"], **data["params"])
    policy.load_state(data["state"])
    return policy
