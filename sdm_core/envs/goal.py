"""Goal-conditioned environments for multi-goal RL and hindsight experience replay (notes §11.1;
Andrychowicz et al. 2017), with the Gymnasium goal-env interface (as ``gymnasium_robotics``'s
``GoalEnv``): observations are dicts ``{"observation", "achieved_goal", "desired_goal"}`` and
``compute_reward(achieved_goal, desired_goal, info)`` / ``compute_terminated(...)`` work on
whole arrays of goals at once, so a replay buffer can relabel thousands of transitions in one
call. ``step`` itself uses them, so relabelled rewards are the env's own.

- :class:`BitFlipping`: the HER paper's toy. ``n`` bits, a target pattern; action ``i`` flips
  bit ``i``; reward ``-1`` until the bits equal the target, then ``0`` and the episode ends;
  ``n`` steps at most. A random policy almost never hits one of ``2^n`` patterns, so without
  hindsight the reward never varies.
- :class:`PointReach`: a point in the square ``[-1, 1]^2`` moved by continuous actions
  (``0.1 * a``, ``a`` in ``[-1, 1]^2``) toward a goal; reward ``-1`` until within
  ``0.1`` of it, then ``0`` and the episode ends; 50 steps at most.

Both are Gymnasium ids once :mod:`sdm_core.envs` is imported: ``sdm/BitFlipping-v0`` (10 bits)
and ``sdm/PointReach-v0``.

Example:
    >>> env = BitFlipping(n_bits=4)
    >>> obs, _ = env.reset(seed=0)
    >>> sorted(obs), obs["observation"].shape
    (['achieved_goal', 'desired_goal', 'observation'], (4,))
    >>> env.compute_reward(np.zeros((2, 4)), np.array([[0, 0, 0, 0], [1, 0, 0, 0]]), {})
    array([ 0., -1.])
"""

from __future__ import annotations

from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray

GoalObs = dict[str, NDArray[np.float32]]


class GoalEnv(gymnasium.Env[GoalObs, Any]):
    """The goal-env contract: dict observations and vectorized reward and termination."""

    def compute_reward(self, achieved_goal: ArrayLike, desired_goal: ArrayLike, info: Any) -> Any:
        raise NotImplementedError

    def compute_terminated(
        self, achieved_goal: ArrayLike, desired_goal: ArrayLike, info: Any
    ) -> Any:
        """An episode ends where the goal is reached (reward 0 in these sparse tasks)."""
        return np.asarray(self.compute_reward(achieved_goal, desired_goal, info)) == 0.0

    def compute_truncated(
        self, achieved_goal: ArrayLike, desired_goal: ArrayLike, info: Any
    ) -> Any:
        return np.zeros(np.shape(self.compute_reward(achieved_goal, desired_goal, info)), bool)


def _goal_space(low: float, high: float, size: int) -> spaces.Dict:
    box = spaces.Box(low, high, shape=(size,), dtype=np.float32)
    return spaces.Dict({"observation": box, "achieved_goal": box, "desired_goal": box})


