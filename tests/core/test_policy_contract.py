"""The contract every policy keeps, bandit or Q-learning (STYLE.md: one test walks them all).

Determinism under a seed, exact state round trips through JSON, probabilities that are a true
distribution over the eligible arms and match the frequencies of the arms actually drawn, and no
NaN on long runs.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from sdm_core.learner import DiscretePolicy, Transition
from sdm_core.policies import make_policy, policy_from_dict
from tests.policy_cases import CASES, Case, D, K

ARM_MEANS = np.array([0.2, 0.5, 0.35, 0.6])


@pytest.fixture(params=[0.0, 0.2], ids=["no-exploration", "exploration-0.2"])
def exploration(request: pytest.FixtureRequest) -> float:
    return float(request.param)


@pytest.fixture(params=list(CASES))
def case(request: pytest.FixtureRequest) -> Case:
    return CASES[request.param]


def sample_context(case: Case, rng: np.random.Generator) -> np.ndarray | int | None:
    if case.n_states is not None:
        return int(rng.integers(case.n_states))
    return None if case.context_shape is None else rng.random(case.context_shape)


def play(
    policy: DiscretePolicy, case: Case, rounds: int, seed: int, eligible: np.ndarray | None = None
) -> list[tuple[int, float]]:
    """Run ``rounds`` decisions with Bernoulli rewards; return (arm, propensity) per round."""
    rng = np.random.default_rng(seed)
    history = []
    for _ in range(rounds):
        context = sample_context(case, rng)
        decision = policy.select(context, rng, eligible)
        reward = float(rng.random() < ARM_MEANS[decision.arm])
        policy.learn(Transition(context, decision.arm, reward))
        history.append((decision.arm, decision.propensity))
    return history


def test_same_seed_gives_same_decisions(case: Case, exploration: float) -> None:
    first = play(case.make(exploration), case, rounds=200, seed=7)
    second = play(case.make(exploration), case, rounds=200, seed=7)
    assert first == second
    other_seed = play(case.make(exploration), case, rounds=200, seed=8)
    if exploration > 0:  # with randomness in the choice, another seed takes another path
        assert [arm for arm, _ in first] != [arm for arm, _ in other_seed]


def test_state_round_trips_exactly_through_json(case: Case, exploration: float) -> None:
    policy = case.make(exploration)
    play(policy, case, rounds=150, seed=1)
    text = json.dumps(policy.to_dict(), allow_nan=False)  # plain JSON, no NaN or numpy types
    restored = policy_from_dict(json.loads(text))
    assert restored.to_dict() == policy.to_dict()
    rng = np.random.default_rng(2)
    for _ in range(20):
        context = sample_context(case, rng)
        np.testing.assert_allclose(
            restored.probabilities(context), policy.probabilities(context), atol=1e-12
        )
    # Both continue identically from the restored state.
    assert play(restored, case, rounds=100, seed=3) == play(policy, case, rounds=100, seed=3)


def test_probabilities_are_a_distribution_over_eligible_arms(
    case: Case, exploration: float
) -> None:
    policy = case.make(exploration)
    rng = np.random.default_rng(4)
    play(policy, case, rounds=60, seed=5)
    for _ in range(50):
        eligible = rng.random(K) < 0.6
        eligible[rng.integers(K)] = True
        context = sample_context(case, rng)
        p = policy.probabilities(context, eligible)
        assert p.shape == (K,)
        assert np.all(p >= 0.0)
        assert p.sum() == pytest.approx(1.0, abs=1e-12)
        assert np.all(p[~eligible] == 0.0)
        decision = policy.select(context, rng, eligible)
        assert eligible[decision.arm]
        assert decision.propensity == p[decision.arm] > 0.0
        if exploration > 0:  # mixing gives every eligible arm at least exploration / |eligible|
            assert np.all(p[eligible] >= exploration / eligible.sum() - 1e-12)


def test_excluded_arms_are_never_played(case: Case, exploration: float) -> None:
    eligible = np.array([True, False, True, False])
    arms = {arm for arm, _ in play(case.make(exploration), case, 300, seed=6, eligible=eligible)}
    assert arms <= {0, 2}


def test_probabilities_match_empirical_choice_frequencies(case: Case, exploration: float) -> None:
    """Drawn arms follow the reported probabilities: each frequency within 5 standard errors.

    With n = 20,000 draws the frequency of an arm of probability p has standard error
    sqrt(p (1 - p) / n) <= 0.0036; a deviation of 5 of them has probability below 1e-6 per arm,
    and the seeds are fixed.
    """
    policy = case.make(exploration)
    play(policy, case, rounds=40, seed=9)
    rng = np.random.default_rng(10)
    context = sample_context(case, rng)
    p = policy.probabilities(context)
    n = 20_000
    counts = np.bincount([policy.select(context, rng).arm for _ in range(n)], minlength=K)
    tolerance = 5 * np.sqrt(p * (1 - p) / n) + 1e-12
    assert np.all(np.abs(counts / n - p) <= tolerance)


def test_no_nan_on_long_runs(case: Case, exploration: float) -> None:
    policy = case.make(exploration)
    history = play(policy, case, rounds=3000, seed=11)
    assert all(np.isfinite(propensity) and propensity > 0 for _, propensity in history)
    state = policy.to_dict()["state"]
    for value in state.values():
        assert np.all(np.isfinite(np.asarray(value, dtype=float)))
    p = policy.probabilities(sample_context(case, np.random.default_rng(12)))
    assert np.all(np.isfinite(p))


def test_bad_input_is_rejected_with_a_clear_error(case: Case) -> None:
    policy = case.make(0.0)
    context = sample_context(case, np.random.default_rng(0))
    before = policy.to_dict()
    with pytest.raises(ValueError, match="arm"):
        policy.learn(Transition(context, K, 1.0))
    with pytest.raises(ValueError, match="reward"):
        policy.learn(Transition(context, 0, float("nan")))
    with pytest.raises(ValueError, match="eligible"):
        policy.probabilities(context, np.zeros(K, dtype=bool))
    with pytest.raises(ValueError, match="eligible"):
        policy.probabilities(context, np.ones(K + 1, dtype=bool))
    if case.context_shape is not None:
        with pytest.raises(ValueError, match="context"):
            policy.probabilities(np.ones(D + 1))
        with pytest.raises(ValueError, match="finite"):
            policy.learn(Transition(np.full(case.context_shape, np.nan), 0, 1.0))
    if case.n_states is not None:
        for state in (case.n_states, -1, 1.5, "0", None, True):
            with pytest.raises(ValueError, match="state"):
                policy.learn(Transition(state, 0, 1.0))
    assert policy.to_dict() == before  # a rejected update changes nothing


def test_unknown_algorithm_and_parameters_are_rejected() -> None:
    with pytest.raises(ValueError, match="unknown algorithm"):
        make_policy("nope", n_arms=2)
    with pytest.raises(ValueError, match="bad parameters"):
        make_policy("ucb", n_arms=2, alpha=1.0)
    with pytest.raises(ValueError, match="exploration"):
        make_policy("ucb", n_arms=2, exploration=1.5)
    with pytest.raises(ValueError, match=r"m .* horizon"):
        make_policy("etc", n_arms=2)
