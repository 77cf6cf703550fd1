"""Replay (Li, Chu, Langford and Wang 2011) and the candidates it evaluates.

Fast tier: replay is Algorithm 1 "Policy_Evaluator" run one event at a time, on shared,
per-arm and context-free logs, for fixed and learning candidates; it warns on logs that were not
uniformly random and rejects logs that do not fit the candidate; ``progressive_target`` and
``parse_candidate`` do what their documentation says.

Slow tier, the paper's claims on uniformly logged ``contextual-linear`` data: a fixed candidate's
replay interval covers its true online value at the nominal rate, and a learning candidate's
replay learning curve follows its online learning curve (Theorem 1).
"""

from __future__ import annotations

import json
import math
import warnings
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sdm_core.envs import BanditEnv, all_visitors, make_env
from sdm_core.learner import BoolArray, DiscretePolicy, FloatArray, Transition, sample_index
from sdm_core.ope.logs import DONE, LoggedEvents
from sdm_core.ope.replay import ReplayResult, replay
from sdm_core.ope.targets import (
    Candidate,
    fixed_target,
    parse_candidate,
    progressive_target,
)
from sdm_core.policies import make_policy
from sdm_core.tabular import QLearning

# -- logs --------------------------------------------------------------------------------------


def chunks_of(
    arms: np.ndarray,
    rewards: FloatArray,
    eligible: BoolArray,
    contexts: FloatArray | None,
    *,
    propensities: FloatArray | None = None,
    chunk_size: int = 1000,
    sessions: dict[str, np.ndarray] | None = None,
) -> list[LoggedEvents]:
    """A log as chunks; propensities default to uniform over the eligible arms."""
    n, k = eligible.shape
    if propensities is None:
        propensities = 1.0 / eligible.sum(axis=1)
    names = tuple("abcdefghij"[:k])
    chunks = []
    for start in range(0, n, chunk_size):
        part = slice(start, min(n, start + chunk_size))
        m = part.stop - part.start
        chunks.append(
            LoggedEvents(
                arm_names=names,
                event_ids=np.arange(part.start, part.stop).astype(np.str_),
                timestamps=np.full(m, np.nan),
                arms=arms[part].astype(np.int64),
                propensities=propensities[part],
                rewards=rewards[part],
                eligible=eligible[part],
                contexts=None if contexts is None else contexts[part],
                session_ids=None if sessions is None else sessions["session_ids"][part],
                steps=None if sessions is None else sessions["steps"][part],
                states=None if sessions is None else sessions["states"][part],
                next_states=None if sessions is None else sessions["next_states"][part],
            )
        )
    return chunks


def random_masks(n: int, k: int, rng: np.random.Generator) -> BoolArray:
    masks = rng.random((n, k)) < 0.7
    masks[np.arange(n), rng.integers(k, size=n)] = True
    return masks


def env_log(
    env: BanditEnv, n: int, seed: int, *, masks: bool = True, chunk_size: int = 400
) -> list[LoggedEvents]:
    """``n`` events of ``env`` logged uniformly at random over the eligible arms."""
    rng = np.random.default_rng(seed)
    k = env.n_arms
    eligible = random_masks(n, k, rng) if masks else np.ones((n, k), dtype=bool)
    contexts, arms, rewards = [], np.empty(n, dtype=np.int64), np.empty(n)
    for i in range(n):
        x = env.sample_context(rng)
        contexts.append(x)
        arms[i] = rng.choice(np.flatnonzero(eligible[i]))
        rewards[i] = env.sample_reward(x, int(arms[i]), rng)
    X = None if env.context_shape is None else np.stack(contexts)  # type: ignore[arg-type]
    return chunks_of(arms, rewards, eligible, X, chunk_size=chunk_size)


def source_of(chunks: list[LoggedEvents]) -> Callable[[], Iterator[LoggedEvents]]:
    return lambda: iter(chunks)


