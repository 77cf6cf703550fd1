"""The regret runner: policy specs, seeding, regret of notes §2.1 Eq. 2 and its confidence band.

The environments here are tiny ones defined in this file, so the expected regret is known
exactly; the registry's environments are exercised by ``tests/core/test_cli.py``.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import pytest

from sdm_core.bandits import ExploreThenCommit, LinUCB
from sdm_core.bandits.etc import default_m
from sdm_core.envs.base import BanditEnv, FloatArray
from sdm_core.learner import Z_95, Decision, Transition
from sdm_core.simulation import (
    Policy,
    PolicyFactory,
    build_policy,
    compare,
    parse_policy_spec,
    parse_value,
    run_policy,
    simulate,
    summary,
)

MEANS = np.array([0.25, 0.75, 0.5])  # dyadic, so T * gap is exact in floating point


@dataclass
class FixedMeans:
    """A context-free bandit; rewards are the means themselves or Bernoulli draws of them."""

    means: FloatArray = field(default_factory=lambda: MEANS.copy())
    bernoulli: bool = False
    n_arms: int = 3
    context_shape: tuple[int, ...] | None = None

    def sample_context(self, rng: np.random.Generator) -> FloatArray | None:
        return None

    def expected_rewards(self, context: FloatArray | None) -> FloatArray:
        return self.means

    def sample_reward(
        self, context: FloatArray | None, arm: int, rng: np.random.Generator
    ) -> float:
        if self.bernoulli:
            return float(rng.random() < self.means[arm])
        return float(self.means[arm])


@dataclass
class LinearContexts:
    """Gaussian users, linear expected rewards, unit noise; contexts shared or one per arm."""

    per_arm: bool = False
    n_arms: int = 3
    d: int = 2
    theta: FloatArray = field(default_factory=lambda: np.array([[1.0, 0.0], [0.0, 1.0], [-1, 1]]))
    seen: list[FloatArray] = field(default_factory=list)

    @property
    def context_shape(self) -> tuple[int, ...]:
        return (self.n_arms, self.d) if self.per_arm else (self.d,)

    def sample_context(self, rng: np.random.Generator) -> FloatArray:
        x = rng.normal(size=self.context_shape)
        self.seen.append(x)
        return x

    def expected_rewards(self, context: FloatArray | None) -> FloatArray:
        assert context is not None
        mu: FloatArray = (
            np.einsum("kd,kd->k", self.theta, context) if self.per_arm else self.theta @ context
        )
        return mu

    def sample_reward(
        self, context: FloatArray | None, arm: int, rng: np.random.Generator
    ) -> float:
        noise = rng.normal(size=arm + 1)[-1]  # as many draws as the arm's index + 1
        return float(self.expected_rewards(context)[arm] + noise)


@dataclass
class FixedArm:
    """Always plays ``arm``."""

    arm: int

    def select(self, context: FloatArray | None, rng: np.random.Generator) -> Decision:
        return Decision(arm=self.arm, propensity=1.0, probabilities=np.eye(3)[self.arm])

    def learn(self, transition: Transition) -> None:
        pass


@dataclass
class Oracle:
    """Plays the arm with the highest expected reward for each context."""

    env: BanditEnv

    def select(self, context: FloatArray | None, rng: np.random.Generator) -> Decision:
        arm = int(np.argmax(self.env.expected_rewards(context)))
        return Decision(arm=arm, propensity=1.0, probabilities=np.eye(self.env.n_arms)[arm])

    def learn(self, transition: Transition) -> None:
        pass


def always(policy: Policy) -> PolicyFactory:
    """A factory returning ``policy`` for every seed (stateless test policies only)."""
    return lambda rng: policy


# -- policy specs ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("text", "value"),
    [
        ("true", True),
        ("False", False),
        ("3", 3),
        ("-2", -2),
        ("2.5", 2.5),
        ("1e-3", 0.001),
        ("none", None),
        ("gaussian", "gaussian"),
    ],
)
def test_parse_value_types_values(text: str, value: object) -> None:
    parsed = parse_value(text)
    assert parsed == value
    assert type(parsed) is type(value)


def test_spec_values_take_the_hyperparameter_types() -> None:
    spec = parse_policy_spec("thompson:likelihood=gaussian,n_draws=500")
    assert spec.algorithm == "thompson"
    assert spec.params == {"likelihood": "gaussian", "n_draws": 500}
    assert type(spec.params["n_draws"]) is int

    spec = parse_policy_spec("linucb:delta=0.1,lam=2")
    assert spec.params == {"delta": 0.1, "lam": 2.0}
    assert type(spec.params["lam"]) is float  # an integer is a valid number
    assert spec.label == "linucb:delta=0.1,lam=2"  # as written

    spec = parse_policy_spec(" epsilon_greedy : epsilon=0.05 , exploration=0.01 ")
    assert spec.params == {"epsilon": 0.05, "exploration": 0.01}

    spec = parse_policy_spec("etc:m=1e2,label=ETC m=100")
    assert spec.params == {"m": 100}
    assert type(spec.params["m"]) is int
    assert spec.label == "ETC m=100"

    assert parse_policy_spec("ucb:delta=none").params == {"delta": None}
    assert parse_policy_spec("ucb") == parse_policy_spec("ucb:")


def test_spec_text_parses_back_to_the_same_spec() -> None:
    spec = parse_policy_spec("thompson:likelihood=gaussian,n_draws=500,sigma=2")
    assert parse_policy_spec(spec.text()).params == spec.params


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ("", "no algorithm"),
        (":delta=0.1", "no algorithm"),
        ("foo", "unknown algorithm 'foo'; choose one of etc, ucb, linucb"),
        ("ucb:delta", "'delta' is not key=value"),
        ("ucb:=0.1", "has no parameter name"),
        ("ucb:delta=", "parameter 'delta' has no value"),
        ("ucb:delta=0.1,", "'' is not key=value"),
        ("ucb:delta=0.1,delta=0.2", "'delta' is given twice"),
        ("ucb:label=a,label=b", "'label' is given twice"),
        ("ucb:gamma=1", "ucb has no parameter 'gamma'; its parameters: exploration, delta"),
        ("ucb:n_arms=3", "n_arms is taken from the environment"),
        ("linucb:context_dim=3", "context_dim is taken from the environment"),
        ("thompson:n_draws=2.5", "n_draws must be an integer, got '2.5'"),
        ("thompson:likelihood=poisson", "likelihood must be one of bernoulli, gaussian"),
        ("ucb:delta=true", "delta must be a number or none, got 'true'"),
        ("epsilon_greedy:epsilon=high", "epsilon must be a number, got 'high'"),
    ],
)
def test_bad_specs_are_rejected_with_the_reason(text: str, message: str) -> None:
    with pytest.raises(ValueError, match="bad policy spec") as error:
        parse_policy_spec(text)
    assert message in str(error.value)
    assert repr(text) in str(error.value)


# -- building a policy for an environment ------------------------------------------------------


def test_build_policy_fills_in_what_the_environment_knows() -> None:
    assert build_policy("ucb", FixedMeans(), horizon=100).n_arms == 3

    shared = build_policy("linucb:lam=2", LinearContexts(), horizon=100)
    per_arm = build_policy("linucb", LinearContexts(per_arm=True, d=2), horizon=100)
    assert isinstance(shared, LinUCB)
    assert isinstance(per_arm, LinUCB)
    assert (shared.context_dim, shared.lam, per_arm.context_dim) == (2, 2.0, 2)

    etc = build_policy("etc", FixedMeans(), horizon=1000)
    assert isinstance(etc, ExploreThenCommit)
    assert etc.m == default_m(1000, 3)  # m = T^(2/3) of notes §2.1.1
    given = build_policy("etc:m=7", FixedMeans(), horizon=1000)
    assert isinstance(given, ExploreThenCommit)
    assert given.m == 7


def test_build_policy_errors_are_clear() -> None:
    with pytest.raises(ValueError, match=r"linucb needs a context, but the environment has none"):
        build_policy("linucb", FixedMeans(), horizon=100)
    with pytest.raises(ValueError, match=r"policy 'epsilon_greedy:epsilon=2'.*epsilon must be in"):
        build_policy("epsilon_greedy:epsilon=2", FixedMeans(), horizon=100)


# -- the runner --------------------------------------------------------------------------------


def test_best_arm_has_zero_regret_and_a_worse_arm_t_times_its_gap() -> None:
    env, horizon = FixedMeans(), 300
    best = run_policy(env, always(FixedArm(1)), horizon, range(3), label="best")
    worse = run_policy(env, always(FixedArm(2)), horizon, range(3), label="worse")
    assert not best.cumulative_regret.any()
    gap = MEANS.max() - MEANS[2]
    expected = gap * np.arange(1, horizon + 1)
    np.testing.assert_array_equal(worse.cumulative_regret, np.tile(expected, (3, 1)))
    assert worse.final_regret == horizon * gap
    assert worse.mean_reward_per_round == MEANS[2]
    np.testing.assert_array_equal(worse.total_reward, horizon * MEANS[2])


def test_regret_is_eq2_on_the_seed_context_stream() -> None:
    """Regret uses each user's own best arm: the oracle has none, a fixed arm the exact sum."""
    env, horizon, seeds = LinearContexts(), 200, (4, 9)
    oracle = run_policy(env, always(Oracle(env)), horizon, seeds, label="oracle")
    assert not oracle.cumulative_regret.any()
    fixed = run_policy(env, always(FixedArm(0)), horizon, seeds, label="arm 0")
    for row, seed in zip(fixed.cumulative_regret, seeds, strict=True):
        context_rng = np.random.default_rng(seed).spawn(3)[0]  # the documented user stream
        mu = np.array(
            [env.expected_rewards(env.sample_context(context_rng)) for _ in range(horizon)]
        )
        np.testing.assert_allclose(row, np.cumsum(mu.max(axis=1) - mu[:, 0]), rtol=1e-12)


