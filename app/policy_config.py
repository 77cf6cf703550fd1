"""A policy as the service stores it: its configuration, and how it maps onto ``sdm_core``.

The service keeps no algorithm of its own. A policy's configuration names an ``sdm_core``
policy and its hyperparameters; the learned state in Redis is that policy's state arrays, under
their names (:meth:`sdm_core.learner.DiscretePolicy.state_arrays`: a bandit's per-arm ``n`` and
``reward_sum``, LinUCB's ``A`` and ``b`` too, Q-learning's ``Q`` and ``visits``), which rebuild
the very ``sdm_core`` object that decides. What the configuration needs of the algorithm it reads
from the algorithm's declarations (what it observes, its update rule), never from its name.
"""

from __future__ import annotations

import json
from dataclasses import asdict, dataclass, field
from typing import Any, Literal

import numpy as np

from sdm_core.learner import DiscretePolicy, Observes
from sdm_core.policies import algorithm_class, make_policy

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
    def policy_class(self) -> type[DiscretePolicy]:
        return algorithm_class(self.algorithm)

    @property
    def kind(self) -> Kind:
        """How a reward changes the stored state (the algorithm's ``update_rule``)."""
        rule = self.policy_class.update_rule
        if rule not in ("counts", "linucb", "qlearning"):
            raise ValueError(f"{self.algorithm} cannot be served: it has no update the store runs")
        return rule  # type: ignore[return-value]

    @property
    def observes(self) -> Observes:
        return self.policy_class.observes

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
        sizes: dict[str, Any] = {"n_arms": self.n_arms}
        if self.observes == "context":
            if self.context_dim is None:
                raise ValueError(f"{self.algorithm} needs context_dim")
            sizes["context_dim"] = self.context_dim
        if self.observes == "state":
            if self.n_states is None:
                raise ValueError(f"{self.algorithm} needs n_states")
            sizes["n_states"] = self.n_states
        return make_policy(self.algorithm, exploration=self.exploration, **sizes, **self.params)

    def policy_from_arrays(self, arrays: dict[str, np.ndarray]) -> DiscretePolicy:
        """The ``sdm_core`` policy whose learned state is ``arrays`` (its state arrays, under
        their names, and maybe others the store keeps)."""
        policy = self.new_policy()
        policy.load_state({name: arrays[name] for name in policy.state_arrays()})
        return policy

    def to_json(self) -> str:
        return json.dumps(asdict(self), allow_nan=False)

    @classmethod
    def from_json(cls, text: str | bytes) -> PolicyConfig:
        data = json.loads(text)
        data["arms"] = tuple(data["arms"])
        return cls(**data)