def train_online(policy: DiscretePolicy, env: BanditEnv, rounds: int, seed: int) -> DiscretePolicy:
    rng = np.random.default_rng(seed)
    for _ in range(rounds):
        x = env.sample_context(rng)
        arm = policy.select(x, rng).arm
        policy.learn(Transition(x, arm, env.sample_reward(x, arm, rng)))
    return policy


# -- replay is Algorithm 1 ---------------------------------------------------------------------


@dataclass(frozen=True)
class Given:
    """A uniform number handed to ``sample_index`` (the one replay draws for that event)."""

    u: float

    def random(self) -> float:
        return self.u


def policy_evaluator(chunks: list[LoggedEvents], candidate: Candidate, seed: int) -> list[float]:
    """Li et al. 2011, Algorithm 1, one event at a time: the reward of each matched event, and
    ``None`` for each discarded one."""
    policy = candidate.fresh_policy()
    events = sum(len(chunk) for chunk in chunks)
    u = np.random.default_rng([seed, 0]).random(events)
    outcome: list[Any] = []
    for chunk in chunks:
        for i in range(len(chunk)):
            x = None if chunk.contexts is None else chunk.contexts[i]
            p = policy.probabilities(x, chunk.eligible[i])
            arm = sample_index(p, Given(float(u[len(outcome)])))
            if arm != chunk.arms[i]:
                outcome.append(None)  # discarded: the history does not change
                continue
            outcome.append(float(chunk.rewards[i]))
            if candidate.learning:
                policy.learn(Transition(x, arm, float(chunk.rewards[i])))
    return outcome


K = 4
ENVS = {
    "shared": ("contextual-linear", "linucb:alpha=0.5", "linucb:alpha=1.0,exploration=0.2"),
    "per-arm": ("page-features", "linucb:alpha=0.3", "linucb:alpha=0.3,exploration=0.1"),
    "context-free": ("landing-pages", "thompson:n_draws=200", "epsilon_greedy:epsilon=0.2"),
}


@pytest.mark.parametrize("learning", [True, False], ids=["learning", "fixed"])
@pytest.mark.parametrize("kind", list(ENVS))
def test_replay_is_algorithm_1_one_event_at_a_time(kind: str, learning: bool) -> None:
    name, learning_spec, fixed_spec = ENVS[kind]
    env = make_env(name, seed=2, n_pages=K)
    chunks = env_log(env, 1500, seed=3)
    d = None if env.context_shape is None else env.context_shape[-1]
    arm_names = chunks[0].arm_names
    candidate = parse_candidate(learning_spec, arm_names=arm_names, context_dim=d)
    if not learning:  # the fixed candidate: a policy trained online, with its state
        config = parse_candidate(fixed_spec, arm_names=arm_names, context_dim=d)
        trained = train_online(config.fresh_policy(), env, rounds=200, seed=4)
        candidate = parse_candidate(trained.to_dict(), arm_names=arm_names, context_dim=d)
        assert not candidate.learning
    before = candidate.policy.to_dict()

    result = replay(source_of(chunks), candidate, seed=5, bootstrap=50, checkpoints=7)

    outcome = policy_evaluator(chunks, candidate, seed=5)
    matched = [r for r in outcome if r is not None]
    assert result.estimate.n == len(matched) > 200
    assert result.estimate.value == pytest.approx(np.mean(matched), abs=1e-12)
    marks = [math.ceil(len(outcome) * j / 7) for j in range(1, 8)]  # evenly spaced, last at end
    counts = [sum(r is not None for r in outcome[:mark]) for mark in marks]
    means = [np.mean([r for r in outcome[:mark] if r is not None]) for mark in marks]
    assert result.matched.tolist() == counts
    np.testing.assert_allclose(result.running_mean, means, rtol=0, atol=1e-12)
    assert candidate.policy.to_dict() == before  # replay learns on a copy


