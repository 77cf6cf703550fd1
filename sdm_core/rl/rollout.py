"""Collecting experience with the current policy: fixed-length rollouts into preallocated arrays
(actor-critic methods) and whole episodes (REINFORCE, evaluation).

:class:`RolloutBuffer` holds ``T`` steps of ``N`` environments as ``(T, N, ...)`` arrays written
in place: no per-step allocation. :class:`Rollout` steps the environments with a NumPy policy
(:mod:`sdm_core.rl.mlp_policy`), so acting costs no torch call; during training that policy's
arrays are views of the torch parameters and always current. For every step it stores the
critic's ``V(s_t)`` and the ``V(s_{t+1})`` that :mod:`sdm_core.rl.returns` bootstraps from:
``V`` of the next observation while the episode goes on, ``V(final_obs)`` where a time limit cut
it, and nothing where it terminated (``terminated`` masks it).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from sdm_core.learner import BoolArray, FloatArray
from sdm_core.rl.batch import Transitions
from sdm_core.rl.normalization import ObsNormalizer, RewardScaler
from sdm_core.rl.returns import gae
from sdm_core.rl.spaces import Float32Array
from sdm_core.rl.vec_env import VecEnv


class Actor(Protocol):
    """What acts in a rollout: draws actions for network inputs (log-probabilities are the
    learner's business, computed in one batch after the rollout)."""

    normalizer: ObsNormalizer

    def sample(
        self, x: Float32Array, rng: np.random.Generator, deterministic: bool = False
    ) -> NDArray[Any]: ...


Critic = Callable[[Float32Array], Float32Array]


@dataclass
class RolloutBuffer:
    """``n_steps`` steps of ``n_envs`` environments, preallocated."""

    n_steps: int
    n_envs: int
    obs_size: int
    action_shape: tuple[int, ...]
    action_dtype: type[np.generic]
    obs: Float32Array = field(init=False)
    actions: NDArray[Any] = field(init=False)
    rewards: FloatArray = field(init=False)
    values: FloatArray = field(init=False)
    next_values: FloatArray = field(init=False)
    terminated: BoolArray = field(init=False)
    truncated: BoolArray = field(init=False)

    def __post_init__(self) -> None:
        T, N = self.n_steps, self.n_envs
        self.obs = np.zeros((T, N, self.obs_size), dtype=np.float32)
        self.actions = np.zeros((T, N, *self.action_shape), dtype=self.action_dtype)
        self.rewards = np.zeros((T, N))
        self.values, self.next_values = np.zeros((T, N)), np.zeros((T, N))
        self.terminated = np.zeros((T, N), dtype=bool)
        self.truncated = np.zeros((T, N), dtype=bool)

    def advantages(self, gamma: float, lam: float) -> FloatArray:
        """GAE(gamma, lam) of every step (notes §4.4.2), shape ``(T, N)``."""
        return gae(
            self.rewards,
            self.values,
            self.next_values,
            self.terminated,
            self.truncated,
            gamma,
            lam,
        )

    def flat(self, array: NDArray[Any]) -> NDArray[Any]:
        """A ``(T, N, ...)`` array as ``(T * N, ...)`` rows (a view)."""
        return array.reshape(self.n_steps * self.n_envs, *array.shape[2:])


@dataclass
class EpisodeLog:
    """Returns and lengths of finished episodes, with the env step count at which each ended."""

    n_envs: int
    steps: list[int] = field(default_factory=list)
    returns: list[float] = field(default_factory=list)
    lengths: list[int] = field(default_factory=list)
    running_return: FloatArray = field(init=False)
    running_length: NDArray[np.int64] = field(init=False)

    def __post_init__(self) -> None:
        self.running_return = np.zeros(self.n_envs)
        self.running_length = np.zeros(self.n_envs, dtype=np.int64)

    def record(self, rewards: FloatArray, dones: BoolArray, env_steps: int) -> None:
        self.running_return += rewards
        self.running_length += 1
        if not dones.any():
            return
        for i in np.flatnonzero(dones):
            self.add(env_steps, float(self.running_return[i]), int(self.running_length[i]))
        self.running_return[dones] = 0.0
        self.running_length[dones] = 0

    def add(self, env_steps: int, episode_return: float, length: int) -> None:
        """One finished episode."""
        self.steps.append(env_steps)
        self.returns.append(episode_return)
        self.lengths.append(length)

    def recent_mean(self, episodes: int = 20) -> float:
        """The mean return of the last ``episodes`` finished episodes (NaN before any)."""
        if not self.returns:
            return float("nan")
        return float(np.mean(self.returns[-episodes:]))


class Rollout:
    """Steps ``envs`` with a NumPy actor and critic, filling a :class:`RolloutBuffer`.

    Observation normalization and reward scaling (notes §4.7.1) happen here: the buffer holds
    normalized observations (what the networks see) and scaled rewards, the episode log the raw
    returns.
    """

    def __init__(
        self,
        envs: VecEnv,
        seed: int,
        rng: np.random.Generator,
        reward_scaler: RewardScaler,
        normalizer: ObsNormalizer,
    ) -> None:
        self.envs, self.rng = envs, rng
        self.reward_scaler, self.normalizer = reward_scaler, normalizer
        self.obs = envs.reset(seed=seed)
        self.env_steps = 0
        self.episodes = EpisodeLog(envs.num_envs)

    def collect(self, buffer: RolloutBuffer, actor: Actor, critic: Critic) -> None:
        """Fill ``buffer`` with ``buffer.n_steps`` steps of every environment."""
        normalize = self.normalizer
        normalize.update(self.obs)
        x = normalize(self.obs)
        for t in range(buffer.n_steps):
            actions = actor.sample(x, self.rng)
            buffer.obs[t] = x
            buffer.actions[t] = actions
            buffer.values[t] = critic(x)[:, 0]
            step = self.envs.step(actions)
            self.env_steps += self.envs.num_envs
            self.episodes.record(step.rewards, step.dones, self.env_steps)
            buffer.rewards[t] = self.reward_scaler(step.rewards, step.dones)
            buffer.terminated[t], buffer.truncated[t] = step.terminated, step.truncated
            if step.truncated.any():  # bootstrap from where the time limit stopped the episode
                rows = np.flatnonzero(step.truncated)
                buffer.next_values[t, rows] = critic(normalize(step.final_obs[rows]))[:, 0]
            normalize.update(step.obs)
            x = normalize(step.obs)
        self.obs = step.obs
        # Where the episode goes on, V(s_{t+1}) is the next row's V(s_t) (or, after the last
        # row, V of the observation the next rollout starts from).
        going_on = ~(buffer.terminated | buffer.truncated)
        following = np.concatenate([buffer.values[1:], critic(x)[None, :, 0]])
        buffer.next_values[going_on] = following[going_on]


def collect_episodes(
    envs: VecEnv,
    actor: Actor,
    n_episodes: int,
    rng: np.random.Generator,
    seed: int | None = None,
    deterministic: bool = False,
) -> list[Transitions]:
    """``n_episodes`` whole episodes of ``actor``, each a :class:`Transitions` of its steps.

    Every sub-environment is reset, then contributes its first ``k`` episodes (``n_episodes``
    split as evenly as possible); steps past a sub-environment's quota are dropped. Counting the
    first episodes of each sub-environment, not the first to finish overall, keeps the sample
    free of the bias toward short episodes. ``obs`` are the encoded observations (before
    normalization).
    """
    if n_episodes < 1:
        raise ValueError(f"n_episodes must be at least 1, got {n_episodes}")
    N = envs.num_envs
    quota = np.full(N, n_episodes // N) + (np.arange(N) < n_episodes % N)
    steps: list[list[tuple[Any, ...]]] = [[] for _ in range(N)]
    episodes: list[Transitions] = []
    finished = np.zeros(N, dtype=np.int64)
    obs = envs.reset(seed=seed)
    while (finished < quota).any():
        actions = actor.sample(actor.normalizer(obs), rng, deterministic)
        step = envs.step(actions)
        for i in np.flatnonzero(finished < quota):
            steps[i].append(
                (
                    obs[i],
                    actions[i],
                    step.rewards[i],
                    step.final_obs[i],
                    step.terminated[i],
                    step.truncated[i],
                )
            )
            if step.dones[i]:
                episodes.append(
                    Transitions(*(np.array(column) for column in zip(*steps[i], strict=True)))
                )
                steps[i] = []
                finished[i] += 1
        obs = step.obs
    return episodes
