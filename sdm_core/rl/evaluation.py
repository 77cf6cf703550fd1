"""How good is a policy: the mean return over evaluation episodes with a 95% interval, and on a
tabular environment its exact expected return by dynamic programming (notes §9.1.1).

Example (the uniform policy on the landing-page MDP, exactly):
    >>> from sdm_core.envs import LandingPageMDP
    >>> env = LandingPageMDP()
    >>> pi = np.full((env.n_states, env.n_actions), 1 / env.n_actions)
    >>> round(exact_return(env.model(), pi), 3)
    5.421
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from sdm_core.dp import policy_evaluation
from sdm_core.envs import TabularModel
from sdm_core.learner import Z_95, DiscretePolicy, FloatArray
from sdm_core.rl.rollout import Actor, collect_episodes
from sdm_core.rl.vec_env import EnvSource, make_vec_env


@dataclass(frozen=True)
class Evaluation:
    """Mean undiscounted return over ``len(returns)`` episodes and its 95% half-width
    (normal approximation, ``1.96 s / sqrt(n)``)."""

    mean: float
    half_width: float
    returns: FloatArray

    @property
    def interval(self) -> tuple[float, float]:
        return self.mean - self.half_width, self.mean + self.half_width

    def __str__(self) -> str:
        return f"{self.mean:.2f} +/- {self.half_width:.2f} ({len(self.returns)} episodes)"


def summarize(returns: FloatArray) -> Evaluation:
    """An :class:`Evaluation` of the episode returns ``returns``."""
    n = len(returns)
    if n == 0:
        raise ValueError("no episodes to evaluate")
    spread = float(np.std(returns, ddof=1)) if n > 1 else math.inf
    return Evaluation(float(np.mean(returns)), Z_95 * spread / math.sqrt(n), returns)


def evaluate(
    policy: Actor,
    env: EnvSource,
    n_episodes: int = 20,
    seed: int = 0,
    n_envs: int = 4,
    deterministic: bool = True,
) -> Evaluation:
    """Run ``policy`` for ``n_episodes`` episodes on fresh copies of ``env`` seeded from
    ``seed``; deterministic (the most likely action) by default, as SB3's evaluation."""
    envs = make_vec_env(env, n_envs=min(n_envs, n_episodes))
    try:
        episodes = collect_episodes(
            envs,
            policy,
            n_episodes,
            np.random.default_rng(seed),
            seed=seed,
            deterministic=deterministic,
        )
    finally:
        envs.close()
    return summarize(np.array([episode.rewards.sum() for episode in episodes]))


def tabular_probabilities(policy: DiscretePolicy, n_states: int) -> FloatArray:
    """``pi[s, a]`` of a policy over state ids ``0 .. n_states - 1``, all actions eligible."""
    eligible = np.ones((n_states, policy.n_arms), dtype=bool)
    return policy.batch_probabilities(np.arange(n_states), eligible)


def exact_return(model: TabularModel, pi: FloatArray, gamma: float = 1.0) -> float:
    """The exact expected return ``sum_s initial(s) V^pi(s)`` of ``pi[s, a]`` (policy evaluation,
    notes §9.1.1, Algorithm 10)."""
    return model.expected_return(policy_evaluation(model.P, model.R, pi, gamma))