def test_the_match_rate_is_the_mean_of_one_over_the_eligible_arms() -> None:
    chunks = env_log(make_env("contextual-linear", seed=0, n_pages=K), 4000, seed=1)
    candidate = parse_candidate("linucb", arm_names=chunks[0].arm_names, context_dim=13)
    diagnostics = replay(source_of(chunks), candidate, bootstrap=0).estimate.diagnostics
    eligible = np.concatenate([chunk.eligible for chunk in chunks])
    expected = float(np.mean(1.0 / eligible.sum(axis=1)))
    assert diagnostics["events"] == 4000 and diagnostics["non_uniform_events"] == 0
    assert diagnostics["expected_match_rate"] == pytest.approx(expected, rel=1e-12)
    # Each event matches with probability 1/|eligible| whatever the candidate picks.
    binomial_se = np.sqrt(expected * (1 - expected) / 4000)
    assert abs(diagnostics["match_rate"] - expected) < 4 * binomial_se


def test_the_result_holds_the_estimate_and_its_learning_curve() -> None:
    chunks = env_log(make_env("landing-pages", seed=0, n_pages=K), 2000, seed=1, chunk_size=300)
    candidate = parse_candidate("ucb:exploration=0.3", arm_names=chunks[0].arm_names)
    seen: list[int] = []
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a uniform log with many matches: no warning
        result = replay(
            source_of(chunks), candidate, bootstrap=100, checkpoints=10, progress=seen.append
        )
    assert seen == [len(chunk) for chunk in chunks]
    estimate = result.estimate
    assert estimate.estimator == "replay" and estimate.warnings == ()
    assert len(result.matched) == 10 and np.all(np.diff(result.matched) >= 0)
    assert result.matched[-1] == estimate.n == estimate.effective_sample_size
    assert result.running_mean[-1] == pytest.approx(estimate.value, abs=1e-12)
    low, high = estimate.normal_ci
    assert low < estimate.value < high and estimate.bootstrap_ci is not None
    assert estimate.bootstrap_ci[0] < estimate.value < estimate.bootstrap_ci[1]
    # Both intervals estimate the same spread of a mean of ~500 rewards in [0, 1].
    assert (estimate.bootstrap_ci[1] - estimate.bootstrap_ci[0]) == pytest.approx(
        high - low, rel=0.25
    )
    assert replay(source_of(chunks), candidate, bootstrap=0).estimate.bootstrap_ci is None
    assert replay(source_of(chunks), candidate, seed=1).estimate.value != estimate.value


def test_a_log_that_is_not_uniformly_random_gets_the_warning() -> None:
    env = make_env("landing-pages", seed=0, n_pages=K)
    rng = np.random.default_rng(0)
    n = 3000
    logging_p = np.array([0.7, 0.1, 0.1, 0.1])  # a logging policy that favours arm 0
    arms = rng.choice(K, size=n, p=logging_p)
    rewards = np.array([env.sample_reward(None, int(a), rng) for a in arms])
    chunks = chunks_of(
        arms, rewards, np.ones((n, K), dtype=bool), None, propensities=logging_p[arms]
    )
    candidate = parse_candidate("epsilon_greedy", arm_names=chunks[0].arm_names)
    with pytest.warns(UserWarning, match="uniformly random logging") as caught:
        result = replay(source_of(chunks), candidate)
    assert len(caught) == 1
    assert "use IPS, SNIPS or DR" in result.estimate.warnings[0]
    assert result.estimate.diagnostics["non_uniform_events"] == n


def test_few_or_no_matches_are_said_plainly() -> None:
    n = 40
    arms = np.ones(n, dtype=np.int64)  # the log always shows arm 1 ...
    chunks = chunks_of(arms, np.ones(n), np.ones((n, 2), dtype=bool), None)
    state = {"n": [5.0, 5.0], "reward_sum": [5.0, 0.0]}  # ... a greedy candidate always arm 0
    candidate = parse_candidate(
        {"algorithm": "epsilon_greedy", "params": {"epsilon": 0.0}, "state": state},
        arm_names=["a", "b"],
    )
    with pytest.warns(UserWarning, match="no event matched"):
        result = replay(source_of(chunks), candidate)
    assert result.estimate.n == 0 and np.isnan(result.estimate.value)
    assert np.isnan(result.running_mean).all()
    assert result.estimate.to_dict()["value"] is None  # JSON has no NaN


