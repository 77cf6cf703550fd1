"""IPS, SNIPS, DM and DR on bandit logs: the formulas by hand, streaming, warnings, bad input, and
(slow) their statistical claims on simulated visitors whose exact expected rewards are known."""

from __future__ import annotations

import math
import tracemalloc
from collections.abc import Callable, Iterator
from functools import cache
from typing import Any

import numpy as np
import pytest

from sdm_core.envs import all_visitors, make_env
from sdm_core.learner import DiscretePolicy, FloatArray, IntArray, Transition
from sdm_core.ope.bandit import estimate_bandit
from sdm_core.ope.estimate import Estimate
from sdm_core.ope.estimators import BANDIT_ESTIMATORS
from sdm_core.ope.logs import LoggedEvents
from sdm_core.ope.reward_model import assign_folds, fit_reward_model
from sdm_core.ope.uncertainty import PoissonBootstrap, StreamingMoments, poisson_weights
from sdm_core.policies import make_policy


def log_of(
    arms: Any,
    propensities: Any,
    rewards: Any,
    *,
    probabilities: Any = None,
    contexts: Any = None,
    eligible: Any = None,
    ids: Any = None,
    n_arms: int | None = None,
) -> LoggedEvents:
    arms = np.asarray(arms, dtype=np.int64)
    n = len(arms)
    K = n_arms or (np.shape(probabilities)[1] if probabilities is not None else arms.max() + 1)
    return LoggedEvents(
        arm_names=tuple(f"arm{k}" for k in range(K)),
        event_ids=np.array([f"e{i}" for i in range(n)] if ids is None else ids, dtype=np.str_),
        timestamps=np.full(n, np.nan),
        arms=arms,
        propensities=np.asarray(propensities, dtype=np.float64),
        rewards=np.asarray(rewards, dtype=np.float64),
        eligible=np.ones((n, K), dtype=bool) if eligible is None else np.asarray(eligible),
        probabilities=None if probabilities is None else np.asarray(probabilities, dtype=float),
        contexts=None if contexts is None else np.asarray(contexts, dtype=np.float64),
    )


def constant_target(row: Any) -> Callable[[LoggedEvents], FloatArray]:
    return lambda chunk: np.tile(np.asarray(row, dtype=np.float64), (len(chunk), 1))


def rows_target(pi: FloatArray) -> Callable[[LoggedEvents], FloatArray]:
    """The target's rows ``pi`` of a log read in order, whatever its chunks."""
    position = [0]

    def target(chunk: LoggedEvents) -> FloatArray:
        rows = pi[position[0] : position[0] + len(chunk)]
        position[0] += len(chunk)
        return rows

    return target


def once(log: LoggedEvents) -> Callable[[], list[LoggedEvents]]:
    """A source that yields ``log`` as one chunk."""
    return lambda: [log]


def chunked(log: LoggedEvents, size: int) -> Callable[[], Iterator[LoggedEvents]]:
    """A source that yields ``log`` in chunks of ``size`` events (views, no concatenation)."""

    def source() -> Iterator[LoggedEvents]:
        for start in range(0, len(log), size):
            columns: dict[str, Any] = {
                name: value[start : start + size] if isinstance(value, np.ndarray) else value
                for name, value in vars(log).items()
            }
            yield LoggedEvents(**columns)

    return source


# -- the definitions, by hand ------------------------------------------------------------------

# Six context-free events, two arms. Their ids put events 1-3 in fold 1 and events 4-6 in fold 0.
HAND_IDS = ["1", "2", "3", "4", "5", "6"]
HAND_LOGGER = [[0.5, 0.5], [0.8, 0.2], [0.25, 0.75]] * 2
HAND_ARMS = [0, 1, 0, 1, 0, 1]
HAND_PROPENSITIES = [0.5, 0.2, 0.25, 0.5, 0.8, 0.75]
HAND_REWARDS = [1.0, 1.0, 0.0, 0.0, 0.0, 1.0]
HAND_TARGET = np.array([[1.0, 0.0], [0.5, 0.5], [0.0, 1.0]] * 2)


