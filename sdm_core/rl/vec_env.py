"""``N`` environments stepped together, over Gymnasium's vector API, with time limits done right.

Gymnasium vector environments reset a finished sub-environment in one of three ways (their
``autoreset_mode``): in the same step, handing the final observation in ``info["final_obs"]``
(``SAME_STEP``); on the next call to ``step``, which then ignores that sub-environment's action
and returns a reset observation with reward 0 (``NEXT_STEP``, Gymnasium's default); or never
(``DISABLED``). :class:`VecEnv` turns all three into one contract: every call to :meth:`step` is
one real step of every sub-environment; the observations it returns are those to act on next (a
new episode's first where one ended), and :attr:`VecStep.final_obs` holds, where an episode
ended, the observation it ended in. With ``NEXT_STEP`` and ``DISABLED`` the finished
sub-environments are reset at once through ``reset(options={"reset_mask": done})``.

The final observation is what a time limit needs: a truncated episode did not reach a terminal
state, so its last step's target is ``r + gamma V(final_obs)``, not ``r`` (Pardo et al. 2018).
Treating it as terminal teaches the critic that states near the limit are worth nothing.

``make_env(name)`` builds one environment: an sdm sequential environment by name
(:data:`sdm_core.envs.SEQUENTIAL_ENVS`) or any Gymnasium id; :func:`make_vec_env` builds ``N``
of them in a ``SyncVectorEnv``.

Example:
    >>> envs = make_vec_env("CartPole-v1", n_envs=2)
    >>> obs = envs.reset(seed=0)
    >>> step = envs.step(np.array([0, 1]))
    >>> obs.shape, step.obs.shape, step.rewards.tolist()
    ((2, 4), (2, 4), [1.0, 1.0])
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import gymnasium
import numpy as np
from gymnasium.vector import AutoresetMode, SyncVectorEnv, VectorEnv
from numpy.typing import NDArray

from sdm_core.envs import ENVS, SEQUENTIAL_ENVS
from sdm_core.learner import BoolArray, FloatArray
from sdm_core.rl.spaces import ActionSpec, Float32Array, ObsEncoding

EnvSource = str | Callable[[], gymnasium.Env[Any, Any]]


def make_env(env: EnvSource) -> gymnasium.Env[Any, Any]:
    """An sdm environment by name, any registered Gymnasium id, or a factory's environment."""
    if callable(env):
        return env()
    if env in SEQUENTIAL_ENVS:
        env_class: Callable[[], gymnasium.Env[Any, Any]] = ENVS[env].factory
        return env_class()
    try:
        return gymnasium.make(env)
    except gymnasium.error.Error as error:
        raise ValueError(
            f"unknown environment {env!r}: not an sdm environment ({', '.join(SEQUENTIAL_ENVS)}) "
            f"nor a registered Gymnasium id ({error})"
        ) from None


@dataclass(frozen=True, slots=True)
class VecStep:
    """What one step of ``N`` environments returned, rows per sub-environment.

    ``obs``: the observations to act on next (already reset where an episode ended);
    ``final_obs``: where ``terminated | truncated``, the observation the episode ended in
    (other rows repeat ``obs``).
    """

    obs: Float32Array
    rewards: FloatArray
    terminated: BoolArray
    truncated: BoolArray
    final_obs: Float32Array

    @property
    def dones(self) -> BoolArray:
        done: BoolArray = self.terminated | self.truncated
        return done


class VecEnv:
    """A Gymnasium ``VectorEnv`` with same-step autoreset semantics and encoded observations.

    An environment whose time limit is part of its MDP (``truncation_is_terminal``, e.g. the
    landing-page MDP's session length, notes §3) reports its last step as terminated: nothing
    follows it to bootstrap from.
    """

    def __init__(self, env: VectorEnv[Any, Any, Any]) -> None:
        self.env = env
        first = env.envs[0].unwrapped if isinstance(env, SyncVectorEnv) else None
        self.truncation_is_terminal = bool(getattr(first, "truncation_is_terminal", False))
        self.num_envs = env.num_envs
        self.mode = AutoresetMode(env.metadata.get("autoreset_mode", AutoresetMode.NEXT_STEP))
        self.obs_encoding = ObsEncoding.of(env.single_observation_space)
        self.action_spec = ActionSpec.of(env.single_action_space)

    def reset(self, seed: int | None = None) -> Float32Array:
        """Start every sub-environment; sub-environment ``i`` is seeded ``seed + i``."""
        obs, _ = self.env.reset(seed=seed)
        return self.obs_encoding.encode(obs)

    def step(self, actions: NDArray[Any]) -> VecStep:
        """One step of every sub-environment with ``actions`` (continuous ones clipped)."""
        obs, rewards, terminated, truncated, info = self.env.step(self.action_spec.to_env(actions))
        done = terminated | truncated
        if self.truncation_is_terminal:
            terminated, truncated = done, np.zeros_like(truncated)
        encoded = self.obs_encoding.encode(obs, check=False)
        final_obs = encoded
        if done.any():
            if self.mode == AutoresetMode.SAME_STEP:
                final_obs = encoded.copy()
                for i in np.flatnonzero(info["_final_obs"]):
                    final_obs[i] = self.obs_encoding.encode(info["final_obs"][i], check=False)[0]
            else:  # the observations are the final ones: reset those sub-environments now
                reset_obs, _ = self.env.reset(options={"reset_mask": done})
                encoded = self.obs_encoding.encode(reset_obs, check=False)
        return VecStep(
            obs=encoded,
            rewards=rewards,
            terminated=terminated,
            truncated=truncated,
            final_obs=final_obs,
        )

    def close(self) -> None:
        self.env.close()


def make_vec_env(
    env: EnvSource,
    n_envs: int,
    autoreset_mode: AutoresetMode = AutoresetMode.SAME_STEP,
) -> VecEnv:
    """``n_envs`` copies of ``env`` (see :func:`make_env`) in a ``SyncVectorEnv``."""
    if n_envs < 1:
        raise ValueError(f"n_envs must be at least 1, got {n_envs}")
    make_env(env).close()  # fail here, with a clear message, on an unknown name
    vector = SyncVectorEnv(
        [lambda: make_env(env) for _ in range(n_envs)],
        copy=False,
        autoreset_mode=autoreset_mode,
    )
    return VecEnv(vector)
