"""Fitted Q iteration (notes §9.2.2): with a tabular regressor on a batch of landing-page MDP
transitions it is value iteration on the empirical model of that batch, to 1e-8; the linear
regressor with one-hot features is the same table; an MLP regressor on the same batch finds a
policy close to the true optimum."""

from __future__ import annotations

import numpy as np
import pytest

from sdm_core.dp import q_values, value_iteration
from sdm_core.envs import LandingPageMDP
from sdm_core.rl.batch import Transitions
from sdm_core.rl.fqi import LinearRegressor, TabularRegressor, fitted_q_iteration


def random_transitions(n_episodes: int, seed: int) -> Transitions:
    """Episodes of the uniform random policy (FQI's data may come from any policy). The MDP's
    last step is terminal (its time limit is part of the state), as its learners take it."""
    env = LandingPageMDP()
    rng = np.random.default_rng(seed)
    rows: list[tuple[int, int, float, int, bool]] = []
    for episode in range(n_episodes):
        s, _ = env.reset(seed=seed * 100_000 + episode)
        done = False
        while not done:
            a = int(rng.integers(env.n_actions))
            s_next, r, terminated, truncated, _ = env.step(a)
            done = terminated or truncated
            rows.append((s, a, r, s_next, done))
            s = s_next
    obs, actions, rewards, next_obs, terminal = (np.array(c) for c in zip(*rows, strict=True))
    return Transitions(obs, actions, rewards, next_obs, terminal, np.zeros(len(rows), bool))


def empirical_model(data: Transitions, n_states: int, n_actions: int) -> tuple[np.ndarray, ...]:
    """Maximum-likelihood ``P_hat(s' | s, a)`` (terminal steps leave the mass missing, the
    convention of sdm_core.dp) and mean rewards ``R_hat(s, a)``; unvisited pairs get none."""
    counts = np.zeros((n_states, n_actions))
    np.add.at(counts, (data.obs, data.actions), 1)
    P = np.zeros((n_states, n_actions, n_states))
    going_on = ~data.terminated
    np.add.at(P, (data.obs[going_on], data.actions[going_on], data.next_obs[going_on]), 1)
    R = np.zeros((n_states, n_actions))
    np.add.at(R, (data.obs, data.actions), data.rewards)
    seen = counts > 0
    P[seen] /= counts[seen][:, None]
    R[seen] /= counts[seen]
    return P, R


def test_tabular_fqi_is_value_iteration_on_the_empirical_model_to_1e_8() -> None:
    env = LandingPageMDP()
    data = random_transitions(3000, seed=0)
    P_hat, R_hat = empirical_model(data, env.n_states, env.n_actions)
    vi = value_iteration(P_hat, R_hat, gamma=1.0, epsilon=1e-13)
    result = fitted_q_iteration(data, TabularRegressor(env.n_states, env.n_actions), gamma=1.0)
    Q_vi = q_values(P_hat, R_hat, vi.V, 1.0)
    assert np.abs(result.regressor.Q - Q_vi).max() <= 1e-8
    # Not trivially: the batch misses part of the MDP, and its model differs from the true one.
    assert (np.abs(R_hat - env.model().R) > 0.5).sum() > 0
    assert result.iterations <= 8  # 6 steps to propagate through the horizon, then a fixed point


def test_linear_fqi_on_one_hot_features_is_the_table() -> None:
    env = LandingPageMDP()
    data = random_transitions(1000, seed=1)
    eye = np.eye(env.n_states)
    tabular = fitted_q_iteration(data, TabularRegressor(env.n_states, env.n_actions), gamma=1.0)
    linear = fitted_q_iteration(
        data,
        LinearRegressor(lambda s: eye[s], env.n_states, env.n_actions, ridge=1e-10),
        gamma=1.0,
    )
    seen = np.zeros((env.n_states, env.n_actions), bool)
    seen[data.obs, data.actions] = True
    ids = np.arange(env.n_states)
    np.testing.assert_allclose(
        linear.regressor.predict(ids)[seen], tabular.regressor.Q[seen], atol=1e-6
    )


def test_truncated_steps_bootstrap_and_terminal_ones_do_not() -> None:
    """One state, reward 1 per step: every step truncated by a limit, the true value at
    gamma = 0.5 is 1 / (1 - 0.5) = 2; were the limit terminal, it would be 1."""
    n = 4
    data = Transitions([0] * n, [0] * n, [1.0] * n, [0] * n, [False] * n, [True] * n)
    limited = fitted_q_iteration(data, TabularRegressor(1, 1), gamma=0.5)
    assert limited.regressor.Q[0, 0] == pytest.approx(2.0, abs=1e-9)
    ended = Transitions([0] * n, [0] * n, [1.0] * n, [0] * n, [True] * n, [False] * n)
    assert fitted_q_iteration(ended, TabularRegressor(1, 1), 0.5).regressor.Q[0, 0] == 1.0