def test_the_four_estimators_match_a_hand_computation_of_the_obp_definitions() -> None:
    log = log_of(
        HAND_ARMS, HAND_PROPENSITIES, HAND_REWARDS, probabilities=HAND_LOGGER, ids=HAND_IDS
    )
    assert assign_folds(log.event_ids, 2).tolist() == [1, 1, 1, 0, 0, 0]
    result = estimate_bandit(lambda: [log], rows_target(HAND_TARGET), bootstrap=0)
    # w_i = pi_e(a_i|x_i) / pi_0(a_i|x_i) = 1/0.5, 0.5/0.2, 0/0.25, 0/0.5, 0.5/0.8, 1/0.75
    w = [2.0, 2.5, 0.0, 0.0, 0.625, 4 / 3]
    # IPS: (2 + 2.5 + 4/3) / 6 = 35/36;  SNIPS: (35/6) / (155/24) = 28/31.
    assert result["ips"].value == pytest.approx(35 / 36, rel=1e-12)
    assert result["snips"].value == pytest.approx(28 / 31, rel=1e-12)
    # q_hat, context-free = the per-arm mean reward of the other fold: fold 1 (events 1-3) sees
    # arm 0 -> 0 (event 5), arm 1 -> 1/2 (events 4, 6); fold 0 sees arm 0 -> 1/2 (events 1, 3),
    # arm 1 -> 1 (event 2). DM terms sum_a pi_e(a) q_hat(a): 0, 1/4, 1/2, 1/2, 3/4, 1 -> 1/2.
    assert result["dm"].value == pytest.approx(0.5, rel=1e-12)
    # DR adds w_i (r_i - q_hat(a_i)): 2 (1 - 0), 2.5 (1 - 1/2), 0, 0, 0.625 (0 - 1/2), 4/3 (1 - 1),
    # giving 2, 3/2, 1/2, 1/2, 7/16, 1 -> 95/96.
    assert result["dr"].value == pytest.approx(95 / 96, rel=1e-12)
    ips = result["ips"]
    c = np.array(w) * np.array(HAND_REWARDS)
    half = 1.959963984540054 * c.std(ddof=1) / math.sqrt(6)
    assert ips.normal_ci == pytest.approx((35 / 36 - half, 35 / 36 + half), rel=1e-12)
    assert ips.effective_sample_size == pytest.approx(sum(w) ** 2 / sum(x * x for x in w))
    assert result["dm"].effective_sample_size == 6.0
    assert ips.diagnostics["matched"] == 4 and ips.diagnostics["min_propensity"] == 0.2
    assert ips.diagnostics["max_weight"] == 2.5
    assert ips.diagnostics["mean_weight"] == pytest.approx(155 / 144)
    # held-out residuals r - q_hat(a_i): 1, 1/2, 0, -1, -1/2, 0
    assert result["dr"].diagnostics["reward_model_rmse"] == pytest.approx(math.sqrt(2.5 / 6))
    assert ips.bootstrap_ci is None and [e.estimator for e in result.values()] == list(
        BANDIT_ESTIMATORS
    )


def test_snips_interval_is_the_delta_method() -> None:
    rng = np.random.default_rng(3)
    n = 400
    p = rng.uniform(0.1, 0.9, n)
    log = log_of(np.zeros(n, dtype=int), p, rng.random(n), n_arms=2)  # arm 0, propensity p
    pi = np.column_stack([rng.uniform(0, 1, n), np.zeros(n)])
    pi[:, 1] = 1 - pi[:, 0]
    snips = estimate_bandit(lambda: [log], rows_target(pi), ["snips"], bootstrap=0)["snips"]
    w = pi[:, 0] / p
    value = (w * log.rewards).sum() / w.sum()
    half = 1.959963984540054 * (w * (log.rewards - value) / w.mean()).std(ddof=1) / math.sqrt(n)
    assert snips.value == pytest.approx(value, rel=1e-12)
    assert snips.normal_ci == pytest.approx((value - half, value + half), rel=1e-10)


