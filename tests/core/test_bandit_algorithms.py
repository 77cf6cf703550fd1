"""Each bandit algorithm computes what the notes say it computes."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from sdm_core.bandits import UCB, ExploreThenCommit, LinUCB, ThompsonSampling
from sdm_core.bandits.etc import default_m
from sdm_core.bandits.linucb import alpha_for

K, D = 3, 4
unit_floats = st.floats(-1.0, 1.0, allow_nan=False, allow_infinity=False)
steps = st.lists(
    st.tuples(st.integers(0, K - 1), arrays(np.float64, (D,), elements=unit_floats), unit_floats),
    max_size=60,
)


def ridge_solution(contexts: list[np.ndarray], rewards: list[float], lam: float) -> np.ndarray:
    """Eq. 5 of the notes: (D^T D + lam I)^-1 D^T c, solved directly."""
    design = np.array(contexts).reshape(-1, D)
    c = np.array(rewards)
    return np.linalg.solve(design.T @ design + lam * np.eye(D), design.T @ c)


@settings(max_examples=200, deadline=None)
@given(steps=steps, lam=st.floats(0.1, 10.0))
def test_linucb_theta_is_the_closed_form_ridge_solution(
    steps: list[tuple[int, np.ndarray, float]], lam: float
) -> None:
    """After any sequence of updates theta_k = A_k^-1 b_k equals Eq. 5 to 1e-9."""
    policy = LinUCB(n_arms=K, context_dim=D, lam=lam)
    for arm, x, reward in steps:
        policy.update(x, arm, reward)
    for k in range(K):
        mine = [(x, r) for arm, x, r in steps if arm == k]
        expected = ridge_solution([x for x, _ in mine], [r for _, r in mine], lam)
        np.testing.assert_allclose(policy.theta[k], expected, rtol=0, atol=1e-9)
        np.testing.assert_allclose(policy.A_inv[k] @ policy.A[k], np.eye(D), atol=1e-9)


def test_linucb_per_arm_contexts_learn_from_the_played_arms_row() -> None:
    policy = LinUCB(n_arms=2, context_dim=2, alpha=0.0)
    contexts = np.array([[1.0, 0.0], [0.0, 1.0]])
    policy.update(contexts, 1, 2.0)  # arm 1 saw x_{t,1} = [0, 1]
    np.testing.assert_allclose(policy.theta[1], [0.0, 1.0])  # (I + e2 e2^T)^-1 2 e2 = e2
    np.testing.assert_allclose(policy.theta[0], [0.0, 0.0])
    np.testing.assert_allclose(policy.upper_bounds(contexts), [0.0, 1.0])


@settings(max_examples=100, deadline=None)
@given(steps=steps, lam=st.floats(0.1, 10.0))
def test_shared_model_linucb_is_one_ridge_regression_over_every_played_row(
    steps: list[tuple[int, np.ndarray, float]], lam: float
) -> None:
    """With shared_model, every arm's played row x_{t,a} feeds one Eq. 5 solution."""
    policy = LinUCB(n_arms=K, context_dim=D, lam=lam, shared_model=True)
    for arm, x, reward in steps:
        rows = np.tile(x, (K, 1)) * (1.0 + np.arange(K))[:, None]  # x_{t,k} = (k + 1) x
        policy.update(rows, arm, reward)
    played = [x * (1.0 + arm) for arm, x, _ in steps]
    expected = ridge_solution(played, [r for _, _, r in steps], lam)
    assert policy.theta.shape == (1, D)
    np.testing.assert_allclose(policy.theta[0], expected, rtol=0, atol=1e-8)


def test_shared_model_linucb_carries_what_it_learned_to_an_arm_never_played() -> None:
    """An action's features, not its index, earn it its score: arm 2 was never played, but it
    has the feature that paid on arm 0, so it outranks arm 1."""
    policy = LinUCB(n_arms=3, context_dim=2, alpha=0.0, shared_model=True)
    rows = np.array([[1.0, 0.0], [0.0, 1.0], [1.0, 0.0]])
    for _ in range(20):
        policy.update(rows, 0, 1.0)
        policy.update(rows, 1, 0.0)
    bounds = policy.upper_bounds(rows)
    assert bounds[2] == pytest.approx(bounds[0]) and bounds[2] > bounds[1] + 0.5


