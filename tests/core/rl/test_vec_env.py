"""The vector-env adapter: every Gymnasium autoreset mode gives the same steps, final observations
are the real last ones, and on a time-limited env truncation bootstraps while termination does
not (notes §4.4: the critic's target at a time limit is r + gamma V(final obs))."""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
import pytest
from gymnasium import spaces
from gymnasium.vector import AutoresetMode

from sdm_core.rl.normalization import ObsNormalizer, RewardScaler
from sdm_core.rl.returns import gae
from sdm_core.rl.rollout import Rollout, RolloutBuffer
from sdm_core.rl.vec_env import make_env, make_vec_env


class Forever(gymnasium.Env[np.ndarray, np.int64]):
    """Reward 1 every step, never terminal; the observation is constant, so the state's value
    under any policy is ``1 / (1 - gamma)``, and a time limit is not part of the problem."""

    observation_space = spaces.Box(-1.0, 1.0, shape=(1,))
    action_space = spaces.Discrete(2)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action: np.int64) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        return np.zeros(1, dtype=np.float32), 1.0, False, False, {}


def time_limited() -> gymnasium.Env[Any, Any]:
    return gymnasium.wrappers.TimeLimit(Forever(), max_episode_steps=10)


def run(mode: AutoresetMode, steps: int = 300) -> list[tuple[Any, ...]]:
    envs = make_vec_env("CartPole-v1", n_envs=3, autoreset_mode=mode)
    obs = envs.reset(seed=5)
    rng = np.random.default_rng(0)
    record = []
    for _ in range(steps):
        step = envs.step(rng.integers(2, size=3))
        record.append((obs, step.rewards, step.terminated, step.truncated, step.final_obs))
        obs = step.obs
    return record


def test_every_autoreset_mode_gives_the_same_steps_and_final_observations() -> None:
    same = run(AutoresetMode.SAME_STEP)
    assert sum(int(s[2].sum()) for s in same) >= 5  # several episodes end in 300 random steps
    for mode in (AutoresetMode.NEXT_STEP, AutoresetMode.DISABLED):
        other = run(mode)
        for a, b in zip(same, other, strict=True):
            for x, y in zip(a, b, strict=True):
                np.testing.assert_array_equal(x, y)


def test_final_obs_is_where_the_episode_ended_and_obs_a_fresh_start() -> None:
    envs = make_vec_env("CartPole-v1", n_envs=1)
    envs.reset(seed=0)
    while not (step := envs.step(np.array([0]))).dones[0]:
        pass
    assert step.terminated[0]
    assert abs(step.final_obs[0, 2]) > 0.2  # the pole fell past 12 degrees (0.21 rad)
    assert np.abs(step.obs[0]).max() <= 0.05  # CartPole starts within +/- 0.05


def test_truncated_episodes_bootstrap_from_the_final_observation_terminal_ones_do_not() -> None:
    """With the exact value 1/(1-gamma) = 10 as critic, every GAE advantage is 0 when time
    limits bootstrap: the true V is the fixed point. Read as terminal, the last step before
    each limit would get 1 - 10 = -9 and pull V toward the 10-step return."""
    gamma = 0.9
    envs = make_vec_env(time_limited, n_envs=2)
    buffer = RolloutBuffer(35, 2, 1, (), np.int64)
    rollout = Rollout(
        envs,
        0,
        np.random.default_rng(0),
        RewardScaler(2, gamma, enabled=False),
        ObsNormalizer(1, enabled=False),
    )

    class Uniform:
        normalizer = ObsNormalizer(1, enabled=False)

        def sample(
            self, x: np.ndarray, rng: np.random.Generator, deterministic: bool = False
        ) -> np.ndarray:
            return rng.integers(2, size=len(x))

    rollout.collect(buffer, Uniform(), lambda x: np.full((len(x), 1), 10.0, dtype=np.float32))
    assert buffer.truncated.sum() == 6 and not buffer.terminated.any()  # limits at 10, 20, 30
    A = buffer.advantages(gamma, lam=0.95)
    np.testing.assert_allclose(A, 0.0, atol=1e-5)
    b = buffer
    as_terminal = gae(b.rewards, b.values, b.next_values, b.truncated, b.terminated, gamma, 0.95)
    np.testing.assert_allclose(as_terminal[b.truncated], -9.0, atol=1e-5)
    assert (as_terminal[:9] < -1.0).all()  # and the error flows back along the episode


def test_make_env_names_sdm_envs_and_rejects_unknown_ids() -> None:
    assert make_env("landing-mdp").observation_space == spaces.Discrete(126)
    with pytest.raises(ValueError, match="unknown environment 'NoSuchEnv-v0'"):
        make_env("NoSuchEnv-v0")


def test_discrete_observations_are_one_hot() -> None:
    envs = make_vec_env("landing-mdp", n_envs=2)
    obs = envs.reset(seed=0)
    assert obs.shape == (2, 126) and obs.sum(axis=1).tolist() == [1.0, 1.0]


def test_the_landing_mdps_session_end_is_terminal_not_a_time_limit() -> None:
    """The landing-page MDP's horizon is part of the MDP (notes §3.3): the step that reaches it
    comes out terminated, so no learner bootstraps past the end of a session."""
    envs = make_vec_env("landing-mdp", n_envs=4)
    envs.reset(seed=0)
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(200):
        step = envs.step(rng.integers(envs.action_spec.n, size=4))
        assert not step.truncated.any()
        ends += int(step.terminated.sum())
    assert ends > 0
