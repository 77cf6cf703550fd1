"""The estimators Open Bandit Pipeline's users reach for: clipped IPS, SNDR, Switch-DR and DR with
optimistic shrinkage, each against a plain NumPy expression of its formula, their data-driven
``lambda`` against NumPy versions of OBP's SLOPE and MSE tuning, and how they are named.
(Their interval coverage is checked with the others' in tests/core/test_ope_estimators.py.)"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
import pytest

from sdm_core.learner import FloatArray
from sdm_core.ope.bandit import estimate_bandit
from sdm_core.ope.estimators import (
    CLIP_LAMBDAS,
    SHRINKAGE_LAMBDAS,
    SWITCH_LAMBDAS,
    ClippedIPS,
    DRos,
    SwitchDR,
    TunedEstimator,
    parse_estimator,
    parse_estimators,
    split_estimators,
    student_t_quantile,
)
from sdm_core.ope.logs import LoggedEvents
from sdm_core.ope.reward_model import SuppliedPredictions
from tests.core.test_ope_estimators import log_of, once, rows_target

Z = 1.959963984540054
N = 4000


def case(
    seed: int = 0, bias: float = 0.0, concentration: float = 0.3, floor: float = 0.1
) -> tuple[LoggedEvents, FloatArray, FloatArray]:
    """A log whose logging policy is far from the target (with ``floor`` 0.1, weights up to 40),
    supplied reward predictions ``q`` (an arm column, so NumPy knows them exactly; ``bias`` away
    from the truth) and the target's rows (the more concentrated, the larger the weights)."""
    rng = np.random.default_rng(seed)
    K = 4
    logger = rng.dirichlet(np.full(K, 0.7), size=N) * (1 - floor) + floor / K
    arms = (rng.random(N)[:, None] > np.cumsum(logger, axis=1)).sum(axis=1).clip(max=K - 1)
    rewards = (rng.random(N) < 0.2 + 0.1 * arms).astype(float)
    q = 0.2 + 0.1 * np.arange(K) + bias + rng.normal(0.0, 0.05, size=(N, K))
    log = log_of(arms, logger[np.arange(N), arms], rewards, probabilities=logger)
    log = LoggedEvents(**{**log.__dict__, "arm_columns": {"q": q}})
    pi = rng.dirichlet(np.full(K, concentration), size=N)
    return log, pi, q


def numpy_terms(log: LoggedEvents, pi: FloatArray, q: FloatArray) -> dict[str, FloatArray]:
    rows = np.arange(len(log))
    w = pi[rows, log.arms] / log.propensities
    return {
        "w": w,
        "r": log.rewards,
        "dm": (pi * q).sum(axis=1),
        "e": log.rewards - q[rows, log.arms],
    }


def numpy_estimate(name: str, lam: float, t: dict[str, FloatArray]) -> tuple[float, FloatArray]:
    """The estimate and its per-event contributions (the influence function for SNDR),
    straight from the definitions (OBP's ``_estimate_round_rewards``)."""
    w, r, dm, e = t["w"], t["r"], t["dm"], t["e"]
    if name == "clipped_ips":
        c = np.minimum(w, lam) * r
    elif name == "switch_dr":
        c = dm + (w <= lam) * w * e
    elif name == "dr_os":
        shrunk = w if lam == math.inf else (lam * w / (w**2 + lam) if lam else 0.0 * w)
        c = dm + shrunk * e
    else:  # sndr: mean(dm) + sum(w e) / sum(w), its contributions by the delta method
        value = dm.mean() + (w * e).sum() / w.sum()
        correction = (w * e).sum() / w.sum()
        return float(value), dm + (w * e - correction * w) / w.mean()
    return float(c.mean()), c


@pytest.mark.parametrize(
    ("spec", "name", "lam"),
    [
        ("clipped_ips:lambda=3", "clipped_ips", 3.0),
        ("clipped_ips:lambda=inf", "clipped_ips", math.inf),
        ("sndr", "sndr", math.nan),
        ("switch_dr:lambda=3", "switch_dr", 3.0),
        ("switch_dr:lambda=0", "switch_dr", 0.0),
        ("dr_os:lambda=5", "dr_os", 5.0),
        ("dr_os:lambda=0", "dr_os", 0.0),
        ("dr_os:lambda=inf", "dr_os", math.inf),
    ],
)
def test_each_new_estimator_is_its_numpy_formula(spec: str, name: str, lam: float) -> None:
    log, pi, q = case()
    result = estimate_bandit(
        lambda: [log], rows_target(pi), [spec], reward_model=SuppliedPredictions("q"), bootstrap=0
    )[spec]
    value, contributions = numpy_estimate(name, lam, numpy_terms(log, pi, q))
    half = Z * contributions.std(ddof=1) / math.sqrt(N)
    assert result.value == pytest.approx(value, rel=1e-12, abs=1e-12)
    assert result.normal_ci == pytest.approx((value - half, value + half), rel=1e-12, abs=1e-12)
    assert result.n == N
    if name != "sndr":  # what it makes of the weights is its diagnostic
        assert result.diagnostics["lambda"] == lam