def test_replay_rejects_what_it_cannot_evaluate() -> None:
    chunks = env_log(make_env("contextual-linear", seed=0, n_pages=K), 50, seed=1)
    names = chunks[0].arm_names
    qlearning = parse_candidate("qlearning", arm_names=names, n_states=3)
    with pytest.raises(ValueError, match=r"replay evaluates bandit candidates.*sequential"):
        replay(source_of(chunks), qlearning)
    narrow = parse_candidate("linucb", arm_names=names, context_dim=7)
    with pytest.raises(
        ValueError, match=r"context must have shape \(7,\) or \(4, 7\).*got \(13,\)"
    ):
        replay(source_of(chunks), narrow)
    five_arms = parse_candidate("ucb", arm_names="abcde")
    with pytest.raises(ValueError, match="the log has 4 arms"):
        replay(source_of(chunks), five_arms)
    no_context = env_log(make_env("landing-pages", seed=0, n_pages=K), 50, seed=1)
    linucb = parse_candidate("linucb", arm_names=names, context_dim=13)
    with pytest.raises(ValueError, match="LinUCB needs a context"):
        replay(source_of(no_context), linucb)
    ucb = parse_candidate("ucb", arm_names=names)
    with pytest.raises(ValueError, match="no events"):
        replay(source_of([]), ucb)
    with pytest.raises(ValueError, match="bootstrap"):
        replay(source_of(chunks), ucb, bootstrap=-1)
    with pytest.raises(ValueError, match="checkpoints"):
        replay(source_of(chunks), ucb, checkpoints=0)


# -- targets -----------------------------------------------------------------------------------


def test_progressive_target_learns_block_by_block_across_chunks() -> None:
    env = make_env("contextual-linear", seed=1, n_pages=K)
    chunks = env_log(env, 500, seed=2, chunk_size=250)
    policy = make_policy("linucb", n_arms=K, context_dim=13, alpha=0.5, exploration=0.1)
    target = progressive_target(policy, block=100)
    rows = np.concatenate([target(chunk) for chunk in chunks])

    # Reference: before each block, a fresh policy trained on every earlier event.
    X = np.concatenate([c.contexts for c in chunks if c.contexts is not None])
    arms = np.concatenate([c.arms for c in chunks])
    rewards = np.concatenate([c.rewards for c in chunks])
    eligible = np.concatenate([c.eligible for c in chunks])
    starts = [0, 100, 200, 250, 350, 450]  # blocks restart at each chunk
    stops = [*starts[1:], 500]
    for start, stop in zip(starts, stops, strict=True):
        reference = make_policy("linucb", n_arms=K, context_dim=13, alpha=0.5, exploration=0.1)
        for i in range(start):
            reference.learn(Transition(X[i], int(arms[i]), float(rewards[i])))
        expected = reference.batch_probabilities(X[start:stop], eligible[start:stop])
        np.testing.assert_allclose(rows[start:stop], expected, rtol=0, atol=1e-12)
    untrained = policy.batch_probabilities(X, eligible)
    np.testing.assert_array_equal(rows[:100], untrained[:100])
    assert np.abs(rows[100:] - untrained[100:]).max() > 0.5  # later blocks have learned
    assert (
        policy.to_dict()
        == make_policy("linucb", n_arms=K, context_dim=13, alpha=0.5, exploration=0.1).to_dict()
    )  # the policy given was not trained
    with pytest.raises(ValueError, match="block"):
        progressive_target(policy, block=0)


