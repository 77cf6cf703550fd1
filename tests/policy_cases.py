"""One configured policy of every algorithm, for the tests that walk them all through the same
checks (``test_policy_contract``, ``test_batch_probabilities``)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from sdm_core.learner import DiscretePolicy
from sdm_core.policies import make_policy

K, D, S = 4, 3, 5  # arms, context features, states


@dataclass(frozen=True)
class Case:
    make: Callable[[float], DiscretePolicy]  # the policy, given its exploration
    context_shape: tuple[int, ...] | None
    n_states: int | None = None  # the context is a state id (tabular Q-learning)


CASES = {
    "etc": Case(lambda e: make_policy("etc", n_arms=K, m=5, exploration=e), None),
    "ucb": Case(lambda e: make_policy("ucb", n_arms=K, exploration=e), None),
    "linucb-shared": Case(
        lambda e: make_policy("linucb", n_arms=K, context_dim=D, exploration=e), (D,)
    ),
    "linucb-per-arm": Case(
        lambda e: make_policy("linucb", n_arms=K, context_dim=D, exploration=e), (K, D)
    ),
    "linucb-shared-model": Case(
        lambda e: make_policy("linucb", n_arms=K, context_dim=D, shared_model=True, exploration=e),
        (K, D),
    ),
    "epsilon_greedy": Case(
        lambda e: make_policy("epsilon_greedy", n_arms=K, epsilon=0.1, exploration=e), None
    ),
    "thompson-bernoulli": Case(
        lambda e: make_policy("thompson", n_arms=K, n_draws=500, exploration=e), None
    ),
    "thompson-gaussian": Case(
        lambda e: make_policy(
            "thompson", n_arms=K, likelihood="gaussian", n_draws=500, exploration=e
        ),
        None,
    ),
    "qlearning": Case(
        lambda e: make_policy("qlearning", n_states=S, n_arms=K, alpha_decay=0.7, exploration=e),
        None,
        n_states=S,
    ),
}
