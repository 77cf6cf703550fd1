"""``batch_probabilities`` gives, for a whole chunk of events, exactly the rows that
``probabilities`` gives one event at a time: for every algorithm, shared and per-arm contexts,
random eligibility masks, with and without exploration. (How much faster it is belongs in
``benchmarks/``, not here.)"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from sdm_core.learner import BoolArray, DiscretePolicy, FloatArray, Transition
from sdm_core.policies import ALGORITHMS, make_policy
from tests.policy_cases import CASES, Case, D, K, S

N_EVENTS = 400


def test_every_algorithm_has_a_case() -> None:
    assert {case.make(0.0).algorithm for case in CASES.values()} == set(ALGORITHMS)


def random_contexts(case: Case, n: int, rng: np.random.Generator) -> np.ndarray | None:
    if case.n_states is not None:
        return rng.integers(case.n_states, size=n)
    if case.context_shape is None:
        return None
    return rng.normal(size=(n, *case.context_shape))


def random_masks(n: int, rng: np.random.Generator) -> BoolArray:
    """Each arm eligible with probability 0.6, at least one per row."""
    masks = rng.random((n, K)) < 0.6
    masks[np.arange(n), rng.integers(K, size=n)] = True
    return masks


def trained(case: Case, exploration: float, rounds: int, seed: int) -> DiscretePolicy:
    """The policy after ``rounds`` random decisions with Bernoulli rewards."""
    policy = case.make(exploration)
    rng = np.random.default_rng(seed)
    contexts = random_contexts(case, rounds, rng)
    for t, mask in enumerate(random_masks(rounds, rng)):
        x = None if contexts is None else contexts[t]
        arm = policy.select(x, rng, mask).arm
        reward = float(rng.random() < 0.2 + 0.15 * arm)
        next_state = int(rng.integers(S)) if policy.observes == "state" else None
        policy.learn(Transition(x, arm, reward, next_state, terminated=next_state is None))
    return policy


def per_event(policy: DiscretePolicy, x: np.ndarray | None, masks: BoolArray) -> FloatArray:
    rows = [policy.probabilities(None if x is None else x[i], m) for i, m in enumerate(masks)]
    return np.stack(rows)


@pytest.fixture(params=list(CASES))
def case(request: pytest.FixtureRequest) -> Case:
    return CASES[request.param]


@pytest.mark.parametrize("exploration", [0.0, 0.2])
@pytest.mark.parametrize("rounds", [0, 60, 300], ids=["fresh", "trained-60", "trained-300"])
def test_batch_rows_equal_the_per_event_probabilities(
    case: Case, exploration: float, rounds: int
) -> None:
    policy = trained(case, exploration, rounds, seed=rounds + 1)
    rng = np.random.default_rng(11)
    contexts, masks = random_contexts(case, N_EVENTS, rng), random_masks(N_EVENTS, rng)
    expected = per_event(policy, contexts, masks)
    batch = policy.batch_probabilities(contexts, masks)
    assert batch.shape == (N_EVENTS, K)
    np.testing.assert_allclose(batch, expected, rtol=0, atol=1e-12)
    assert np.all(batch[~masks] == 0.0)
    np.testing.assert_allclose(batch.sum(axis=1), 1.0, atol=1e-12)
    if exploration > 0:  # every eligible arm keeps at least its share of the exploration
        floor = exploration / masks.sum(axis=1, keepdims=True)
        assert np.all(batch[masks] >= np.broadcast_to(floor, masks.shape)[masks] - 1e-12)


def test_ties_are_split_evenly_as_one_event_at_a_time() -> None:
    """Untrained LinUCB arms have equal bounds, and an untrained Q table equal values."""
    masks = np.array([[True] * K, [k % 2 == 0 for k in range(K)], [False] * (K - 1) + [True]])
    linucb = make_policy("linucb", n_arms=K, context_dim=D)
    rows = linucb.batch_probabilities(np.ones((3, D)), masks)
    np.testing.assert_array_equal(rows, masks / masks.sum(axis=1, keepdims=True))
    qlearning = make_policy("qlearning", n_states=S, n_arms=K, exploration=0.0)
    rows = qlearning.batch_probabilities(np.array([0, 3, S - 1]), masks)
    np.testing.assert_array_equal(rows, masks / masks.sum(axis=1, keepdims=True))


@dataclass(kw_only=True)
class FirstCoordinate(DiscretePolicy):
    """A test policy with a context and no vectorized override: greedy on ``x[k]``."""

    algorithm = "first-coordinate"
    observes = "context"

    def check_context(self, context: object) -> FloatArray:
        if context is None:
            raise ValueError("needs a context")
        return np.asarray(context, dtype=np.float64)

    def policy_probabilities(
        self, context: FloatArray | None, mask: BoolArray | None
    ) -> FloatArray:
        assert context is not None
        scores = np.where(True if mask is None else mask, context, -np.inf)
        p = np.zeros(self.n_arms)
        p[int(np.argmax(scores))] = 1.0
        return p


def test_a_policy_without_override_is_scored_row_by_row() -> None:
    policy = FirstCoordinate(n_arms=K, exploration=0.1)
    assert not policy.ignores_context()
    rng = np.random.default_rng(3)
    contexts, masks = rng.normal(size=(50, K)), random_masks(50, rng)
    np.testing.assert_array_equal(
        policy.batch_probabilities(contexts, masks), per_event(policy, contexts, masks)
    )


def test_context_free_policies_ignore_the_contexts() -> None:
    policy = trained(CASES["ucb"], 0.1, 100, seed=5)
    assert policy.ignores_context()
    masks = random_masks(30, np.random.default_rng(0))
    with_contexts = policy.batch_probabilities(np.random.default_rng(1).normal(size=(30, 7)), masks)
    np.testing.assert_array_equal(with_contexts, policy.batch_probabilities(None, masks))


def test_an_empty_chunk_has_no_rows(case: Case) -> None:
    policy = case.make(0.1)
    contexts = random_contexts(case, 0, np.random.default_rng(0))
    assert policy.batch_probabilities(contexts, np.ones((0, K), dtype=bool)).shape == (0, K)


@pytest.mark.parametrize(
    ("algorithm", "params", "contexts", "eligible", "message"),
    [
        ("ucb", {}, None, np.ones((3, K + 1), dtype=bool), rf"shape \(n, {K}\)"),
        ("ucb", {}, None, np.ones(K, dtype=bool), rf"shape \(n, {K}\)"),
        ("ucb", {}, None, np.array([[True] * K, [False] * K]), "row 1 has none"),
        ("ucb", {}, np.zeros((2, D)), np.ones((3, K), dtype=bool), "one row per event"),
        ("linucb", {"context_dim": D}, None, np.ones((3, K), dtype=bool), "needs a context"),
        ("linucb", {"context_dim": D}, np.zeros((3, D + 1)), np.ones((3, K), dtype=bool),
         rf"shape \({D},\) or \({K}, {D}\) \(one row per arm\), got \({D + 1},\)"),
        ("linucb", {"context_dim": D}, np.zeros((3, K, D + 1)), np.ones((3, K), dtype=bool),
         rf"got \({K}, {D + 1}\)"),
        ("linucb", {"context_dim": D}, np.zeros((2, D)), np.ones((3, K), dtype=bool),
         "2 contexts for 3 events"),
        ("linucb", {"context_dim": D}, np.full((3, D), np.nan), np.ones((3, K), dtype=bool),
         "finite"),
        ("qlearning", {"n_states": S}, None, np.ones((3, K), dtype=bool), "state of every step"),
        ("qlearning", {"n_states": S}, np.array([0, 1, S]), np.ones((3, K), dtype=bool),
         rf"in \[0, {S}\)"),
        ("qlearning", {"n_states": S}, np.array([0.0, 1.0, 2.0]), np.ones((3, K), dtype=bool),
         "integer state ids"),
    ],
)  # fmt: skip
def test_bad_chunks_get_clear_errors(
    algorithm: str,
    params: dict[str, int],
    contexts: np.ndarray | None,
    eligible: np.ndarray,
    message: str,
) -> None:
    policy = make_policy(algorithm, n_arms=K, **params)
    with pytest.raises(ValueError, match=message):
        policy.batch_probabilities(contexts, eligible)