# -- streaming ---------------------------------------------------------------------------------


def random_log(n: int, seed: int = 0, K: int = 3, d: int = 4) -> tuple[LoggedEvents, FloatArray]:
    """A contextual log with logged probabilities, and a stochastic target's rows."""
    rng = np.random.default_rng(seed)
    logger = rng.dirichlet(np.ones(K), size=n)
    arms = (rng.random(n)[:, None] > np.cumsum(logger, axis=1)).sum(axis=1).clip(max=K - 1)
    x = rng.normal(size=(n, d))
    theta = rng.normal(size=(K, d))
    rewards = (x @ theta.T)[np.arange(n), arms] + rng.normal(size=n)
    log = log_of(
        arms,
        logger[np.arange(n), arms],
        rewards,
        probabilities=logger,
        contexts=x,
        ids=[f"s{seed}-{i}" for i in range(n)],
    )
    return log, rng.dirichlet(np.ones(K), size=n)


def test_any_chunking_gives_the_same_estimates() -> None:
    log, pi = random_log(3000)
    one = estimate_bandit(lambda: [log], rows_target(pi), bootstrap=50, seed=7)
    for size in (7, 1000, 1024, 2999):
        many = estimate_bandit(chunked(log, size), rows_target(pi), bootstrap=50, seed=7)
        for name, estimate in one.items():
            other = many[name]
            assert other.value == pytest.approx(estimate.value, abs=1e-9, rel=0)
            assert other.normal_ci == pytest.approx(estimate.normal_ci, abs=1e-9, rel=0)
            assert estimate.bootstrap_ci is not None and other.bootstrap_ci is not None
            assert other.bootstrap_ci == pytest.approx(estimate.bootstrap_ci, abs=1e-9, rel=0)
            assert other.effective_sample_size == pytest.approx(estimate.effective_sample_size)
            assert other.diagnostics == pytest.approx(estimate.diagnostics, abs=1e-9)


