"""The one loop of every simulation: a learner acting in an environment, seed by seed, its steps
collected; regret and return are two reductions of what it collects.

An environment is run as episodes (:class:`Episodic`): a bandit is episodes of one round
(:class:`Rounds`: the user's context, the reward of the arm shown), a sequential environment
(the landing-page MDP of notes §3) episodes of several steps. Each step records the action, the
reward and the step's exact regret, which the environment knows: ``max_k mu(x, k) - mu(x, a)``
for a bandit (pseudo-regret, notes §2.1 Eq. 2), ``V*(s) - Q*(s, a)`` for a tabular MDP (the
performance-difference lemma: its sum over an episode has expectation ``V*(s_0) - V^pi(s_0)``).

Seeding: seed ``s`` makes one ``np.random.default_rng(s)``, spawned into the environment's
streams and one more, last, for the policy's own draws (a bandit: the users' contexts, their
rewards, the policy; an MDP: the environment, the policy). Two policies run on the same seeds
meet the same users in the same order, and the same seeds give the same runs.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np

from sdm_core.envs.base import BanditEnv
from sdm_core.learner import Decision, FloatArray, IntArray, Transition

ProgressCallback = Callable[[int], None]
"""Called with the number of steps or episodes just completed."""


class Episodic(Protocol):
    """What the loop runs: episodes of steps, each step's exact regret included.

    ``truncation_is_terminal``: the environment's time limit is part of its MDP (the step index
    is in the state, so the last step has no successor): a truncated step is learned as the end.
    Otherwise a truncated step bootstraps from its final observation, a terminal one does not.
    """

    truncation_is_terminal: bool

    def reset(self) -> Any:
        """The first observation of a new episode."""
        ...

    def step(self, action: int) -> tuple[Any, float, bool, bool, float]:
        """``(next observation, reward, terminated, truncated, regret of the action)``."""
        ...


class Actor(Protocol):
    """What acts and learns: a policy's ``select`` (a :class:`Decision`) and ``learn``."""

    def select(self, obs: Any, rng: np.random.Generator) -> Decision: ...

    def learn(self, transition: Transition) -> None: ...


class Rounds:
    """A bandit as episodes of one round: ``reset`` shows the next user's context (from the
    contexts' stream), ``step`` draws the reward of the arm shown (from the rewards' stream)."""

    streams = 2
    truncation_is_terminal = False

    def __init__(self, env: BanditEnv, rngs: list[np.random.Generator]) -> None:
        self.env = env
        self.context_rng, self.reward_rng = rngs
        self.x: Any = None
        self.mu: FloatArray = np.zeros(0)

    def reset(self) -> Any:
        self.x = self.env.sample_context(self.context_rng)
        self.mu = self.env.expected_rewards(self.x)
        return self.x

    def step(self, action: int) -> tuple[Any, float, bool, bool, float]:
        reward = self.env.sample_reward(self.x, action, self.reward_rng)
        return None, reward, True, False, float(self.mu.max() - self.mu[action])


@dataclass(frozen=True)
class Steps:
    """What one seed's run collected, one entry per step."""

    episode: IntArray
    action: IntArray
    reward: FloatArray
    regret: FloatArray

    def cumulative_regret(self) -> FloatArray:
        """``Regret(t)`` after every step (notes §2.1 Eq. 2 for a bandit)."""
        return np.cumsum(self.regret)

    def returns(self, episodes: int) -> FloatArray:
        """The return ``sum_t r_t`` of every episode (notes §3.3 Eq. 7)."""
        return np.bincount(self.episode, weights=self.reward, minlength=episodes).astype(np.float64)


def seed_streams(
    seed: int, env_streams: int
) -> tuple[list[np.random.Generator], np.random.Generator]:
    """The environment's streams and the policy's, spawned from ``seed``."""
    *env_rngs, policy_rng = np.random.default_rng(seed).spawn(env_streams + 1)
    return env_rngs, policy_rng


def rollout(
    env: Episodic,
    actor: Actor,
    episodes: int,
    rng: np.random.Generator,
    after_episode: Callable[[int], None] | None = None,
) -> Steps:
    """Run ``episodes`` episodes, the actor drawing with ``rng``; ``after_episode(done)`` is
    called after each one with the number done so far."""
    episode_ids: list[int] = []
    actions: list[int] = []
    rewards: list[float] = []
    regrets: list[float] = []
    reset, step, select, learn = env.reset, env.step, actor.select, actor.learn
    cut_off_ends = env.truncation_is_terminal
    for e in range(episodes):
        obs, done = reset(), False
        while not done:
            action = select(obs, rng).arm
            next_obs, reward, terminated, truncated, regret = step(action)
            done = terminated or truncated
            if truncated and cut_off_ends:
                terminated, truncated = True, False
            learn(Transition(obs, action, reward, next_obs, terminated, truncated))
            episode_ids.append(e)
            actions.append(action)
            rewards.append(reward)
            regrets.append(regret)
            obs = next_obs
        if after_episode is not None:
            after_episode(e + 1)
    return Steps(
        episode=np.asarray(episode_ids, dtype=np.int64),
        action=np.asarray(actions, dtype=np.int64),
        reward=np.asarray(rewards, dtype=np.float64),
        regret=np.asarray(regrets, dtype=np.float64),
    )


def reporting(
    progress: ProgressCallback | None, every: int, total: int
) -> Callable[[int], None] | None:
    """An ``after_episode`` that reports to ``progress`` every ``every`` episodes and at the
    end of ``total``."""
    if progress is None:
        return None

    def report(done: int) -> None:
        if done % every == 0:
            progress(every)
        elif done == total:
            progress(done % every)

    return report