def test_the_extremes_of_lambda_are_the_estimators_they_interpolate() -> None:
    """lambda = inf leaves every weight whole (IPS, DR); lambda = 0 leaves none (DM)."""
    log, pi, _ = case(1)
    specs = ["ips", "dr", "dm", "clipped_ips:lambda=inf", "switch_dr:lambda=inf"]
    specs += ["dr_os:lambda=inf", "switch_dr:lambda=0", "dr_os:lambda=0"]
    found = estimate_bandit(
        lambda: [log], rows_target(pi), specs, reward_model=SuppliedPredictions("q"), bootstrap=50
    )
    for tuned, plain in [
        ("clipped_ips:lambda=inf", "ips"),
        ("switch_dr:lambda=inf", "dr"),
        ("dr_os:lambda=inf", "dr"),
        ("switch_dr:lambda=0", "dm"),
        ("dr_os:lambda=0", "dm"),
    ]:
        assert found[tuned].value == pytest.approx(found[plain].value, rel=1e-12)
        assert found[tuned].normal_ci == pytest.approx(found[plain].normal_ci, rel=1e-12)
        assert found[tuned].bootstrap_ci == pytest.approx(found[plain].bootstrap_ci, rel=1e-12)


# -- OBP's data-driven choice of lambda, in NumPy ----------------------------------------------


def obp_slope(contributions: list[FloatArray], delta: float) -> int:
    """OBP's ``_tune_hyperparam_with_slope`` (SLOPE++), on each candidate's round rewards."""
    n = len(contributions[0])
    theta = [float(c.mean()) for c in contributions]
    cnf = [
        float(np.sqrt(np.var(c) / (n - 1)) * student_t_quantile(1.0 - delta, n - 1))
        for c in contributions
    ]
    C = np.sqrt(6) - 1
    kept_theta: list[float] = []
    kept_cnf: list[float] = []
    order = np.argsort(cnf)[::-1]
    for i, idx in enumerate(order):
        if (
            kept_theta
            and not (
                np.abs(np.array(kept_theta) - theta[idx]) <= cnf[idx] + C * np.array(kept_cnf)
            ).all()
        ):
            return int(order[i - 1])
        kept_theta.append(theta[idx])
        kept_cnf.append(cnf[idx])
    return int(order[-1])


def obp_mse(
    contributions: list[FloatArray],
    w: FloatArray,
    modified: list[FloatArray],
    target: FloatArray,
    delta: float,
) -> int:
    """OBP's ``_tune_hyperparam_with_mse`` with ``use_bias_upper_bound=True``."""
    n = len(w)
    scores = []
    for c, w_hat in zip(contributions, modified, strict=True):
        bias = np.abs(((w - w_hat) * target).mean())
        bias += np.sqrt(2 * (w**2).mean() * np.log(2 / delta) / n)
        bias += 2 * w.max() * np.log(2 / delta) / (3 * n)
        scores.append(np.var(c) / n + bias**2)
    return int(np.argmin(scores))


def modified_weights(name: str, w: FloatArray, lam: float) -> FloatArray:
    if name == "clipped_ips":
        return np.minimum(w, lam)
    if name == "switch_dr":
        return w * (w <= lam)
    if lam == math.inf:
        return w
    return lam * w / (w**2 + lam) if lam else np.zeros_like(w)