def test_a_log_of_200_chunks_streams_without_concatenating_and_in_flat_memory(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    def no_concat(*args: object) -> None:
        raise AssertionError("the estimators must never concatenate the log")

    monkeypatch.setattr(LoggedEvents, "concat", no_concat)

    def source_of(n_chunks: int) -> Callable[[], Iterator[LoggedEvents]]:
        def source() -> Iterator[LoggedEvents]:  # each chunk made on the fly, then dropped
            for i in range(n_chunks):
                yield random_log(500, seed=i)[0]

        return source

    target = constant_target([0.2, 0.3, 0.5])

    def peak_bytes(n_chunks: int) -> int:
        tracemalloc.start()
        result = estimate_bandit(source_of(n_chunks), target, bootstrap=100)
        peak = tracemalloc.get_traced_memory()[1]
        tracemalloc.stop()
        assert result["dr"].n == 500 * n_chunks
        return peak

    short, long = peak_bytes(20), peak_bytes(200)
    assert long < 1.2 * short, (short, long)  # ten times the events, about the same memory


def test_target_is_called_once_per_chunk_in_order_in_the_final_pass_only() -> None:
    log, _ = random_log(1000)
    log = log_of(log.arms, log.propensities, (log.rewards > 0).astype(float), contexts=log.contexts)
    seen: list[str] = []

    def target(chunk: LoggedEvents) -> FloatArray:
        seen.append(str(chunk.event_ids[0]))
        return np.full((len(chunk), 3), 1 / 3)

    passes: list[int] = []
    estimate_bandit(
        chunked(log, 100), target, reward_model="logistic", progress=passes.append, bootstrap=0
    )
    assert seen == [f"e{start}" for start in range(0, 1000, 100)]
    # a progress report per chunk of every pass: some Newton passes, then the final one
    assert sum(passes) % 1000 == 0 and sum(passes) >= 3000 and set(passes) == {100}


def test_a_policy_learning_as_it_reads_the_log_is_a_valid_target() -> None:
    log, _ = random_log(600)
    policy = make_policy("linucb", n_arms=3, context_dim=4, exploration=0.2)

    def learning(chunk: LoggedEvents) -> FloatArray:
        assert chunk.contexts is not None
        pi = policy.batch_probabilities(chunk.contexts, chunk.eligible)
        for x, arm, reward in zip(chunk.contexts, chunk.arms, chunk.rewards, strict=True):
            policy.learn(Transition(x, int(arm), float(reward)))
        return pi

    result = estimate_bandit(chunked(log, 50), learning, bootstrap=0)
    assert all(math.isfinite(e.value) for e in result.values())


# -- diagnostics and warnings ------------------------------------------------------------------


def test_support_deficiency_is_measured_and_warned_about() -> None:
    rng = np.random.default_rng(0)
    n = 2000
    logger = np.tile([0.5, 0.5, 0.0], (n, 1))  # arm 2 is never logged
    arms = rng.integers(2, size=n)
    log = log_of(arms, np.full(n, 0.5), np.ones(n), probabilities=logger)
    result = estimate_bandit(lambda: [log], constant_target([0.25, 0.25, 0.5]), bootstrap=0)
    for estimate in result.values():
        assert estimate.diagnostics["unsupported_mass"] == pytest.approx(0.5)
        assert any("could not choose" in w and "50%" in w for w in estimate.warnings)
    assert result["ips"].value == pytest.approx(0.5)  # biased: every reward is 1
    # the same deficiency known from eligibility alone (no logged distribution)
    eligible = np.tile([True, True, False], (n, 1))
    log = log_of(arms, np.full(n, 0.5), np.ones(n), eligible=eligible, n_arms=3)
    ips = estimate_bandit(lambda: [log], constant_target([0.5, 0.0, 0.5]), ["ips"])["ips"]
    assert ips.diagnostics["unsupported_mass"] == pytest.approx(0.5) and ips.warnings


def test_a_well_supported_target_gets_no_warnings() -> None:
    log, pi = random_log(3000)
    for estimate in estimate_bandit(lambda: [log], rows_target(pi), bootstrap=0).values():
        assert estimate.warnings == (), estimate.warnings
        assert 0.9 < estimate.diagnostics["mean_weight"] < 1.1


def test_tiny_effective_sample_size_is_warned_about() -> None:
    n = 5000
    rng = np.random.default_rng(1)
    logger = np.tile([0.999, 0.001], (n, 1))
    arms = (rng.random(n) < 0.001).astype(int)
    log = log_of(arms, logger[np.arange(n), arms], rng.random(n), probabilities=logger)
    result = estimate_bandit(lambda: [log], constant_target([0.0, 1.0]), bootstrap=0)
    ips = result["ips"]
    assert ips.effective_sample_size < 30
    assert any("effective sample size" in w for w in ips.warnings)
    assert not any("effective sample size" in w for w in result["dm"].warnings)


def test_wrong_propensities_show_as_a_mean_weight_far_from_1() -> None:
    n = 5000
    rng = np.random.default_rng(2)
    arms = rng.integers(2, size=n)
    # the logger drew uniformly, but the log claims propensity 0.25
    log = log_of(arms, np.full(n, 0.25), rng.random(n), n_arms=2)
    ips = estimate_bandit(lambda: [log], constant_target([0.5, 0.5]), ["ips"])["ips"]
    assert ips.diagnostics["mean_weight"] == pytest.approx(2.0)
    assert any("mean importance weight is 2" in w for w in ips.warnings)


def test_an_empty_log_gives_nan_and_says_so() -> None:
    result = estimate_bandit(lambda: [], constant_target([1.0]))
    for estimate in result.values():
        assert math.isnan(estimate.value) and estimate.n == 0
        assert estimate.warnings == ("The log has no events: there is nothing to estimate from.",)


# -- bad input ---------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("target", "message"),
    [
        (lambda chunk: np.full((len(chunk), 3), 0.5), r"shape \(events, arms\) = \(4, 2\)"),
        (lambda chunk: np.full((len(chunk), 2), 0.6), "sum to 1 over the arms; for event 'e0'"),
        (lambda chunk: np.tile([1.5, -0.5], (len(chunk), 1)), "non-negative"),
        (lambda chunk: np.tile([np.nan, 1.0], (len(chunk), 1)), "non-negative"),
    ],
)
def test_bad_target_probabilities_are_refused(
    target: Callable[[LoggedEvents], FloatArray], message: str
) -> None:
    log = log_of([0, 1, 0, 1], [0.5] * 4, [1.0, 0.0, 1.0, 0.0], n_arms=2)
    with pytest.raises(ValueError, match=message):
        estimate_bandit(lambda: [log], target, ["ips"])