@pytest.mark.parametrize(
    ("env", "specs"),
    [
        (FixedMeans(bernoulli=True), ["ucb", "thompson:n_draws=100", "epsilon_greedy", "etc"]),
        (LinearContexts(), ["linucb", "epsilon_greedy:epsilon=0.2"]),
        (LinearContexts(per_arm=True), ["linucb:delta=0.5"]),
    ],
    ids=["bernoulli", "shared-context", "per-arm-context"],
)
def test_regret_is_non_negative_and_non_decreasing(env: BanditEnv, specs: list[str]) -> None:
    for result in compare(env, specs, horizon=300, seeds=range(3)):
        curves = result.cumulative_regret
        assert curves.shape == (3, 300)
        assert np.all(curves[:, 0] >= 0.0)
        assert np.all(np.diff(curves, axis=1) >= 0.0)
        assert curves[:, -1].max() > 0.0  # learning is not free: the check is not vacuous


def test_same_seeds_reproduce_the_curves_and_other_seeds_differ() -> None:
    env = FixedMeans(bernoulli=True)
    specs = ["ucb", "thompson:n_draws=100", "epsilon_greedy:epsilon=0.3"]
    first = compare(env, specs, horizon=300, seeds=[0, 1, 2])
    again = compare(env, specs, horizon=300, seeds=[0, 1, 2])
    other = compare(env, specs, horizon=300, seeds=[3, 4, 5])
    for a, b, c in zip(first, again, other, strict=True):
        np.testing.assert_array_equal(a.cumulative_regret, b.cumulative_regret)
        np.testing.assert_array_equal(a.total_reward, b.total_reward)
        assert not np.array_equal(a.cumulative_regret, c.cumulative_regret)
        assert not np.array_equal(a.cumulative_regret[0], a.cumulative_regret[1])  # seeds differ


