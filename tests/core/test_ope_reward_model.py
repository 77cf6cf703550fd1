"""The reward model of DM and the DR family: calibrated on rare rewards (its intercept is never
penalized), pooled over arms with action features, cross-fitted on seeded folds, replaceable by
the user's own predictions, and checked against a constant predictor."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from sdm_core.learner import FloatArray, IntArray
from sdm_core.ope import evaluate_log
from sdm_core.ope.bandit import estimate_bandit
from sdm_core.ope.logs import LoggedEvents
from sdm_core.ope.reward_model import (
    SuppliedPredictions,
    assign_folds,
    fit_reward_model,
)
from sdm_core.ope.targets import FixedDistribution
from tests.core.test_ope_estimators import log_of, rows_target


def sigmoid(z: FloatArray) -> FloatArray:
    result: FloatArray = 1.0 / (1.0 + np.exp(-z))
    return result


class RareClicks:
    """Visitors from a finite population (so every value is exact), 20 pages, clicks at about 1%.

    ``per_arm_contexts=False``: a visitor's 3 features are the context and each page has its
    own logistic model (what the per-arm reward model fits). ``True``: each page's row is the
    visitor's features next to the page's own 2 features, with one logistic model over all
    pages (what the pooled model fits).
    """

    K, M = 20, 400

    def __init__(self, per_arm_contexts: bool, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        K, M = self.K, self.M
        self.visitors = rng.normal(size=(M, 3))
        if per_arm_contexts:
            pages = rng.normal(size=(K, 2))
            self.rows = np.concatenate(
                [np.repeat(self.visitors[:, None], K, 1), np.broadcast_to(pages, (M, K, 2))], 2
            )
            logits = self.rows @ np.array([0.6, -0.4, 0.3, 0.8, -0.5])
        else:
            theta = rng.normal(0.0, 0.5, size=(K, 3))
            logits = self.visitors @ theta.T
            self.rows = self.visitors
        # the intercept that makes the mean click rate under uniform logging 1%
        low, high = -15.0, 0.0
        for _ in range(100):
            middle = (low + high) / 2
            low, high = (middle, high) if sigmoid(logits + middle).mean() < 0.01 else (low, middle)
        self.mu = sigmoid(logits + low)
        self.rate = float(self.mu.mean())
        scores = 3.0 * (self.mu - self.mu.mean(1, keepdims=True)) / self.mu.std()
        self.pi = np.exp(scores) / np.exp(scores).sum(1, keepdims=True)  # favours good pages
        self.truth = float((self.pi * self.mu).sum(1).mean())

    def log(self, n: int, seed: int) -> tuple[LoggedEvents, IntArray]:
        """``n`` uniformly logged events, and who each visitor was."""
        rng = np.random.default_rng(seed)
        who = rng.integers(self.M, size=n)
        arms = rng.integers(self.K, size=n)
        rewards = (rng.random(n) < self.mu[who, arms]).astype(float)
        log = log_of(arms, np.full(n, 1 / self.K), rewards, contexts=self.rows[who], n_arms=self.K)
        return log, who


@pytest.mark.parametrize(
    ("per_arm_contexts", "structure"),
    [(False, "per_arm"), (True, "pooled")],
    ids=["per-arm", "pooled"],
)
def test_on_rare_rewards_the_model_is_calibrated_and_dr_beats_ips(
    per_arm_contexts: bool, structure: str
) -> None:
    """100,000 events with clicks at 1% (about 1,000 of them; 25 per page in each model's
    training folds for the per-arm model).

    - The mean prediction is within 10% of the true rate: the log's own rate is within 3.2% of
      it (one binomial standard error: sqrt(0.01 * 0.99 / 100000) / 0.01), and an unpenalized
      intercept makes the mean prediction on the training folds their mean reward exactly; a
      penalized one would add about ridge * 4.6 / 25 = 18% to every page's rate. That holds even
      with a strong penalty (ridge 100) on the other coefficients.
    - DM's error is within 3 of its standard errors (which include the model's own error): the
      model is well specified, so DM is consistent and its interval near its nominal 95%;
      beyond 3 standard errors happens in 0.3% of logs.
    - DR's interval is no wider than IPS's: the calibrated model removes most of the variance of
      the clicks from DR's correction.
    """
    visitors = RareClicks(per_arm_contexts)
    log, who = visitors.log(100_000, seed=1)
    for ridge in (100.0, 1.0):
        evaluation = evaluate_log(
            log,
            [FixedDistribution("target", visitors.pi[who])],
            ["ips", "dm", "dr"],
            reward_model="logistic",
            structure=structure,  # type: ignore[arg-type]
            ridge=ridge,
            bootstrap=0,
        )
        model = evaluation.figures.reward_model
        assert model is not None and model.model["structure"] == structure
        assert model.mean_prediction == pytest.approx(visitors.rate, rel=0.10), (ridge, model)
        assert model.mean_reward == pytest.approx(visitors.rate, rel=0.10)
    estimates = evaluation.candidates[0].estimates  # with ridge 1
    dm, dr, ips = estimates["dm"], estimates["dr"], estimates["ips"]
    dm_se = (dm.normal_ci[1] - dm.normal_ci[0]) / (2 * 1.96)
    assert abs(dm.value - visitors.truth) < 3 * dm_se, (dm, visitors.truth)
    assert dm.diagnostics["reward_model_se"] > 0
    assert dr.normal_ci[1] - dr.normal_ci[0] <= ips.normal_ci[1] - ips.normal_ci[0], (dr, ips)
    assert model is not None and model.rmse < model.constant_rmse and model.warnings == ()


def test_an_arm_that_never_paid_is_predicted_at_zero_by_its_own_model() -> None:
    """Without a penalty on the intercept an arm whose training rewards are all 0 has its
    optimum at minus infinity: the per-arm logistic model predicts its limit, 0, and the pooled
    one shrinks that arm's offset toward the other arms' rate."""
    rng = np.random.default_rng(3)
    n = 2000
    arms = rng.integers(2, size=n)
    rewards = np.where(arms == 0, (rng.random(n) < 0.3).astype(float), 0.0)
    log = log_of(arms, np.full(n, 0.5), rewards, contexts=rng.normal(size=(n, 2)), n_arms=2)
    per_arm = fit_reward_model(lambda: [log], "logistic").predict(log)
    assert np.all(per_arm[:, 1] == 0.0) and per_arm[:, 0].mean() == pytest.approx(0.3, abs=0.03)
    pooled = fit_reward_model(lambda: [log], "logistic", structure="pooled").predict(log)
    assert np.isfinite(pooled).all() and 0.0 < pooled[:, 1].mean() < pooled[:, 0].mean()


def test_the_pooled_model_learns_from_action_features_and_predicts_a_new_arm() -> None:
    """Per-arm contexts x_{i,a} (a visitor's features and the arm's) with one linear truth: the
    pooled ridge model recovers the shared coefficients, and predicts arm 3, never logged, from
    its features alone, where a per-arm model can only fall back to a constant."""
    rng = np.random.default_rng(4)
    n, K = 6000, 4
    arm_features = rng.normal(size=(K, 2))
    x = np.concatenate(
        [np.repeat(rng.normal(size=(n, 1, 2)), K, 1), np.broadcast_to(arm_features, (n, K, 2))], 2
    )
    theta = np.array([1.0, -0.5, 0.8, 0.3])
    arms = rng.integers(K - 1, size=n)  # arm 3 is never shown
    rewards = x[np.arange(n), arms] @ theta + 0.2 + rng.normal(0.0, 0.1, size=n)
    log = log_of(arms, np.full(n, 1 / 3), rewards, contexts=x, n_arms=K)
    pooled = fit_reward_model(lambda: [log], "ridge", structure="pooled", ridge=1e-3)
    np.testing.assert_allclose(pooled.theta[:, :, :4], np.broadcast_to(theta, (2, K, 4)), atol=0.02)
    q = pooled.predict(log)
    np.testing.assert_allclose(q[:, 3], x[:, 3] @ theta + 0.2, atol=0.05)
    per_arm = fit_reward_model(lambda: [log], "ridge").predict(log)
    assert len(np.unique(per_arm[:, 3])) == 2  # each fold's mean reward, whatever the features


def test_the_folds_are_drawn_from_a_seed() -> None:
    ids = np.array([f"event-{i}" for i in range(10_000)])
    zero, one = assign_folds(ids, 2), assign_folds(ids, 2, seed=1)
    assert np.array_equal(zero, assign_folds(ids, 2, seed=0))  # the same seed, the same folds
    assert 0.3 < np.mean(zero != one) < 0.7  # another seed draws others ...
    for folds in (zero, one, assign_folds(ids, 5, seed=2)):  # ... as balanced
        counts = np.bincount(folds)
        assert counts.min() > 0.9 * counts.mean(), counts
    rng = np.random.default_rng(5)
    n = 3000
    arms = rng.integers(2, size=n)
    log = log_of(arms, np.full(n, 0.5), rng.random(n) + arms, contexts=rng.normal(size=(n, 2)))
    target = np.tile([0.3, 0.7], (n, 1))
    runs = {
        seed: estimate_bandit(lambda: [log], rows_target(target), ["dr"], fold_seed=seed)["dr"]
        for seed in (0, 0, 7)
    }
    same = estimate_bandit(lambda: [log], rows_target(target), ["dr"], fold_seed=0)["dr"]
    assert same.value == runs[0].value
    assert runs[7].value != runs[0].value
    # other folds, the same estimand: well within one standard error of each other
    se = (runs[0].normal_ci[1] - runs[0].normal_ci[0]) / (2 * 1.96)
    assert abs(runs[7].value - runs[0].value) < se


def test_supplied_predictions_are_accepted_wherever_dm_and_dr_are(tmp_path: Path) -> None:
    """The user's own q_hat(x, a) for every event and arm, from Python (an array, a mapping by
    event id, a column of the log) or a side file, gives DM and DR exactly their formulas, and
    the same figures every way it is given."""
    rng = np.random.default_rng(6)
    n, K = 1200, 3
    arms = rng.integers(K, size=n)
    rewards = rng.random(n)
    q = rng.random((n, K))
    pi = rng.dirichlet(np.ones(K), size=n)
    base = log_of(arms, np.full(n, 1 / K), rewards, n_arms=K)
    log = LoggedEvents(**{**base.__dict__, "arm_columns": {"q": q}})
    ids = [str(i) for i in log.event_ids]
    side = tmp_path / "predictions.jsonl"
    side.write_text(
        "".join(
            json.dumps({"event_id": i, "q": row}) + "\n"
            for i, row in zip(ids, q.tolist(), strict=True)
        )
    )
    ways = {
        "array": q,
        "mapping": dict(zip(ids, q.tolist(), strict=True)),
        "column": "column:q",
        "side file": side,
    }
    found = {}
    for way, predictions in ways.items():
        evaluation = evaluate_log(
            log,
            [FixedDistribution("target", pi)],
            ["dm", "dr", "switch_dr:lambda=2"],
            reward_predictions=predictions,  # type: ignore[arg-type]
            bootstrap=50,
        )
        found[way] = evaluation.candidates[0].estimates
        report = evaluation.figures.reward_model
        assert report is not None and not report.held_out and report.model["kind"] == "supplied"
    rows = np.arange(n)
    dm = (pi * q).sum(1)
    dr = dm + pi[rows, arms] * K * (rewards - q[rows, arms])
    for way, estimates in found.items():
        assert estimates["dm"].value == pytest.approx(dm.mean(), rel=1e-12), way
        assert estimates["dr"].value == pytest.approx(dr.mean(), rel=1e-12), way
        assert estimates["dm"].to_dict() == found["array"]["dm"].to_dict(), way
        assert estimates["dr"].to_dict() == found["array"]["dr"].to_dict(), way
    direct = estimate_bandit(
        lambda: [log], rows_target(pi), ["dm", "dr"], reward_model=SuppliedPredictions("q")
    )
    assert direct["dr"].value == pytest.approx(dr.mean(), rel=1e-12)


def test_a_model_no_better_than_a_constant_is_warned_about() -> None:
    """Rewards that nothing explains, 400 events and 20 context features: the per-arm model fits
    noise with 3 x 21 coefficients on about 67 events each, which adds about a third to its
    held-out squared error (p / m for least squares on noise; the penalty takes off a little),
    so it does worse than the constant predictor by far more than chance, and the report says
    so."""
    rng = np.random.default_rng(7)
    n = 400
    arms = rng.integers(3, size=n)
    log = log_of(arms, np.full(n, 1 / 3), rng.random(n), contexts=rng.normal(size=(n, 20)))
    evaluation = evaluate_log(log, [FixedDistribution("t", np.full((n, 3), 1 / 3))], ["dr"])
    report = evaluation.figures.reward_model
    assert report is not None and report.held_out
    assert report.rmse >= report.constant_rmse
    assert any("no better than a constant" in w for w in report.warnings)
    assert math.isclose(report.mean_reward, float(log.rewards.mean()))
