"""A policy as the service stores it: its configuration, and how it maps onto ``sdm_core``.

The service keeps no algorithm of its own. A policy's configuration names an ``sdm_core``
policy and its hyperparameters; the learned state in Redis is that policy's state: a bandit's
additive sufficient statistics (per-arm counts and reward sums; LinUCB's ``A_k`` and ``b_k`` too)
or Q-learning's table ``Q`` and visit counts, which rebuild the very ``sdm_core`` object that
decides.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np

from sdm_core.learner import DiscretePolicy
from sdm_core.policies import make_policy

#: How a reward changes the learned state: counts and sums only, LinUCB's A_k and b_k too, or a
#: Q-learning step on the table of a session's states.
Kind = Literal["counts", "linucb", "qlearning"]
#: The largest magnitude of a reward (and a default reward): no sum of them overflows float64.
MAX_REWARD = 1e9
#: Rewards of the policies behind the Personalizer routes, as Personalizer bounds them.
PERSONALIZER_REWARD_BOUND = 1.0
#: How several rewards for one decision combine: the first one counts, or all within the wait.
Aggregation = Literal["earliest", "sum"]


@dataclass(frozen=True)
class PolicyConfig:
    """What ``POST /v1/policies`` fixes for the life of a policy."""

    name: str
    algorithm: str
    arms: tuple[str, ...]
    context_dim: int | None = None
    n_states: int | None = None
    params: dict[str, Any] = field(default_factory=dict)
    exploration: float = 0.0
    reward_wait_seconds: float = 600.0
    default_reward: float = 0.0
    reward_aggregation: Aggregation = "earliest"
    created_at: float = 0.0
    #: Settings kept for the Personalizer surface that sdm does not act on (app/personalizer).
    personalizer: dict[str, Any] | None = None

    @property
    def kind(self) -> Kind:
        if self.algorithm in ("linucb", "qlearning"):
            return self.algorithm  # type: ignore[return-value]
        return "counts"

    @property
    def shared_model(self) -> bool:
        """LinUCB with one ridge regression for all arms (contexts carry action features)."""
        return bool(self.params.get("shared_model", False))

    @property
    def reward_bound(self) -> float:
        """The largest magnitude of a reward this policy learns."""
        return MAX_REWARD if self.personalizer is None else PERSONALIZER_REWARD_BOUND

    @property
    def n_arms(self) -> int:
        return len(self.arms)

    def new_policy(self) -> DiscretePolicy:
        """A fresh ``sdm_core`` policy; raises ``ValueError`` for bad hyperparameters."""
        extra: dict[str, Any] = {}
        if self.algorithm == "linucb":
            if self.context_dim is None:
                raise ValueError("linucb needs context_dim")
            extra["context_dim"] = self.context_dim
        if self.algorithm == "qlearning":
            if self.n_states is None:
                raise ValueError("qlearning needs n_states")
            extra["n_states"] = self.n_states
        return make_policy(
            self.algorithm,
            n_arms=self.n_arms,
            exploration=self.exploration,
            **extra,
            **self.params,
        )

    def policy_from_arrays(self, arrays: dict[str, np.ndarray]) -> DiscretePolicy:
        """The ``sdm_core`` policy whose learned state is ``arrays`` (see :func:`state_arrays`)."""
        policy = self.new_policy()
        if self.kind == "linucb":
            policy.load_state({"A": arrays["A"], "b": arrays["b"]})
        elif self.kind == "qlearning":
            policy.load_state({"Q": arrays["Q"], "visits": arrays["visits"]})
        else:
            policy.load_state({"n": arrays["n"], "reward_sum": arrays["s"]})
        return policy

    def to_json(self) -> str:
        return json.dumps(asdict(self), allow_nan=False)

    @classmethod
    def from_json(cls, text: str | bytes) -> PolicyConfig:
        data = json.loads(text)
        data["arms"] = tuple(data["arms"])
        return cls(**data)


def state_arrays(policy: DiscretePolicy) -> dict[str, np.ndarray]:
    """The learned state of ``policy`` under the names the store uses (n, s, A, b, Q, visits)."""
    state = policy.to_dict()["state"]
    arrays = {key: np.asarray(value, dtype=np.float64) for key, value in state.items()}
    if "reward_sum" in arrays:
        arrays["s"] = arrays.pop("reward_sum")
    return arrays