def test_policies_compared_on_the_same_seeds_meet_the_same_users() -> None:
    """Users come from their own stream, whatever the policies play and draw."""
    env = LinearContexts()
    simulate(env, "linucb", horizon=50, seeds=[0, 1])
    seen_by_linucb, env.seen = env.seen, []
    simulate(env, "epsilon_greedy:epsilon=0.5", horizon=50, seeds=[0, 1])
    np.testing.assert_array_equal(np.array(seen_by_linucb), np.array(env.seen))


def test_confidence_band_contains_the_mean_and_shrinks_with_more_seeds() -> None:
    """The band is mean +- 1.96 sd / sqrt(N): 16 times the seeds, about a quarter the width."""
    env, uniform = FixedMeans(bernoulli=True), "epsilon_greedy:epsilon=1"  # iid regret per seed
    few = simulate(env, uniform, horizon=200, seeds=range(10))
    many = simulate(env, uniform, horizon=200, seeds=range(160))
    for result in (few, many):
        assert np.all(result.lower <= result.mean)
        assert np.all(result.mean <= result.upper)
        final = result.cumulative_regret[:, -1]
        half_width = Z_95 * final.std(ddof=1) / np.sqrt(result.n_seeds)
        assert result.upper[-1] - result.mean[-1] == pytest.approx(half_width)
        assert result.mean[-1] - result.lower[-1] == pytest.approx(half_width)
        assert result.mean[-1] == pytest.approx(final.mean())
    assert many.half_width[-1] < 0.4 * few.half_width[-1]
    assert np.all(many.half_width[1:] < few.half_width[1:])


def test_one_seed_has_no_band_and_its_summary_says_so() -> None:
    result = simulate(FixedMeans(bernoulli=True), "ucb", horizon=20, seeds=[0])
    assert np.isnan(result.half_width).all()
    figures = summary(result)
    assert figures["final_regret_ci95"] == [None, None]
    assert figures["final_regret_mean"] == result.final_regret


def test_progress_reports_every_round_of_every_seed_and_policy() -> None:
    reported: list[int] = []
    compare(FixedMeans(), ["ucb", "etc"], horizon=1234, seeds=range(3), progress=reported.append)
    assert sum(reported) == 2 * 3 * 1234
    assert max(reported) <= 500  # reported along the way, not only at the end


@pytest.mark.parametrize(
    ("call", "message"),
    [
        (lambda: simulate(FixedMeans(), "ucb", horizon=0, seeds=[0]), "horizon must be"),
        (lambda: simulate(FixedMeans(), "ucb", horizon=10, seeds=[]), "at least one seed"),
        (lambda: simulate(FixedMeans(), "ucb", horizon=10, seeds=[-1]), "non-negative"),
        (lambda: simulate(FixedMeans(), "ucb", horizon=10, seeds=[1, 1]), "distinct"),
        (lambda: compare(FixedMeans(), ["ucb", "ucb"], 10, [0]), "two policies are labelled"),
        (lambda: compare(FixedMeans(), ["ucb", "linucb"], 10, [0]), "linucb needs a context"),
    ],
)
def test_bad_runs_are_rejected_before_running(call: Callable[[], object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        call()