def session_chunk() -> LoggedEvents:
    """Two sessions of a 3-state MDP: state, action, reward, next state (DONE ends one)."""
    states = np.array([0, 1, 2, 0, 2])
    next_states = np.array([1, 2, DONE, 2, DONE])
    arms = np.array([1, 0, 1, 1, 0])
    rewards = np.array([0.0, 0.0, 1.0, 0.0, 2.0])
    (chunk,) = chunks_of(
        arms,
        rewards,
        np.ones((5, 2), dtype=bool),
        None,
        sessions={
            "session_ids": np.array(["s1", "s1", "s1", "s2", "s2"]),
            "steps": np.array([0, 1, 2, 0, 1]),
            "states": states,
            "next_states": next_states,
        },
    )
    return chunk


def test_qlearning_targets_read_the_states_and_learn_the_steps() -> None:
    chunk = session_chunk()
    policy = make_policy("qlearning", n_states=3, n_arms=2, gamma=0.9, alpha=0.5)
    rows = progressive_target(policy, block=1)(chunk)
    reference = QLearning(n_states=3, n_arms=2, gamma=0.9, alpha=0.5)
    assert chunk.states is not None and chunk.next_states is not None
    for i in range(len(chunk)):
        s = int(chunk.states[i])
        np.testing.assert_array_equal(rows[i], reference.probabilities(s, chunk.eligible[i]))
        done = chunk.next_states[i] == DONE
        next_state = None if done else int(chunk.next_states[i])
        reference.update(s, int(chunk.arms[i]), float(chunk.rewards[i]), next_state)
    # Session 2's first step bootstraps from Q(2, 1) = 0.5, learned at the end of session 1.
    assert reference.Q[0, 1] == pytest.approx(0.5 * 0.9 * 0.5)
    np.testing.assert_array_equal(
        fixed_target(reference)(chunk), reference.batch_probabilities(chunk.states, chunk.eligible)
    )
    bandit_log = env_log(make_env("landing-pages", seed=0, n_pages=2), 5, seed=0)
    with pytest.raises(ValueError, match="reads each step's state"):
        fixed_target(reference)(bandit_log[0])


def test_fixed_target_gives_the_policy_probabilities_and_checks_the_arms() -> None:
    env = make_env("page-features", seed=0, n_pages=K)
    (chunk,) = env_log(env, 200, seed=1)
    policy = train_online(make_policy("linucb", n_arms=K, context_dim=78), env, 100, seed=2)
    assert chunk.contexts is not None
    expected = np.stack(
        [policy.probabilities(chunk.contexts[i], chunk.eligible[i]) for i in range(200)]
    )
    np.testing.assert_allclose(fixed_target(policy)(chunk), expected, rtol=0, atol=1e-12)
    with pytest.raises(ValueError, match="the log has 4 arms"):
        fixed_target(make_policy("linucb", n_arms=3, context_dim=78))(chunk)


# -- candidates --------------------------------------------------------------------------------

ARMS = ("a", "b", "c")


def test_a_spec_is_a_learning_candidate() -> None:
    candidate = parse_candidate("linucb:alpha=0.5,label=lin", arm_names=ARMS, context_dim=6)
    assert candidate.label == "lin" and candidate.learning
    policy = candidate.policy
    assert policy.to_dict()["params"] == {
        "n_arms": 3,
        "exploration": 0.0,
        "context_dim": 6,
        "lam": 1.0,
        "delta": 0.05,
        "alpha": 0.5,
        "shared_model": False,
    }
    assert parse_candidate("ucb", arm_names=ARMS).label == "ucb"
    q = parse_candidate("qlearning:gamma=0.5", arm_names=ARMS, n_states=4)
    assert q.policy.to_dict()["params"]["n_states"] == 4


def trained_linucb() -> DiscretePolicy:
    rng = np.random.default_rng(0)
    policy = make_policy("linucb", n_arms=3, context_dim=2, alpha=0.4, exploration=0.1)
    for _ in range(50):
        x = rng.normal(size=2)
        policy.learn(Transition(x, int(rng.integers(3)), float(rng.random())))
    return policy


