"""A bandit environment of :mod:`sdm_core.envs` as a Gymnasium environment: each episode is one
round (the user's context is the observation; the arm shown, the action; its reward, the
reward), so bandit users plug into any Gymnasium tooling::

    import gymnasium, sdm_core.envs  # registers the sdm/ ids
    env = gymnasium.make("sdm/ContextualLinear-v0", n_pages=5, seed=0)

``seed`` fixes the instance (its arms' true means); ``reset(seed=...)`` the users' stream. The
step's ``info`` gives the exact expected rewards and the action's regret (notes §2.1 Eq. 2).
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from sdm_core.envs.base import BanditEnv


class BanditGymEnv(gymnasium.Env[Any, int]):
    """The bandit environment ``name`` (see :func:`sdm_core.envs.make_env`) as episodes of one
    round; a context-free bandit observes ``0``."""

    def __init__(self, name: str, seed: int = 0, **params: Any) -> None:
        from sdm_core.envs import make_env  # the registry builds this class by name

        bandit = make_env(name, seed=seed, **params)
        assert not hasattr(bandit, "reset"), f"{name} is not a bandit environment"
        self.bandit: BanditEnv = bandit
        self.action_space: spaces.Discrete = spaces.Discrete(bandit.n_arms)  # type: ignore[assignment]
        shape = bandit.context_shape
        self.observation_space = (
            spaces.Discrete(1)
            if shape is None
            else spaces.Box(0.0, 1.0, shape=shape, dtype=np.float64)  # features in [0, 1]
        )
        self.context: Any = None

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[Any, dict[str, Any]]:
        super().reset(seed=seed)
        self.context = self.bandit.sample_context(self.np_random)
        mu = self.bandit.expected_rewards(self.context)
        observation = 0 if self.context is None else self.context
        return observation, {"expected_rewards": mu}

    def step(self, action: int) -> tuple[Any, float, bool, bool, dict[str, Any]]:
        if not self.action_space.contains(action):
            raise ValueError(f"action must be in [0, {self.bandit.n_arms}), got {action!r}")
        mu = self.bandit.expected_rewards(self.context)
        reward = self.bandit.sample_reward(self.context, int(action), self.np_random)
        observation = 0 if self.context is None else self.context.copy()  # the episode's end
        info = {"expected_rewards": mu, "regret": float(mu.max() - mu[action])}
        return observation, reward, True, False, info