class BitFlipping(GoalEnv):
    """``n_bits`` bits to turn into a target pattern, one flip per step (Andrychowicz et al.
    2017, §3.1). The start and the target differ."""

    def __init__(self, n_bits: int = 10, max_steps: int | None = None) -> None:
        if n_bits < 1:
            raise ValueError(f"n_bits must be at least 1, got {n_bits}")
        self.n_bits = n_bits
        self.max_steps = n_bits if max_steps is None else max_steps
        self.observation_space = _goal_space(0.0, 1.0, n_bits)  # type: ignore[assignment]
        self.action_space = spaces.Discrete(n_bits)
        self.state = np.zeros(n_bits, dtype=np.float32)
        self.goal = np.zeros(n_bits, dtype=np.float32)
        self.steps = 0

    def _obs(self) -> GoalObs:
        return {
            "observation": self.state.copy(),
            "achieved_goal": self.state.copy(),
            "desired_goal": self.goal.copy(),
        }

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[GoalObs, dict[str, Any]]:
        super().reset(seed=seed)
        self.state = self.np_random.integers(0, 2, self.n_bits).astype(np.float32)
        self.goal = self.state
        while (self.goal == self.state).all():
            self.goal = self.np_random.integers(0, 2, self.n_bits).astype(np.float32)
        self.steps = 0
        return self._obs(), {}

    def step(self, action: Any) -> tuple[GoalObs, float, bool, bool, dict[str, Any]]:
        i = int(action)
        if not 0 <= i < self.n_bits:
            raise ValueError(f"action must be a bit in [0, {self.n_bits}), got {action!r}")
        self.state = self.state.copy()
        self.state[i] = 1.0 - self.state[i]
        self.steps += 1
        reward = float(self.compute_reward(self.state, self.goal, {}))
        success = reward == 0.0
        truncated = not success and self.steps >= self.max_steps
        return self._obs(), reward, success, truncated, {"is_success": success}

    def compute_reward(self, achieved_goal: ArrayLike, desired_goal: ArrayLike, info: Any) -> Any:
        """``-1`` where any bit differs, ``0`` where all match, over the last axis."""
        differ = (np.asarray(achieved_goal) != np.asarray(desired_goal)).any(axis=-1)
        return np.where(differ, -1.0, 0.0)


class PointReach(GoalEnv):
    """A point in ``[-1, 1]^2`` steered by velocity actions to a goal at least 0.5 away."""

    STEP, RADIUS = 0.1, 0.1

    def __init__(self, max_steps: int = 50) -> None:
        self.max_steps = max_steps
        self.observation_space = _goal_space(-1.0, 1.0, 2)  # type: ignore[assignment]
        self.action_space = spaces.Box(-1.0, 1.0, shape=(2,), dtype=np.float32)
        self.position = np.zeros(2, dtype=np.float32)
        self.goal = np.zeros(2, dtype=np.float32)
        self.steps = 0

    def _obs(self) -> GoalObs:
        return {
            "observation": self.position.copy(),
            "achieved_goal": self.position.copy(),
            "desired_goal": self.goal.copy(),
        }

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[GoalObs, dict[str, Any]]:
        super().reset(seed=seed)
        self.position = self.np_random.uniform(-1, 1, 2).astype(np.float32)
        self.goal = self.position
        while np.linalg.norm(self.goal - self.position) < 0.5:
            self.goal = self.np_random.uniform(-1, 1, 2).astype(np.float32)
        self.steps = 0
        return self._obs(), {}

    def step(self, action: Any) -> tuple[GoalObs, float, bool, bool, dict[str, Any]]:
        move = np.clip(np.asarray(action, dtype=np.float32), -1.0, 1.0) * self.STEP
        self.position = np.clip(self.position + move, -1.0, 1.0).astype(np.float32)
        self.steps += 1
        reward = float(self.compute_reward(self.position, self.goal, {}))
        success = reward == 0.0
        truncated = not success and self.steps >= self.max_steps
        return self._obs(), reward, success, truncated, {"is_success": success}

    def compute_reward(self, achieved_goal: ArrayLike, desired_goal: ArrayLike, info: Any) -> Any:
        """``-1`` farther than :attr:`RADIUS` from the goal, ``0`` within, over the last axis."""
        distance = np.linalg.norm(np.asarray(achieved_goal) - np.asarray(desired_goal), axis=-1)
        return np.where(distance > self.RADIUS, -1.0, 0.0)


GOAL_ENVS = {"sdm/BitFlipping-v0": BitFlipping, "sdm/PointReach-v0": PointReach}

for _gym_id, _env_class in GOAL_ENVS.items():
    if _gym_id not in gymnasium.registry:
        # No TimeLimit wrapper: the envs truncate themselves, so direct instances behave alike.
        gymnasium.register(_gym_id, f"{__name__}:{_env_class.__name__}")