def test_a_policy_with_state_is_a_fixed_candidate_in_every_form(tmp_path: Path) -> None:
    policy = trained_linucb()
    data = policy.to_dict()
    path = tmp_path / "live-model.json"
    path.write_text(json.dumps(data))
    forms: list[str | dict[str, Any]] = [data, json.dumps(data), str(path)]
    x = np.array([[0.3, -1.0], [1.0, 0.5]])
    eligible = np.ones((2, 3), dtype=bool)
    for form in forms:
        candidate = parse_candidate(form, arm_names=ARMS, context_dim=2)
        assert not candidate.learning
        np.testing.assert_allclose(
            candidate.policy.batch_probabilities(x, eligible),
            policy.batch_probabilities(x, eligible),
            rtol=0,
            atol=1e-12,
        )
    assert parse_candidate(str(path), arm_names=ARMS, context_dim=2).label == "live-model"
    assert parse_candidate(data, arm_names=ARMS, context_dim=2).label.endswith("(fixed)")
    # The same mapping without its state is the configuration: it learns from the log.
    config = {"algorithm": "linucb", "params": {"alpha": 0.4}, "exploration": 0.1, "label": "x"}
    candidate = parse_candidate(config, arm_names=ARMS, context_dim=2)
    assert candidate.learning and candidate.label == "x"
    assert candidate.policy.exploration == 0.1
    fresh = candidate.fresh_policy()
    fresh.learn(Transition([1.0, 0.0], 0, 1.0))
    assert candidate.policy.to_dict() != fresh.to_dict()  # each use has its own copy


def test_qlearning_may_know_more_states_than_the_log_visits() -> None:
    policy = make_policy("qlearning", n_states=10, n_arms=3)
    assert parse_candidate(policy.to_dict(), arm_names=ARMS, n_states=6).policy.n_arms == 3
    with pytest.raises(ValueError, match="knows 4 states but the log visits 6"):
        parse_candidate(
            {"algorithm": "qlearning", "params": {"n_states": 4}}, arm_names=ARMS, n_states=6
        )


LINUCB_STATE = trained_linucb().to_dict()["state"]
BAD_CANDIDATES: dict[str, tuple[str | dict[str, Any], str]] = {
    "unknown algorithm (spec)": ("softmax:tau=1", "unknown algorithm 'softmax'"),
    "unknown algorithm": ({"algorithm": "softmax"}, "unknown algorithm 'softmax'"),
    "unknown parameter (spec)": ("ucb:alpha=1", "ucb has no parameter 'alpha'"),
    "unknown parameter": (
        {"algorithm": "ucb", "params": {"alpha": 1}},
        "ucb has no parameter 'alpha'",
    ),
    "unknown key": ({"algorithm": "ucb", "config": {}}, r"unknown keys \['config'\]"),
    "bad value": ({"algorithm": "linucb", "params": {"alpha": "big"}}, "alpha must be"),
    "bad range": ({"algorithm": "ucb", "exploration": 2.0}, r"exploration must be in \[0, 1\]"),
    "exploration twice": (
        {"algorithm": "ucb", "params": {"exploration": 0.1}, "exploration": 0.2},
        "exploration is given twice",
    ),
    "arms mismatch": ({"algorithm": "ucb", "params": {"n_arms": 4}}, "has 4 arms but the log"),
    "context mismatch": (
        {"algorithm": "linucb", "params": {"context_dim": 3}},
        "context_dim is 3 but the log's contexts have 2",
    ),
    "state shape": (
        {"algorithm": "linucb", "state": {**LINUCB_STATE, "b": [[0.0, 0.0]]}},
        r"'b' has shape \(1, 2\), expected \(3, 2\)",
    ),
    "state field missing": ({"algorithm": "ucb", "state": {"n": [1, 1, 1]}}, "missing:.*sum"),
    "state not finite": (
        {"algorithm": "ucb", "state": {"n": [1, 1, 1], "reward_sum": [0, None, 1]}},
        "finite",
    ),
    "not JSON": ('{"algorithm": "ucb",', "not valid JSON"),
    "JSON array": ("[1, 2]", "must be a JSON object"),
    "missing file": ("/nonexistent/candidate.json", "cannot read candidate file"),
    "qlearning without states": ("qlearning", "needs n_states"),
}