@pytest.mark.parametrize(
    ("kwargs", "message"),
    [
        ({"estimators": ["ips", "magic"]}, r"unknown estimator\(s\) \['magic'\]"),
        ({"estimators": []}, "no estimators"),
        ({"reward_model": "forest"}, "unknown reward model 'forest'"),
        ({"folds": 1}, "folds must be an integer of at least 2"),
        ({"ridge": 0.0}, "ridge must be positive"),
        ({"bootstrap": -1}, "bootstrap must be a non-negative integer"),
    ],
)
def test_bad_parameters_are_refused(kwargs: dict[str, Any], message: str) -> None:
    log = log_of([0, 1], [0.5, 0.5], [1.0, 0.0], n_arms=2)
    with pytest.raises(ValueError, match=message):
        estimate_bandit(lambda: [log], constant_target([0.5, 0.5]), **kwargs)


def test_bad_logs_are_refused() -> None:
    target = constant_target([0.5, 0.5])
    zero = log_of([0, 1], [0.0, 0.5], [1.0, 0.0], n_arms=2)
    with pytest.raises(ValueError, match=r"propensities must lie in \(0, 1\]"):
        estimate_bandit(lambda: [zero], target, ["ips"])
    outside = log_of([0, 1], [0.5, 0.5], [2.0, 0.0], n_arms=2)
    with pytest.raises(ValueError, match="needs rewards in"):
        estimate_bandit(lambda: [outside], target, ["dr"], reward_model="logistic")


# -- the pieces --------------------------------------------------------------------------------


def test_streaming_moments_match_numpy() -> None:
    X = np.random.default_rng(0).normal(loc=1e6, size=(1000, 3))  # a large mean: no cancellation
    moments = StreamingMoments(3)
    for start in range(0, 1000, 37):
        moments.add(X[start : start + 37])
    np.testing.assert_allclose(moments.mean, X.mean(axis=0), rtol=1e-14)
    np.testing.assert_allclose(moments.covariance(), np.cov(X.T), rtol=1e-9, atol=1e-10)


