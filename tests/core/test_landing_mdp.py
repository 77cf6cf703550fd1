"""The sequential landing-page MDP (notes §3): a valid Gymnasium environment whose ``step`` samples
the very ``model`` it reports, and on which planning beats the myopic (bandit) policy."""

from __future__ import annotations

import warnings

import numpy as np
import pytest
from gymnasium.envs.registration import EnvSpec
from gymnasium.utils.env_checker import check_env

from sdm_core.dp import (
    finite_horizon_value_iteration,
    one_hot,
    policy_evaluation,
    policy_iteration,
    value_iteration,
)
from sdm_core.envs import LandingPageMDP, TabularModel
from sdm_core.envs.landing_mdp import OFFER, PROFIT

ENV = LandingPageMDP()
MODEL = ENV.model()
STEPS = np.array([ENV.decode(s)["step"] for s in range(ENV.n_states)])
LAST = np.equal(STEPS, ENV.horizon - 1)


def test_passes_the_gymnasium_env_checker_without_warnings() -> None:
    env = LandingPageMDP(render_mode="ansi")
    # A spec lets check_env build the env in each declared render mode (no global registration).
    env.spec = EnvSpec("LandingPageMDP-v0", entry_point="sdm_core.envs:LandingPageMDP")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        check_env(env)


def test_model_is_a_finite_horizon_mdp_in_the_dp_conventions() -> None:
    S, A = ENV.n_states, ENV.n_actions
    assert (S, A, ENV.horizon) == (126, 4, 6)
    assert isinstance(MODEL, TabularModel)
    assert MODEL.P.shape == (S, A, S) and MODEL.R.shape == (S, A) and MODEL.initial.shape == (S,)
    assert MODEL.P.min() >= 0.0 and MODEL.P.sum(axis=2).max() <= 1.0 + 1e-12
    assert MODEL.initial.sum() == pytest.approx(1.0)
    assert all(ENV.decode(int(s))["engagement"] == 0 for s in np.flatnonzero(MODEL.initial))
    s, _, s_next = np.nonzero(MODEL.P)
    np.testing.assert_array_equal(STEPS[s_next], STEPS[s] + 1)  # the step index always advances
    assert not MODEL.P[LAST].any()  # every transition of the last step ends the episode
    assert np.all(MODEL.P[~LAST].sum(axis=2) < 1.0)  # every page loses some visitors
    assert MODEL.R.min() >= 0.0 and MODEL.R.max() <= max(PROFIT)


SAMPLED_PAIRS = [
    (ENV.encode("hiker", None, 0, 0), 0),  # a new visitor shown their favourite category
    (ENV.encode("hiker", None, 0, 0), OFFER),
    (ENV.encode("gifter", "jackets", 1, 2), 1),  # a click moves the interest to watches
    (ENV.encode("runner", "shoes", 2, 5), 2),  # last step: a click or a stay truncates
    (ENV.encode("gifter", "watches", 2, 5), OFFER),
]


@pytest.mark.parametrize(("state", "action"), SAMPLED_PAIRS)
def test_step_samples_the_transitions_and_rewards_of_the_model(state: int, action: int) -> None:
    n = 20_000
    env = LandingPageMDP()
    env.reset(seed=state * 10 + action)
    counts = np.zeros(env.n_states + 1)  # the last cell counts episodes that ended
    rewards = np.zeros(n)
    for k in range(n):
        env.reset(options={"state": state})
        s_next, rewards[k], terminated, truncated, info = env.step(action)
        assert terminated == (info["outcome"] in ("buy", "leave"))
        assert truncated == (LAST[state] and info["outcome"] in ("click", "stay"))
        assert (rewards[k] > 0) == (info["outcome"] == "buy")
        counts[-1 if terminated or truncated else s_next] += 1
    p = np.append(MODEL.P[state, action], 1.0 - MODEL.P[state, action].sum())
    # Each count is Binomial(n, p), so its frequency has standard error sqrt(p (1 - p) / n); a
    # deviation beyond 5 of them has probability below 1e-6 (and p = 0 must give exactly 0).
    np.testing.assert_array_less(np.abs(counts / n - p), 5 * np.sqrt(p * (1 - p) / n) + 1e-12)
    # A reward is a fixed profit times Bernoulli(p_buy): the sample mean's SE is std / sqrt(n).
    assert abs(rewards.mean() - MODEL.R[state, action]) <= 5 * rewards.std(ddof=1) / np.sqrt(n)


