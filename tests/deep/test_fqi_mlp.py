"""Fitted Q iteration with the torch regressor (notes §9.2.2): the tabular and linear ones are
tested in tests/core/rl/test_fqi.py."""

from __future__ import annotations

import numpy as np

from sdm_core.deep.fqi import MLPRegressor
from sdm_core.envs import LandingPageMDP
from sdm_core.rl.evaluation import exact_return
from sdm_core.rl.fqi import fitted_q_iteration
from sdm_core.rl.spaces import ObsEncoding
from tests.core.rl.test_fqi import random_transitions


def test_mlp_fqi_finds_a_near_optimal_landing_page_policy() -> None:
    """Neural FQI on 3000 random episodes (~7,000 transitions), 8 iterations: its greedy
    policy's exact expected return is within 10% of the optimum 11.331 (this seed gives 11.07;
    fewer epochs or data drop it to ~9.8, the uniform random policy that collected the data
    gets 5.4, the myopic one 7.8)."""
    env = LandingPageMDP()
    data = random_transitions(3000, seed=2)
    regressor = MLPRegressor(
        ObsEncoding("one_hot", env.n_states), env.n_actions, hidden_sizes=(64,), epochs=6
    )
    result = fitted_q_iteration(data, regressor, gamma=1.0, iterations=8)
    pi = np.eye(env.n_actions)[result.greedy(np.arange(env.n_states))]
    assert exact_return(env.model(), pi) >= 0.9 * 11.331