def test_poisson_bootstrap_weights_are_poisson_1_and_do_not_depend_on_the_chunking() -> None:
    keys = np.arange(20_000, dtype=np.uint64)
    X = np.random.default_rng(0).normal(size=(20_000, 2))
    bootstrap = PoissonBootstrap(replicates=100, columns=2, seed=3)
    for start in range(0, 20_000, 3000):
        bootstrap.add(X[start : start + 3000], keys[start : start + 3000])
    once = PoissonBootstrap(replicates=100, columns=2, seed=3)
    reverse = slice(None, None, -1)  # the same units in another order
    once.add(X[reverse], keys[reverse])
    np.testing.assert_array_equal(bootstrap.weights, once.weights)
    np.testing.assert_allclose(bootstrap.sums, once.sums, rtol=1e-12)
    z = poisson_weights(3, keys[:1000], 101)  # 1000 x 101 draws, an odd number of replicates
    np.testing.assert_array_equal(z[:, :100], poisson_weights(3, keys[:1000], 100))
    pmf = [math.exp(-1) / math.factorial(k) for k in range(4)]
    frequencies = [float(np.mean(z == k)) for k in range(4)]
    assert frequencies == pytest.approx(pmf, abs=0.005)
    assert z.mean() == pytest.approx(1.0, abs=0.01) and z.var() == pytest.approx(1.0, abs=0.02)
    # independent across replicates and across units of neighbouring keys
    assert abs(np.corrcoef(z[:, 0], z[:, 1])[0, 1]) < 0.1
    assert abs(np.corrcoef(z[:-1].ravel(), z[1:].ravel())[0, 1]) < 0.02
    other = PoissonBootstrap(replicates=100, columns=2, seed=4)
    other.add(X, keys)
    assert not np.array_equal(other.weights, once.weights)


def test_ridge_reward_model_is_cross_fitted_and_recovers_a_linear_model() -> None:
    rng = np.random.default_rng(5)
    n, K, d = 4000, 3, 2
    x = rng.normal(size=(n, K, d))  # per-arm contexts
    theta = np.array([[1.0, -1.0], [0.5, 2.0], [0.0, 0.0]])
    arms = rng.integers(K, size=n)
    rewards = np.einsum("nd,nd->n", x[np.arange(n), arms], theta[arms]) + 0.3
    log = log_of(arms, np.full(n, 1 / K), rewards, contexts=x, n_arms=K)
    model = fit_reward_model(lambda: [log], "ridge", folds=3, ridge=1e-6)
    assert model.theta.shape == (3, K, d + 1)
    np.testing.assert_allclose(model.theta[..., :d], np.broadcast_to(theta, (3, K, d)), atol=1e-4)
    np.testing.assert_allclose(model.theta[..., d], 0.3, atol=1e-4)
    q = model.predict(log)
    np.testing.assert_allclose(q, np.einsum("nkd,kd->nk", x, theta) + 0.3, atol=1e-3)


def test_logistic_reward_model_solves_the_penalised_likelihood_with_a_free_intercept() -> None:
    """The coefficients are penalized, the intercept is not: at the optimum the intercept's
    score is zero, so the mean prediction on each model's training events is their mean reward
    (what keeps the model calibrated on rare rewards)."""
    rng = np.random.default_rng(6)
    n = 3000
    x = rng.normal(size=(n, 2))
    arms = rng.integers(2, size=n)
    truth = np.array([[2.0, -1.0, 0.5], [-1.0, 1.0, -0.5]])
    logits = np.einsum("nd,nd->n", np.column_stack([x, np.ones(n)]), truth[arms])
    rewards = (rng.random(n) < 1 / (1 + np.exp(-logits))).astype(float)
    log = log_of(arms, np.full(n, 0.5), rewards, contexts=x, n_arms=2)
    model = fit_reward_model(lambda: [log], "logistic", folds=2, ridge=1.0)
    fold = assign_folds(log.event_ids, 2)
    for f in range(2):
        for arm in range(2):
            rows = (fold != f) & (arms == arm)
            phi = np.column_stack([x[rows], np.ones(int(rows.sum()))])
            p = 1 / (1 + np.exp(-phi @ model.theta[f, arm]))
            penalty = np.array([1.0, 1.0, 0.0])  # ridge=1.0 on every coefficient but one
            gradient = phi.T @ (rewards[rows] - p) - penalty * model.theta[f, arm]
            assert np.abs(gradient).max() < 1e-5  # the penalised score is zero: converged
            assert p.mean() == pytest.approx(rewards[rows].mean(), abs=1e-8)
            np.testing.assert_allclose(model.theta[f, arm], truth[arm], atol=0.35)


