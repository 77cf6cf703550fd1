"""The simulated users of notes §2: protocol shapes, seeding, exact means, linearity, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sdm_core.envs import (
    BANDIT_ENVS,
    ENVS,
    BanditEnv,
    ContextualVisitors,
    LandingPages,
    PageFeatures,
    all_visitors,
    encode,
    encode_page,
    make_env,
    sample_visitor,
)
from sdm_core.envs.base import FloatArray
from sdm_core.envs.page_features import PAGE_DIM, PAGE_FEATURE_NAMES
from sdm_core.envs.visitors import AGE_RANGE, CONTEXT_DIM, FEATURE_NAMES, daypart

ENV_NAMES = sorted(BANDIT_ENVS)
VISITOR = {"age": 31, "gender": "f", "country": "fr", "hour": 14, "device": "mobile"}


def profits_of(env: BanditEnv) -> FloatArray:
    assert isinstance(env, LandingPages | ContextualVisitors | PageFeatures)
    return env.profits


def fingerprint(env: BanditEnv, n_contexts: int = 10) -> FloatArray:
    """Expected rewards on a fixed stream of contexts: equal streams mean equal instances."""
    rng = np.random.default_rng(123)
    return np.array([env.expected_rewards(env.sample_context(rng)) for _ in range(n_contexts)])


def rollout(env: BanditEnv, seed: int, rounds: int = 30) -> list[tuple[FloatArray | None, float]]:
    rng = np.random.default_rng(seed)
    history = []
    for t in range(rounds):
        context = env.sample_context(rng)
        history.append((context, env.sample_reward(context, t % env.n_arms, rng)))
    return history


# --- the protocol every runner relies on -------------------------------------------------------


@pytest.mark.parametrize("name", ENV_NAMES)
def test_registered_env_has_protocol_shapes(name: str) -> None:
    env = make_env(name, seed=0)
    rng = np.random.default_rng(0)
    assert env.n_arms == 5
    for _ in range(20):
        context = env.sample_context(rng)
        if env.context_shape is None:
            assert context is None
        else:
            assert context is not None
            assert context.shape == env.context_shape
            assert context.dtype == np.float64
        mu = env.expected_rewards(context)
        assert mu.shape == (env.n_arms,)
        assert np.all(np.isfinite(mu))
        assert np.all(mu >= 0.0)
        arm = int(rng.integers(env.n_arms))
        reward = env.sample_reward(context, arm, rng)
        assert isinstance(reward, float)
        assert reward in (0.0, profits_of(env)[arm])


def test_registry_names_are_the_ones_the_runner_uses() -> None:
    assert set(BANDIT_ENVS) == {
        "landing-pages",
        "contextual-linear",
        "contextual-logistic",
        "page-features",
    }
    assert set(ENVS) == {*BANDIT_ENVS, "landing-mdp"}


@pytest.mark.parametrize("name", ENV_NAMES)
def test_n_pages_sets_the_number_of_arms(name: str) -> None:
    env = make_env(name, seed=0, n_pages=3)
    assert env.n_arms == 3
    assert env.expected_rewards(env.sample_context(np.random.default_rng(0))).shape == (3,)
    if name == "page-features":
        assert env.context_shape == (3, CONTEXT_DIM * PAGE_DIM)


# --- seeding -------------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ENV_NAMES)
def test_instance_seed_fixes_the_instance(name: str) -> None:
    np.testing.assert_array_equal(
        fingerprint(make_env(name, seed=4)), fingerprint(make_env(name, seed=4))
    )
    assert not np.allclose(fingerprint(make_env(name, seed=4)), fingerprint(make_env(name, seed=5)))


@pytest.mark.parametrize("name", ENV_NAMES)
def test_rng_seed_fixes_contexts_and_rewards(name: str) -> None:
    env = make_env(name, seed=0)
    first, again, other = rollout(env, seed=7), rollout(env, seed=7), rollout(env, seed=8)
    for (x1, r1), (x2, r2) in zip(first, again, strict=True):
        assert r1 == r2
        assert (x1 is None and x2 is None) or np.array_equal(x1, x2)  # type: ignore[arg-type]
    assert [r for _, r in first] != [r for _, r in other]


def test_one_instance_serves_many_run_seeds_without_changing() -> None:
    env = make_env("contextual-linear", seed=0)
    before = fingerprint(env)
    rollout(env, seed=1, rounds=200)
    np.testing.assert_array_equal(fingerprint(env), before)


# --- rewards have the stated means ---------------------------------------------------------------


@pytest.mark.parametrize("name", ENV_NAMES)
def test_empirical_mean_reward_matches_expected_rewards(name: str) -> None:
    # A mean of n rewards profit * Bernoulli(p) has standard error profit * sqrt(p (1 - p) / n);
    # 5 standard errors is exceeded with probability below 1e-6 per arm (and the seed is fixed).
    env = make_env(name, seed=0)
    rng = np.random.default_rng(2024)
    context = env.sample_context(rng)
    mu, profits, n = env.expected_rewards(context), profits_of(env), 3000
    for arm in range(env.n_arms):
        rewards = [env.sample_reward(context, arm, rng) for _ in range(n)]
        p = mu[arm] / profits[arm]
        standard_error = profits[arm] * np.sqrt(p * (1.0 - p) / n)
        assert abs(np.mean(rewards) - mu[arm]) <= 5.0 * standard_error + 1e-12


def test_bernoulli_pages_have_the_given_means() -> None:
    env = LandingPages.bernoulli([0.5, 0.4, 0.3])
    np.testing.assert_array_equal(env.expected_rewards(None), [0.5, 0.4, 0.3])
    rng = np.random.default_rng(0)
    assert {env.sample_reward(None, 0, rng) for _ in range(50)} == {0.0, 1.0}


def test_landing_page_reward_is_profit_times_purchase() -> None:
    env = LandingPages(p=np.array([1.0, 0.0]), profits=np.array([12.5, 3.0]))
    rng = np.random.default_rng(0)
    np.testing.assert_array_equal(env.expected_rewards(None), [12.5, 0.0])
    assert env.sample_reward(None, 0, rng) == 12.5
    assert env.sample_reward(None, 1, rng) == 0.0


def test_random_landing_pages_rewards_lie_in_unit_interval() -> None:
    env = LandingPages.random(n_pages=50, seed=3)
    assert np.all((env.p >= 0.05) & (env.p <= 0.5))
    assert np.all((env.profits >= 0.2) & (env.profits <= 1.0))


# --- linear envs are exactly linear, probabilities stay in [0.01, 0.95] ---------------------------


def test_linear_visitors_expected_reward_is_profit_times_theta_x() -> None:
    profits = np.array([1.0, 2.0, 0.5, 3.0, 1.5])
    env = ContextualVisitors.random(n_pages=5, seed=3, profits=profits)
    rng = np.random.default_rng(0)
    for _ in range(200):
        x = env.sample_context(rng)
        p = env.theta @ x
        np.testing.assert_allclose(env.expected_rewards(x), profits * p, rtol=1e-12)
        assert np.all((p >= 0.01) & (p <= 0.95))


def test_logistic_visitors_use_the_sigmoid_of_theta_x() -> None:
    env = ContextualVisitors.random(n_pages=5, seed=3, link="logistic")
    X, _ = all_visitors()
    expected = np.array([env.expected_rewards(x) for x in X[::50]])
    np.testing.assert_allclose(expected, 1.0 / (1.0 + np.exp(-X[::50] @ env.theta.T)), rtol=1e-12)
    assert np.all((expected > 0.0) & (expected < 1.0))


def test_page_features_context_is_outer_product_and_reward_is_linear() -> None:
    env = PageFeatures.random(n_pages=5, seed=2, profits=[1.0, 2.0, 3.0, 4.0, 5.0])
    rng = np.random.default_rng(0)
    for _ in range(100):
        visitor = env.sample_visitor(rng)
        contexts = env.contexts(visitor)
        x = encode(visitor)
        for k in range(env.n_arms):
            np.testing.assert_array_equal(contexts[k], np.outer(x, env.pages[k]).ravel())
        p = contexts @ env.theta_star
        np.testing.assert_allclose(env.expected_rewards(contexts), env.profits * p, rtol=1e-12)
        assert np.all((p >= 0.01) & (p <= 0.95))


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**32 - 1), n_pages=st.integers(1, 12))
def test_linear_probabilities_lie_in_bounds_for_every_possible_visitor(
    seed: int, n_pages: int
) -> None:
    # all_visitors holds every distinct visitor vector, ages 18 and 80 included, so the extremes
    # of a linear score over it are its extremes over every visitor.
    X, _ = all_visitors()
    visitors = ContextualVisitors.random(n_pages=n_pages, seed=seed)
    p_visitors = X @ visitors.theta.T
    pages = PageFeatures.random(n_pages=n_pages, seed=seed)
    W = pages.theta_star.reshape(CONTEXT_DIM, PAGE_DIM)
    p_pages = X @ W @ pages.pages.T
    for p in (p_visitors, p_pages):
        assert p.min() >= 0.01 - 1e-12
        assert p.max() <= 0.95 + 1e-12


# --- dict and vector forms agree -----------------------------------------------------------------


@pytest.mark.parametrize("env", [ContextualVisitors.random(seed=1), PageFeatures.random(seed=1)])
def test_sample_context_is_the_encoded_sample_visitor(
    env: ContextualVisitors | PageFeatures,
) -> None:
    contexts, visitors = np.random.default_rng(9), np.random.default_rng(9)
    for _ in range(50):
        visitor = env.sample_visitor(visitors)
        expected = (
            env.encode(visitor) if isinstance(env, ContextualVisitors) else env.contexts(visitor)
        )
        np.testing.assert_array_equal(env.sample_context(contexts), expected)


def test_feature_names_name_the_encoded_coordinates() -> None:
    env = ContextualVisitors.random(seed=0)
    assert len(env.feature_names) == len(set(env.feature_names)) == env.context_dim == 13
    rng = np.random.default_rng(0)
    for _ in range(200):
        visitor = sample_visitor(rng)
        x = env.encode(visitor)
        named = {**visitor, "daypart": daypart(visitor["hour"])}  # type: ignore[arg-type]
        for name, value in zip(env.feature_names, x, strict=True):
            if name == "bias":
                assert value == 1.0
            elif name == "age":
                assert value == (int(visitor["age"]) - AGE_RANGE[0]) / (AGE_RANGE[1] - AGE_RANGE[0])
            else:
                feature, category = name.split("=")
                assert value == float(named[feature] == category)


def test_encode_maps_a_known_visitor_to_its_documented_vector() -> None:
    x = encode({"age": 80, "gender": "m", "country": "in", "hour": 23, "device": "desktop"})
    ones = {"bias", "age", "gender=m", "country=in", "daypart=evening", "device=desktop"}
    np.testing.assert_array_equal(x, [float(name in ones) for name in FEATURE_NAMES])
    hours = (0, 5.9, 6, 11, 12, 17, 18, 23.9)
    parts = ["night", "night", "morning", "morning", "afternoon", "afternoon", "evening", "evening"]
    assert [daypart(hour) for hour in hours] == parts


def test_page_feature_names_line_up_with_outer_product() -> None:
    env = PageFeatures.random(seed=0)
    x = encode(VISITOR)
    contexts = env.contexts(VISITOR)
    names = env.feature_names
    assert len(names) == env.context_dim == CONTEXT_DIM * PAGE_DIM
    for k in range(env.n_arms):
        for i, visitor_name in enumerate(FEATURE_NAMES):
            for j, page_name in enumerate(PAGE_FEATURE_NAMES):
                index = names.index(f"{visitor_name}*{page_name}")
                assert contexts[k, index] == x[i] * env.pages[k, j]


def test_encode_page_follows_page_feature_names() -> None:
    z = encode_page({"category": "home", "premium": 0.7, "discount": False})
    assert dict(zip(PAGE_FEATURE_NAMES, z.tolist(), strict=True)) == {
        "bias": 1.0,
        "category=electronics": 0.0,
        "category=fashion": 0.0,
        "category=home": 1.0,
        "premium": 0.7,
        "discount": 0.0,
    }


def test_all_visitors_is_the_population_sample_visitor_draws_from() -> None:
    # Each coordinate's sample mean is within 5 standard errors of its exact mean over all_visitors.
    X, weights = all_visitors()
    assert weights.sum() == pytest.approx(1.0)
    rng = np.random.default_rng(0)
    n = 20_000
    sampled = np.array([encode(sample_visitor(rng)) for _ in range(n)])
    mean = weights @ X
    standard_error = np.sqrt(weights @ (X - mean) ** 2 / n)
    assert np.all(np.abs(sampled.mean(axis=0) - mean) <= 5.0 * standard_error + 1e-12)


# --- context matters: a context-free bandit suffers linear regret --------------------------------


@pytest.mark.parametrize("link", ["linear", "logistic"])
@pytest.mark.parametrize("seed", range(10))
def test_best_page_depends_on_the_visitor(link: str, seed: int) -> None:
    # The gap is a lower bound on the per-round regret of any policy that ignores the visitor.
    env = ContextualVisitors.random(n_pages=5, seed=seed, link=link)  # type: ignore[arg-type]
    assert env.context_gap() >= 0.1


@pytest.mark.parametrize("seed", range(10))
def test_best_page_features_depend_on_the_visitor(seed: int) -> None:
    env = PageFeatures.random(n_pages=5, seed=seed)
    X, weights = all_visitors()
    W = env.theta_star.reshape(CONTEXT_DIM, PAGE_DIM)
    best = (X @ W @ env.pages.T).argmax(axis=1)
    share = np.bincount(best, weights=weights, minlength=env.n_arms)
    assert np.sum(share >= 0.05) >= 3
    assert env.context_gap() >= 0.05


def test_context_gap_matches_a_monte_carlo_estimate() -> None:
    env = ContextualVisitors.random(n_pages=5, seed=0)
    rng = np.random.default_rng(1)
    mu = np.array([env.expected_rewards(env.sample_context(rng)) for _ in range(20_000)])
    estimate = mu.max(axis=1).mean() - mu.mean(axis=0).max()
    assert estimate == pytest.approx(env.context_gap(), abs=0.01)


# --- bad input gets a clear ValueError -----------------------------------------------------------


@pytest.mark.parametrize(
    ("name", "context"),
    [
        ("landing-pages", np.zeros(13)),
        ("contextual-linear", None),
        ("contextual-linear", np.zeros(12)),
        ("contextual-linear", np.zeros((1, 13))),
        ("contextual-logistic", np.full(13, np.nan)),
        ("page-features", None),
        ("page-features", np.zeros(78)),
        ("page-features", np.zeros((4, 78))),
    ],
)
def test_wrong_context_is_rejected(name: str, context: FloatArray | None) -> None:
    env = make_env(name, seed=0)
    with pytest.raises(ValueError, match="context"):
        env.expected_rewards(context)
    with pytest.raises(ValueError, match="context"):
        env.sample_reward(context, 0, np.random.default_rng(0))


@pytest.mark.parametrize("name", ENV_NAMES)
@pytest.mark.parametrize("arm", [-1, 5, 1.5, True, "0"])
def test_bad_arm_is_rejected(name: str, arm: object) -> None:
    env: BanditEnv = make_env(name, seed=0)
    rng = np.random.default_rng(0)
    with pytest.raises(ValueError, match=r"arm must be an integer in \[0, 5\)"):
        env.sample_reward(env.sample_context(rng), arm, rng)  # type: ignore[arg-type]


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"country": "de"}, "unknown country 'de'; expected one of"),
        ({"gender": 1}, "unknown gender"),
        ({"device": "tablet"}, "unknown device"),
        ({"age": 17}, r"age must lie in \[18, 80\]"),
        ({"age": "31"}, "age must be a number"),
        ({"age": float("nan")}, "age must lie in"),
        ({"hour": 24}, r"hour must lie in \[0, 24\)"),
        ({"browser": "firefox"}, "unknown: \\['browser'\\]"),
    ],
)
def test_bad_visitor_is_rejected(change: dict[str, object], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        encode({**VISITOR, **change})


def test_missing_visitor_feature_is_named() -> None:
    visitor = {name: value for name, value in VISITOR.items() if name != "hour"}
    with pytest.raises(ValueError, match="missing: \\['hour'\\]"):
        encode(visitor)


@pytest.mark.parametrize(
    ("p", "profits", "message"),
    [
        ([0.5, 0.5], [1.0], "one entry per page"),
        ([0.5, 1.2], [1.0, 1.0], r"must lie in \[0, 1\]"),
        ([0.5, 0.5], [1.0, -1.0], "non-negative"),
        ([], [], "at least one page"),
    ],
)
def test_bad_landing_pages_are_rejected(p: list[float], profits: list[float], message: str) -> None:
    with pytest.raises(ValueError, match=message):
        LandingPages(p=np.array(p), profits=np.array(profits))


def test_bad_instance_parameters_are_rejected() -> None:
    with pytest.raises(ValueError, match="must lie in"):
        LandingPages.bernoulli([0.5, 1.5])
    with pytest.raises(ValueError, match="n_pages"):
        LandingPages.random(n_pages=0)
    with pytest.raises(ValueError, match="unknown link 'probit'"):
        ContextualVisitors.random(link="probit")  # type: ignore[arg-type]
    with pytest.raises(ValueError, match=r"theta must have shape \(K, 13\)"):
        ContextualVisitors(theta=np.zeros((5, 12)), profits=np.ones(5))
    with pytest.raises(ValueError, match=r"must lie in \[0, 1\] for every visitor"):
        ContextualVisitors(theta=np.ones((2, 13)), profits=np.ones(2))
    with pytest.raises(ValueError, match="non-negative"):
        ContextualVisitors.random(n_pages=2, profits=[1.0, -1.0])
    valid = PageFeatures.random(seed=0)
    with pytest.raises(ValueError, match=r"must lie in \[0, 1\] for every visitor"):
        PageFeatures(theta_star=10 * valid.theta_star, pages=valid.pages, profits=valid.profits)
    with pytest.raises(ValueError, match=r"theta_star must have shape \(78,\)"):
        PageFeatures(theta_star=np.zeros(13), pages=valid.pages, profits=valid.profits)
    with pytest.raises(ValueError, match="unknown category 'toys'"):
        encode_page({"category": "toys", "premium": 0.5, "discount": True})
    with pytest.raises(ValueError, match=r"premium must lie in \[0, 1\]"):
        encode_page({"category": "home", "premium": 2, "discount": True})


def test_unknown_env_name_lists_the_choices() -> None:
    with pytest.raises(ValueError, match="unknown environment 'bandit'") as error:
        make_env("bandit")
    assert all(name in str(error.value) for name in ENVS)


def test_unknown_env_parameter_is_rejected() -> None:
    with pytest.raises(ValueError, match=r"unknown parameter\(s\) \['n_arms'\].*n_pages"):
        make_env("landing-pages", n_arms=3)


# --- Gymnasium ids -------------------------------------------------------------------------------


def test_every_environment_is_a_gymnasium_id() -> None:
    import gymnasium
    from gymnasium.utils.env_checker import check_env

    for name, entry in ENVS.items():
        env = gymnasium.make(entry.gym_id).unwrapped
        check_env(env, skip_render_check=True)
        observation, info = env.reset(seed=0)
        assert env.observation_space.contains(observation), name
        if entry.kind == "bandit":
            _, _, terminated, truncated, step_info = env.step(0)
            mu = info["expected_rewards"]
            assert terminated and not truncated  # one round is one episode
            assert step_info["regret"] == pytest.approx(mu.max() - mu[0])
            bandit: BanditEnv = make_env(name, seed=0)
            assert env.action_space.n == bandit.n_arms  # type: ignore[attr-defined]
    again = gymnasium.make("sdm/ContextualLinear-v0", seed=3, n_pages=3).unwrapped
    assert again.action_space.n == 3  # type: ignore[attr-defined]
