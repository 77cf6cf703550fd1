"""Returns, reward-to-go, n-step returns and GAE (notes §4.3-§4.4.2): the GAE identities on the
landing-page MDP with its exact values, and the bootstrapping rules at cuts."""

from __future__ import annotations

import numpy as np
import pytest

from sdm_core.dp import policy_evaluation
from sdm_core.envs import LandingPageMDP
from sdm_core.rl.returns import gae, n_step_returns, reward_to_go, whole_returns


def landing_rollout(T: int = 400, N: int = 3, seed: int = 0) -> dict[str, np.ndarray]:
    """``T`` steps of ``N`` landing-page visitors under the uniform policy, stepped like a
    rollout (a new visitor after each end), with the exact ``V`` of that policy as the critic."""
    env = LandingPageMDP()
    model = env.model()
    pi = np.full((env.n_states, env.n_actions), 1 / env.n_actions)
    V = policy_evaluation(model.P, model.R, pi, gamma=1.0)
    rng = np.random.default_rng(seed)
    out = {k: np.zeros((T, N)) for k in ("rewards", "values", "next_values")}
    out["terminated"], out["truncated"] = np.zeros((T, N), bool), np.zeros((T, N), bool)
    for i in range(N):
        env = LandingPageMDP()
        s, _ = env.reset(seed=seed + i)
        for t in range(T):
            s_next, r, term, trunc, _ = env.step(int(rng.integers(env.n_actions)))
            out["rewards"][t, i], out["values"][t, i] = r, V[s]
            out["next_values"][t, i] = V[s_next]
            out["terminated"][t, i], out["truncated"][t, i] = term, trunc
            s = env.reset()[0] if term or trunc else s_next
    assert out["terminated"].any() and out["truncated"].any()  # both kinds of end occur
    return out


def test_gae_lambda_zero_is_the_one_step_td_advantage() -> None:
    d = landing_rollout()
    A = gae(d["rewards"], d["values"], d["next_values"], d["terminated"], d["truncated"], 1.0, 0.0)
    td = d["rewards"] + np.where(d["terminated"], 0.0, d["next_values"]) - d["values"]
    np.testing.assert_allclose(A, td, rtol=0, atol=1e-10)


def test_gae_lambda_one_is_the_monte_carlo_advantage() -> None:
    d = landing_rollout()
    A = gae(d["rewards"], d["values"], d["next_values"], d["terminated"], d["truncated"], 1.0, 1.0)
    G = reward_to_go(d["rewards"], d["terminated"], d["truncated"], 1.0, d["next_values"])
    np.testing.assert_allclose(A, G - d["values"], rtol=0, atol=1e-10)


def test_gae_with_discount_matches_the_weighted_sum_of_n_step_advantages() -> None:
    """Schulman et al. (2015a, Eq. 16): ``A^GAE = (1 - lam) sum_n lam^(n-1) A^(n)`` on a chain
    long enough that the weights beyond it vanish (here one uncut chain of 60 steps)."""
    rng = np.random.default_rng(1)
    T, gamma, lam = 60, 0.9, 0.7
    r, V, V_next = rng.normal(size=T), rng.normal(size=T), rng.normal(size=T)
    V_next[:-1] = V[1:]  # one episode: the next state's value is the next row's
    no = np.zeros(T, bool)
    A = gae(r, V, V_next, no, no, gamma, lam)
    n_step = [n_step_returns(r, V_next, no, no, gamma, n) - V for n in range(1, T + 1)]
    weights = (1 - lam) * lam ** np.arange(T)
    weights[-1] = lam ** (T - 1)  # the chain ends at T: the tail's weight goes to the longest
    mixed = sum(w * a for w, a in zip(weights, n_step, strict=True))
    np.testing.assert_allclose(A[0], mixed[0], atol=1e-10)


def test_reward_to_go_stops_at_terminal_and_bootstraps_at_truncation() -> None:
    r = np.array([1.0, 1.0, 1.0, 1.0])
    term = np.array([False, True, False, False])
    trunc = np.array([False, False, True, False])
    V_next = np.array([5.0, 7.0, 10.0, 20.0])
    G = reward_to_go(r, term, trunc, 0.5, V_next)
    # row 1 terminal: r alone; row 2 truncated: r + 0.5 * 10; row 3 cut by the rollout's end.
    assert G.tolist() == [1.5, 1.0, 6.0, 11.0]
    assert whole_returns(r, term, trunc, 0.5, V_next).tolist() == [1.5, 1.5, 6.0, 11.0]


def test_a_terminal_state_on_the_time_limit_is_terminal() -> None:
    """Gymnasium may flag a step both terminated and truncated (CartPole's pole falling on step
    500): the state is terminal, nothing is bootstrapped."""
    r, both = np.array([1.0, 1.0]), np.array([False, True])
    assert reward_to_go(r, both, both, 0.5, np.array([8.0, 8.0])).tolist() == [1.5, 1.0]
    A = gae(r, np.zeros(2), np.array([0.0, 8.0]), both, both, 0.5, 1.0)
    assert A.tolist() == [1.5, 1.0]


def test_n_step_returns_count_n_rewards_then_the_value_and_stop_at_episode_ends() -> None:
    r = np.array([1.0, 2.0, 3.0, 4.0])
    V_next = np.array([10.0, 20.0, 30.0, 40.0])
    term = np.array([False, False, True, False])
    no = np.zeros(4, bool)
    G = n_step_returns(r, V_next, term, no, gamma=1.0, n=2)
    assert G.tolist() == [1 + 2 + 20, 2 + 3, 3.0, 4 + 40]
    one = n_step_returns(r, V_next, term, no, gamma=1.0, n=1)
    assert one.tolist() == [11.0, 22.0, 3.0, 44.0]


def test_shapes_and_parameters_are_checked() -> None:
    r = np.zeros((3, 2))
    with pytest.raises(ValueError, match="flags must have"):
        reward_to_go(r, np.zeros(3, bool), np.zeros(3, bool), 0.9)
    with pytest.raises(ValueError, match="lam must be in"):
        gae(r, r, r, np.zeros((3, 2), bool), np.zeros((3, 2), bool), 0.9, 1.5)
    with pytest.raises(ValueError, match="n must be at least 1"):
        n_step_returns(r, r, np.zeros((3, 2), bool), np.zeros((3, 2), bool), 0.9, 0)