# -- the statistical claims (slow) -------------------------------------------------------------

K = 4
ENV = make_env("contextual-linear", seed=0, n_pages=K)
VISITORS, VISITOR_WEIGHTS = all_visitors()
#: The exact expected reward of every page for every distinct visitor (linear in the context,
#: so a per-arm ridge model is well specified).
MEANS = np.array([ENV.expected_rewards(x) for x in VISITORS])
LOGGERS = ("uniform", "epsilon-greedy")


@cache
def linucb(
    exploration: float, events: int, seed: int, alpha: float | None = None
) -> DiscretePolicy:
    """LinUCB trained on its own ``events`` (uniformly chosen pages), separate from any log."""
    policy = make_policy(
        "linucb", n_arms=K, context_dim=VISITORS.shape[1], exploration=exploration, alpha=alpha
    )
    rng = np.random.default_rng(seed)
    for i in rng.choice(len(VISITORS), size=events, p=VISITOR_WEIGHTS):
        arm = int(rng.integers(K))
        policy.learn(Transition(VISITORS[i], arm, ENV.sample_reward(VISITORS[i], arm, rng)))
    return policy


def everyone(policy: DiscretePolicy) -> FloatArray:
    """The policy's probabilities for every distinct visitor."""
    return policy.batch_probabilities(VISITORS, np.ones((len(VISITORS), K), dtype=bool))


def logging_probabilities(logger: str) -> FloatArray:
    if logger == "uniform":
        return np.full((len(VISITORS), K), 1 / K)
    # epsilon-greedy: a greedy linear rule fitted on 300 other events, mixed with uniform at 0.3
    return everyone(linucb(0.3, 300, seed=99, alpha=0.0))


def true_value(pi: FloatArray) -> float:
    """E_x sum_a pi(a|x) mu(x, a), exact over the visitor population."""
    return float(VISITOR_WEIGHTS @ (pi * MEANS).sum(axis=1))


def simulated_log(logger: FloatArray, n: int, seed: int) -> tuple[LoggedEvents, IntArray]:
    """``n`` visitors drawn from the population (as ``ENV.sample_context`` draws them), each
    shown a page drawn from ``logger``, rewarded Bernoulli(mu): the log, and each event's row."""
    rng = np.random.default_rng(seed)
    who = rng.choice(len(VISITORS), size=n, p=VISITOR_WEIGHTS)
    p = logger[who]
    arms = (rng.random(n)[:, None] > np.cumsum(p, axis=1)).sum(axis=1).clip(max=K - 1)
    rewards = (rng.random(n) < MEANS[who, arms]).astype(float)
    log = log_of(
        arms,
        p[np.arange(n), arms],
        rewards,
        probabilities=p,
        contexts=VISITORS[who],
        ids=[f"{seed}-{i}" for i in range(n)],
    )
    return log, who


#: The estimators OBP users reach for besides, as a user gets them (a data-driven lambda).
MORE_ESTIMATORS = ("clipped_ips", "sndr", "switch_dr", "dr_os")


def coverage_run(
    logger: str,
    exploration: float,
    seeds: int,
    n: int,
    bootstrap: int = 200,
    estimators: tuple[str, ...] = BANDIT_ESTIMATORS,
) -> dict[str, dict[str, float]]:
    """Each estimator's normal and bootstrap coverage of the truth, mean error and RMSE."""
    target_policy = linucb(exploration, 3000, seed=12345)
    pi = everyone(target_policy)
    truth = true_value(pi)
    logged = logging_probabilities(logger)
    estimates: dict[str, list[Estimate]] = {name: [] for name in estimators}
    for seed in range(seeds):
        log, who = simulated_log(logged, n, seed)
        result = estimate_bandit(once(log), rows_target(pi[who]), estimators, bootstrap=bootstrap)
        for name, estimate in result.items():
            estimates[name].append(estimate)
    summary = {}
    for name, runs in estimates.items():
        errors = np.array([e.value - truth for e in runs])
        summary[name] = {
            "normal": float(np.mean([e.covers(truth) for e in runs])),
            "bootstrap": float(np.mean([e.covers(truth, bootstrap=True) for e in runs]))
            if bootstrap
            else math.nan,
            "bias": float(errors.mean()),
            "bias_se": float(errors.std(ddof=1) / math.sqrt(seeds)),
            "rmse": float(np.sqrt(np.mean(errors**2))),
        }
    return summary