def test_linucb_upper_bound_is_mean_plus_alpha_width() -> None:
    rng = np.random.default_rng(0)
    policy = LinUCB(n_arms=K, context_dim=D, delta=0.1)
    for _ in range(30):
        policy.update(rng.normal(size=D), int(rng.integers(K)), float(rng.normal()))
    x = rng.normal(size=D)
    assert policy.alpha == pytest.approx(1 + math.sqrt(math.log(2 / 0.1) / 2))
    expected = [
        policy.theta[k] @ x + alpha_for(0.1) * math.sqrt(x @ np.linalg.inv(policy.A[k]) @ x)
        for k in range(K)
    ]
    np.testing.assert_allclose(policy.upper_bounds(x), expected, rtol=1e-10)


def test_ucb_bonus_uses_delta_one_over_t_squared() -> None:
    policy = UCB(n_arms=2)
    for arm, reward in [(0, 1.0), (0, 0.0), (1, 1.0)]:
        policy.update(None, arm, reward)
    t = 4  # the round being decided; delta = 1/t^2 so log(1/delta) = 2 log t
    expected = [0.5 + math.sqrt(2 * 2 * math.log(t) / 2), 1.0 + math.sqrt(2 * 2 * math.log(t))]
    np.testing.assert_allclose(policy.upper_bounds(), expected)
    fixed = UCB(n_arms=2, delta=0.05)
    fixed.update(None, 0, 1.0)
    assert fixed.upper_bounds()[0] == pytest.approx(1.0 + math.sqrt(2 * math.log(20)))
    assert fixed.upper_bounds()[1] == math.inf  # unplayed arms come first


def test_etc_explores_each_arm_m_times_then_commits_to_the_empirical_best() -> None:
    assert default_m(horizon=1000, n_arms=4) == 100  # T^(2/3) = 100
    assert default_m(horizon=20, n_arms=10) == 2  # capped so that mK <= T
    policy = ExploreThenCommit(n_arms=3, m=4)
    rng = np.random.default_rng(0)
    means = [0.3, 0.7, 0.5]
    plays = []
    for _ in range(12):
        arm = policy.select(None, rng).arm
        plays.append(arm)
        policy.update(None, arm, means[arm])
    assert sorted(plays) == [0] * 4 + [1] * 4 + [2] * 4  # exploration: m pulls of each arm
    assert policy.probabilities().tolist() == [0.0, 1.0, 0.0]  # then commit
    assert policy.probabilities(eligible=[True, False, True]).tolist() == [0.0, 0.0, 1.0]


def test_gaussian_thompson_probabilities_match_the_closed_form() -> None:
    """For two arms P(mu_0 > mu_1) = Phi((m0 - m1) / sqrt(v0 + v1)) under normal posteriors.

    With 40,000 draws the Monte Carlo estimate has standard error <= 0.0025; 5 of them bound it.
    """
    policy = ThompsonSampling(n_arms=2, likelihood="gaussian", n_draws=40_000, sigma=2.0)
    for arm, reward in [(0, 1.0), (0, 0.4), (1, 0.1), (0, 0.8), (1, 0.9), (1, -0.2)]:
        policy.update(None, arm, reward)
    precision = 1 / policy.sigma0**2 + policy.n / policy.sigma**2
    mean = (policy.mu0 / policy.sigma0**2 + policy.reward_sum / policy.sigma**2) / precision
    z = (mean[0] - mean[1]) / math.sqrt((1 / precision).sum())
    expected = 0.5 * (1 + math.erf(z / math.sqrt(2)))
    assert policy.probabilities()[0] == pytest.approx(expected, abs=5 * 0.0025)


def test_bernoulli_thompson_probabilities_match_numerical_integration() -> None:
    """P(theta_0 > theta_1) for Beta posteriors, integrated on a fine grid; 5 MC standard errors."""
    policy = ThompsonSampling(n_arms=2, n_draws=40_000)
    for arm, reward in [(0, 1.0), (0, 1.0), (0, 0.0), (1, 1.0), (1, 0.0), (1, 0.0)]:
        policy.update(None, arm, reward)
    grid = np.linspace(0, 1, 200_001)
    density_0 = grid**2 * (1 - grid) ** 1 * 12  # Beta(3, 2)
    cdf_1 = 1 - (1 - grid) ** 3 * (1 + 3 * grid)  # Beta(2, 3) CDF
    expected = float(np.trapezoid(density_0 * cdf_1, grid))
    assert policy.probabilities()[0] == pytest.approx(expected, abs=5 * 0.0025)


def test_thompson_probabilities_depend_only_on_the_state() -> None:
    first, second = ThompsonSampling(n_arms=3), ThompsonSampling(n_arms=3)
    for policy in (first, second):
        for arm, reward in [(0, 1.0), (1, 0.0), (2, 1.0)]:
            policy.update(None, arm, reward)
    assert first.probabilities().tolist() == second.probabilities().tolist()
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        first.update(None, 0, 2.0)