@pytest.mark.parametrize("tuning", ["slope", "mse"])
@pytest.mark.parametrize(
    ("name", "lambdas"),
    [("clipped_ips", CLIP_LAMBDAS), ("switch_dr", SWITCH_LAMBDAS), ("dr_os", SHRINKAGE_LAMBDAS)],
)
def test_a_data_driven_lambda_is_the_one_obps_tuning_chooses(
    name: str, lambdas: tuple[float, ...], tuning: str
) -> None:
    """The choice among every candidate, made from the one pass's columns, is the one OBP's
    procedure makes on the whole arrays; on logs whose reward predictions are more or less
    biased, so that the choices differ."""
    chosen = set()
    settings = [(0, 0.0, 0.3, 0.1), (1, 0.15, 3.0, 0.5), (2, -0.3, 0.05, 0.02), (3, 0.6, 1.0, 0.9)]
    settings.append((7, 0.0, 0.1, 0.004))  # accurate predictions, huge weights: shrink them all
    for seed, bias, concentration, floor in settings:
        log, pi, q = case(seed, bias, concentration, floor)
        spec = f"{name}:tuning={tuning}"
        result = estimate_bandit(
            once(log),
            rows_target(pi),
            [spec],
            reward_model=SuppliedPredictions("q"),
            bootstrap=0,
        )
        t = numpy_terms(log, pi, q)
        contributions = [numpy_estimate(name, lam, t)[1] for lam in lambdas]
        if tuning == "slope":
            best = obp_slope(contributions, delta=0.1)
        else:
            modified = [modified_weights(name, t["w"], lam) for lam in lambdas]
            target = t["r"] if name == "clipped_ips" else t["e"]
            best = obp_mse(contributions, t["w"], modified, target, delta=0.1)
        estimate = result[parse_estimator(spec).spec]
        assert estimate.diagnostics["lambda"] == lambdas[best]
        assert estimate.value == pytest.approx(contributions[best].mean(), rel=1e-12)
        modified_share = np.mean(modified_weights(name, t["w"], lambdas[best]) != t["w"])
        assert estimate.diagnostics["modified_share"] == pytest.approx(modified_share)
        chosen.add(lambdas[best])
    assert len(chosen) > 1, chosen  # the logs do not all lead to one lambda


def test_student_t_quantiles_match_the_tables() -> None:
    """Quantiles of Student's t (Abramowitz and Stegun, Table 26.10) to 3 decimals."""
    table = {(0.9, 5): 1.476, (0.9, 20): 1.325, (0.95, 10): 1.812, (0.975, 30): 2.042}
    for (p, dof), value in table.items():
        assert student_t_quantile(p, dof) == pytest.approx(value, abs=1e-3)
    assert student_t_quantile(0.9, 10**7) == pytest.approx(1.2815516, abs=1e-6)


def test_estimators_are_named_and_parsed_as_specs() -> None:
    assert parse_estimator("switch_dr").spec == "switch_dr"
    assert parse_estimator("switch_dr:lambda=auto,tuning=mse").spec == "switch_dr"
    assert parse_estimator("dr_os:lambda=100.0").spec == "dr_os:lambda=100"
    assert parse_estimator("clipped_ips:tuning=slope,delta=0.05").spec == (
        "clipped_ips:tuning=slope,delta=0.05"
    )
    grid = parse_estimator("clipped_ips:lambdas=1/10/inf")
    assert isinstance(grid, TunedEstimator) and grid.candidates == (1.0, 10.0, math.inf)
    assert SwitchDR(lambda_=2.0) == parse_estimator("switch_dr:lambda=2")
    assert isinstance(parse_estimator(DRos()), DRos) and ClippedIPS().tuning == "mse"
    # one option's comma-separated list: a key=value item goes with the spec before it
    text = "ips,switch_dr:lambda=auto,tuning=slope,dr,dr_os:lambda=10"
    expected = ["ips", "switch_dr:lambda=auto,tuning=slope", "dr", "dr_os:lambda=10"]
    assert split_estimators(text) == expected
    # the same estimator asked twice is run once
    assert len(parse_estimators(["dr_os", "dr_os:lambda=auto"])) == 1


@pytest.mark.parametrize(
    ("spec", "message"),
    [
        ("switch_dr:lambda=big", "switch_dr.*lambda must be a number or auto, got 'big'"),
        ("switch_dr:lambda=-1", "lambda must be a non-negative number"),
        ("dr_os:tuning=best", "tuning must be 'slope' or 'mse', got 'best'"),
        ("clipped_ips:delta=2", r"delta must be in \(0, 1\)"),
        ("clipped_ips:alpha=1", "clipped_ips.*no parameter 'alpha'.*lambda, lambdas"),
        ("sndr:lambda=1", "'sndr' has no parameters"),
        ("switch_dr:lambda", "is not key=value"),
        ("magic_dr", r"unknown estimator\(s\) \['magic_dr'\]"),
    ],
)
def test_bad_estimator_specs_name_what_is_wrong(spec: str, message: str) -> None:
    with pytest.raises(ValueError, match=message):
        parse_estimator(spec)


def test_the_tuned_estimators_warn_when_lambda_changes_many_weights() -> None:
    log, pi, _ = case(2)
    specs: list[Any] = ["clipped_ips:lambda=1", "clipped_ips:lambda=inf"]
    found = estimate_bandit(
        lambda: [log], rows_target(pi), specs, reward_model=SuppliedPredictions("q"), bootstrap=0
    )
    clipped = found["clipped_ips:lambda=1"]
    assert clipped.diagnostics["modified_share"] > 0.1
    assert any("clips the weights of" in w and "toward 0" in w for w in clipped.warnings)
    assert found["clipped_ips:lambda=inf"].warnings == ()