def test_monte_carlo_return_of_the_optimal_policy_matches_value_iteration() -> None:
    solution = value_iteration(MODEL.P, MODEL.R, gamma=1.0)
    n = 20_000
    env = LandingPageMDP()
    env.reset(seed=2024)
    returns = np.zeros(n)
    for k in range(n):
        state, _ = env.reset()
        done = False
        while not done:
            state, reward, terminated, truncated, _ = env.step(int(solution.actions[state]))
            returns[k] += reward
            done = terminated or truncated
    # The mean of n i.i.d. returns has standard error std / sqrt(n) (central limit theorem).
    standard_error = returns.std(ddof=1) / np.sqrt(n)
    assert abs(returns.mean() - MODEL.expected_return(solution.V)) <= 5 * standard_error


def test_planning_beats_the_myopic_bandit_policy_by_a_fifth() -> None:
    """Notes §3.1: greedy on the immediate reward ignores that a click raises later purchases."""
    optimal = MODEL.expected_return(value_iteration(MODEL.P, MODEL.R, gamma=1.0).V)
    myopic_actions = MODEL.R.argmax(axis=1)
    myopic_pi = one_hot(myopic_actions, ENV.n_actions)
    myopic = MODEL.expected_return(policy_evaluation(MODEL.P, MODEL.R, myopic_pi, gamma=1.0))
    # Measured: optimal 11.331, myopic 7.771 (the optimal return is 46% higher).
    assert np.all(myopic_actions == OFFER)  # the offer page pays most now, in every state
    assert optimal >= 1.2 * myopic


@pytest.mark.parametrize("gamma", [1.0, 0.9])
def test_policy_and_value_iteration_agree(gamma: float) -> None:
    by_policy = policy_iteration(MODEL.P, MODEL.R, gamma)
    by_value = value_iteration(MODEL.P, MODEL.R, gamma)
    np.testing.assert_allclose(by_policy.V, by_value.V, rtol=0, atol=1e-8)
    # With the step in the state, the stationary solution is the finite-horizon one (notes §3.3).
    V, _ = finite_horizon_value_iteration(MODEL.P, MODEL.R, ENV.horizon, gamma)
    np.testing.assert_allclose(V[0], by_value.V, rtol=0, atol=1e-8)


def test_encode_and_decode_are_inverse_and_labels_distinct() -> None:
    for state in range(ENV.n_states):
        fields = ENV.decode(state)
        assert ENV.encode(**fields) == state  # type: ignore[arg-type]
    assert len({ENV.describe(s) for s in range(ENV.n_states)}) == ENV.n_states
    assert ENV.describe(ENV.encode(0, 1, 1, 2)) == "hiker, likes watches, 1 click, step 2"


@pytest.mark.parametrize(
    "fields",
    [
        ("hiker", None, 1, 0),
        ("hiker", "watches", 0, 0),
        ("hiker", None, 0, 6),
        ("nobody", None, 0, 0),
    ],
)
def test_encode_rejects_states_that_do_not_exist(fields: tuple[str, str | None, int, int]) -> None:
    with pytest.raises(ValueError, match="no such state"):
        ENV.encode(*fields)


def test_reset_with_a_seed_reproduces_the_episode() -> None:
    def episode(seed: int) -> list[tuple[int, float, str]]:
        env = LandingPageMDP()
        state, _ = env.reset(seed=seed)
        trajectory, done = [(state, 0.0, "reset")], False
        while not done:
            state, reward, terminated, truncated, info = env.step(0)
            trajectory.append((state, reward, info["outcome"]))
            done = terminated or truncated
        return trajectory

    assert all(episode(seed) == episode(seed) for seed in range(20))
    assert len({tuple(episode(seed)) for seed in range(20)}) > 1
    first_segments = {LandingPageMDP().reset(seed=seed)[1]["segment"] for seed in range(50)}
    assert first_segments == {"hiker", "gifter", "runner"}


def test_render_describes_the_last_transition_and_bad_input_is_refused() -> None:
    env = LandingPageMDP(render_mode="ansi")
    env.reset(seed=0, options={"state": ENV.encode("hiker", None, 0, 0)})
    assert env.render() == "arrived: hiker, new visitor, step 0"
    env.step(0)
    assert str(env.render()).startswith("showed jackets -> ")
    assert LandingPageMDP().render() is None
    with pytest.raises(ValueError, match="action"):
        env.step(4)
    with pytest.raises(ValueError, match="state"):
        env.reset(options={"state": ENV.n_states})
    with pytest.raises(ValueError, match="render_mode"):
        LandingPageMDP(render_mode="human")