@pytest.mark.slow
@pytest.mark.parametrize("logger", LOGGERS)
@pytest.mark.parametrize("exploration", [0.0, 0.3], ids=["deterministic", "stochastic"])
def test_intervals_cover_the_exact_truth_at_their_nominal_rate(
    logger: str, exploration: float
) -> None:
    """1,000 logs of 1,500 events, the truth exact. The binomial SE of a 95% coverage over 1,000
    logs is sqrt(0.95 * 0.05 / 1000) = 0.007 (0.015 at 200 logs), so [0.88, 0.99] allows for
    sampling noise and the normal approximation's slight undercoverage with skewed importance
    weights (0.93-0.97 measured here), yet fails an interval 25% too narrow (it covers 87%) or
    35% too wide (99.2%). The estimators OBP users reach for besides (clipped IPS, SNDR,
    Switch-DR, DRos, their lambda chosen from the data) are held to the same bounds: the
    data-driven choice keeps the bias small next to the standard error, and where Switch-DR and
    DRos lean on the reward model their intervals include its own error, as DM's do."""
    summary = coverage_run(
        logger, exploration, seeds=1000, n=1500, estimators=(*BANDIT_ESTIMATORS, *MORE_ESTIMATORS)
    )
    for name, figures in summary.items():
        assert 0.88 <= figures["normal"] <= 0.99, (name, summary)
        assert 0.88 <= figures["bootstrap"] <= 0.99, (name, summary)
    for name in ("ips", "dr"):  # unbiased: the mean error is within 3.5 SE of 0
        assert abs(summary[name]["bias"]) < 3.5 * summary[name]["bias_se"], (name, summary)
    # DM's ridge shrinkage biases it a little: a small share of its error, never the bulk
    assert abs(summary["dm"]["bias"]) < 0.5 * summary["dm"]["rmse"], summary
    assert summary["dr"]["rmse"] < summary["ips"]["rmse"], summary


@pytest.mark.slow
def test_ips_and_dr_errors_shrink_like_one_over_root_n() -> None:
    """RMSE over 200 logs at n = 500 and 16 n = 8,000: ratio about sqrt(16) = 4."""
    small = coverage_run("uniform", 0.3, seeds=200, n=500, bootstrap=0)
    large = coverage_run("uniform", 0.3, seeds=200, n=8000, bootstrap=0)
    for name in ("ips", "dr"):
        ratio = small[name]["rmse"] / large[name]["rmse"]
        assert 2.5 <= ratio <= 6.0, (name, ratio)


@pytest.mark.slow
def test_dr_with_a_logistic_reward_model_covers_too() -> None:
    target_policy = linucb(0.3, 3000, seed=12345)
    pi = everyone(target_policy)
    truth = true_value(pi)
    logged = logging_probabilities("epsilon-greedy")
    covered = []
    for seed in range(300):
        log, who = simulated_log(logged, 1500, seed)
        result = estimate_bandit(
            once(log), rows_target(pi[who]), ["dm", "dr"], reward_model="logistic"
        )
        covered.append([result["dm"].covers(truth), result["dr"].covers(truth)])
    dm, dr = np.mean(covered, axis=0)
    assert 0.88 <= dr <= 0.99 and 0.85 <= dm <= 0.99, (dm, dr)