@pytest.mark.parametrize(("given", "message"), BAD_CANDIDATES.values(), ids=list(BAD_CANDIDATES))
def test_bad_candidates_get_clear_errors(given: str | dict[str, Any], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_candidate(given, arm_names=ARMS, context_dim=2)


def test_a_context_free_log_cannot_serve_linucb() -> None:
    with pytest.raises(ValueError, match="linucb needs a context, but the log's events have none"):
        parse_candidate("linucb", arm_names=ARMS)


# -- the paper's claims (slow) -----------------------------------------------------------------


@dataclass(frozen=True)
class Visitors:
    """``contextual-linear`` enumerated: every visitor vector, its probability and the expected
    reward of every page, so logs are drawn fast and values are exact (no Monte Carlo)."""

    env: BanditEnv
    X: FloatArray
    weights: FloatArray
    mu: FloatArray

    @classmethod
    def make(cls, n_pages: int, seed: int) -> Visitors:
        env = make_env("contextual-linear", seed=seed, n_pages=n_pages)
        X, weights = all_visitors()
        mu = np.stack([env.expected_rewards(x) for x in X])
        assert mu.max() <= 1.0  # profits of 1: a reward is Bernoulli(mu), as sample_reward draws
        return cls(env, X, weights, mu)

    def value(self, policy: DiscretePolicy) -> float:
        """The policy's true online value ``E_x sum_a pi(a | x) mu(x, a)``."""
        pi = policy.batch_probabilities(self.X, np.ones(self.mu.shape, dtype=bool))
        return float(self.weights @ (pi * self.mu).sum(axis=1))

    def uniform_log(self, n: int, seed: int) -> list[LoggedEvents]:
        rng = np.random.default_rng(seed)
        visitor = rng.choice(len(self.X), size=n, p=self.weights)
        k = self.mu.shape[1]
        arms = rng.integers(k, size=n)
        rewards = (rng.random(n) < self.mu[visitor, arms]).astype(np.float64)
        return chunks_of(
            arms, rewards, np.ones((n, k), dtype=bool), self.X[visitor], chunk_size=5000
        )


@pytest.mark.slow
@pytest.mark.parametrize("spec", ["linucb:alpha=0.5,exploration=0.1", "epsilon_greedy"])
def test_a_fixed_candidates_replay_interval_covers_its_online_value(spec: str) -> None:
    """Li et al. 2011: on uniformly logged data the replay estimate of a fixed policy is unbiased.

    The candidate is trained online for 300 rounds and then frozen; its true value is exact over
    all 3024 visitor vectors. Each of 200 logs of 5000 uniformly random events (about 1000
    matches) gives a 95% interval. The number that cover the truth is Binomial(200, 0.95):
    standard error sqrt(0.95 * 0.05 / 200) = 0.015 as a rate, so [0.88, 0.99] is 4.6 standard
    errors below and 2.6 above the nominal 0.95: a correct replay fails it by chance in well
    under one run in a thousand, while intervals a third too narrow (coverage ~0.84) fail. A
    bias too small to move the coverage is caught by the mean error over the 200 logs.
    """
    K5, seeds = 5, range(200)
    visitors = Visitors.make(n_pages=K5, seed=3)
    d = visitors.X.shape[1]
    names = tuple("abcde")
    policy = parse_candidate(spec, arm_names=names, context_dim=d).fresh_policy()
    train_online(policy, visitors.env, rounds=300, seed=0)
    candidate = parse_candidate(policy.to_dict(), arm_names=names, context_dim=d)
    truth = visitors.value(candidate.policy)
    results = [
        replay(source_of(visitors.uniform_log(5000, 1000 + s)), candidate, seed=s, bootstrap=100)
        for s in seeds
    ]
    coverage = np.mean([r.estimate.covers(truth) for r in results])
    bootstrap_coverage = np.mean([r.estimate.covers(truth, bootstrap=True) for r in results])
    errors = np.array([r.estimate.value - truth for r in results])
    print(
        f"{spec}: truth {truth:.4f}, coverage {coverage:.3f} (bootstrap "
        f"{bootstrap_coverage:.3f}), mean error {errors.mean():+.5f} ± "
        f"{errors.std() / np.sqrt(len(errors)):.5f}"
    )
    assert 0.88 <= coverage <= 0.99
    assert 0.88 <= bootstrap_coverage <= 0.99
    # Unbiased: the mean error over 200 logs is within 3 of its standard errors of zero.
    assert abs(errors.mean()) < 3 * errors.std() / np.sqrt(len(errors))
    # And the candidate is told apart from the uniform logging policy by far more than that.
    uniform_value = float(visitors.weights @ visitors.mu.mean(axis=1))
    assert abs(truth - uniform_value) > 10 * errors.std() / np.sqrt(len(errors))


def online_mean_rewards(spec: str, visitors: Visitors, horizon: int, seed: int) -> FloatArray:
    """The mean reward of the first ``t`` rounds of ``spec`` run online, for t = 1..horizon."""
    names = tuple("abcdefghij"[: visitors.mu.shape[1]])
    d = visitors.X.shape[1]
    policy = parse_candidate(spec, arm_names=names, context_dim=d).fresh_policy()
    rng = np.random.default_rng(seed)
    rewards = np.empty(horizon)
    for t in range(horizon):
        x = visitors.env.sample_context(rng)
        arm = policy.select(x, rng).arm
        rewards[t] = visitors.env.sample_reward(x, arm, rng)
        policy.learn(Transition(x, arm, rewards[t]))
    means: FloatArray = np.cumsum(rewards) / np.arange(1, horizon + 1)
    return means


@pytest.mark.slow
def test_a_learning_candidates_replay_curve_tracks_its_online_learning_curve() -> None:
    """Li et al. 2011, Theorem 1: with uniform logging, the history replay builds from its
    ``t`` matched events has the distribution of ``t`` online rounds of the candidate. So the
    replay running mean after ``t`` matches and the online mean reward after ``t`` rounds have
    the same expectation at every ``t``.

    40 seeds: LinUCB run online for T = 1500 rounds, and replayed on a uniform log of K T = 6000
    events (about T matches). At each checkpoint the per-seed difference (replay running mean
    at ``matched`` minus online mean at ``t = matched``) is averaged over seeds; the tolerance
    is 4 standard errors of that average (estimated from the seeds' spread), and the standard
    error itself must be small (< 0.015), so the check has power: it fails, for instance, if
    replay learned from every logged event instead of the matched ones (the curve would be
    ahead by ~0.05 at 100 matches).
    """
    K4, T, seeds, spec = 4, 1500, range(40), "linucb:alpha=0.5"
    visitors = Visitors.make(n_pages=K4, seed=5)
    names = tuple("abcd")
    candidate = parse_candidate(spec, arm_names=names, context_dim=visitors.X.shape[1])
    differences = []
    curves = []
    for s in seeds:
        online = online_mean_rewards(spec, visitors, T, seed=10_000 + s)
        result: ReplayResult = replay(
            source_of(visitors.uniform_log(K4 * T, seed=20_000 + s)),
            candidate,
            seed=s,
            bootstrap=0,
            checkpoints=15,
        )
        t = np.minimum(result.matched[:14], T)  # the last checkpoint may pass T matches
        differences.append(result.running_mean[:14] - online[t - 1])
        curves.append(result.running_mean[:14])
    gap = np.mean(differences, axis=0)
    se = np.std(differences, axis=0, ddof=1) / np.sqrt(len(differences))
    curve = np.mean(curves, axis=0)
    print("replay - online by checkpoint:", np.round(gap, 4), "se", np.round(se, 4))
    print("replay curve:", np.round(curve, 3))
    assert np.all(se < 0.015)
    assert np.all(np.abs(gap) <= 4 * se)
    # The curve being tracked rises: LinUCB learns, by several times the late tolerances.
    assert curve[-1] - curve[0] > 0.05
