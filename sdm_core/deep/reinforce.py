"""REINFORCE (notes §4.2, Algorithm 4) with the credit assignments of §4.3.

Each update collects ``N = episodes_per_update`` whole episodes with ``pi_theta`` and ascends::

    grad J(theta) ~ (1/N) sum_i sum_t grad log pi_theta(a_t^i | s_t^i) w_t^i     (Alg. 4, line 3)

where the credit ``w_t`` of each decision is (``credit=``):

- ``"whole_return"``: ``R^gamma(tau^i)``, the whole trajectory's return (§4.2);
- ``"reward_to_go"``: ``R^gamma(tau_{t:T}^i)``, only the rewards that follow the decision (§4.3);
- ``"baseline"``: ``R^gamma(tau_{t:T}^i) - V_psi(s_t)``, minus a learned value baseline fitted by
  Monte Carlo regression (notes Eq. 11) after each update.

All three are unbiased estimators of ``grad J``; §4.3 orders their variances as listed, largest
first. With a baseline, an episode cut by a time limit bootstraps its reward-to-go from
``V_psi(final obs)``; without a critic there is nothing to bootstrap from and the cut episode's
return is what was collected. Defaults: Williams (1992) leaves them open; these (Adam, 1e-3,
16 episodes) train CartPole in the time the tests allow.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from sdm_core.deep.common import (
    Progress,
    TrainResult,
    check_positive,
    check_unit,
    env_name,
    fit_critic,
    torch_threads,
)
from sdm_core.deep.networks import Actor, as_tensor, critic
from sdm_core.learner import FloatArray
from sdm_core.rl.batch import Transitions
from sdm_core.rl.normalization import ObsNormalizer
from sdm_core.rl.returns import reward_to_go, whole_returns
from sdm_core.rl.rollout import EpisodeLog, collect_episodes
from sdm_core.rl.seeding import Seeds
from sdm_core.rl.vec_env import EnvSource, make_vec_env

CREDITS = ("whole_return", "reward_to_go", "baseline")


@dataclass
class Config:
    """REINFORCE hyperparameters; ``hidden_sizes=()`` makes the policy a linear softmax (tabular
    on one-hot state ids)."""

    credit: str = "baseline"
    n_envs: int = 4
    episodes_per_update: int = 16
    gamma: float = 0.99
    learning_rate: float = 1e-3
    hidden_sizes: tuple[int, ...] = (64, 64)
    tanh: bool = True
    ortho_init: bool = True
    log_std_init: float = 0.0
    critic_learning_rate: float = 1e-3
    critic_epochs: int = 5
    critic_batch_size: int = 256

    def __post_init__(self) -> None:
        if self.credit not in CREDITS:
            raise ValueError(f"credit must be one of {CREDITS}, got {self.credit!r}")
        check_positive(self, "n_envs", "episodes_per_update", "learning_rate")
        check_positive(self, "critic_learning_rate", "critic_epochs", "critic_batch_size")
        check_unit(self, "gamma")
        if any(size < 1 for size in self.hidden_sizes):
            raise ValueError(f"hidden_sizes must be positive, got {self.hidden_sizes}")


def credit(
    episodes: list[Transitions],
    variant: str,
    gamma: float,
    values: list[FloatArray] | None = None,
    final_values: list[FloatArray] | None = None,
) -> FloatArray:
    """The credit ``w_t`` of every step of ``episodes``, concatenated (notes §4.3).

    ``values[i]``: ``V(s_t)`` along episode ``i`` and ``final_values[i]``: ``V(next_obs_t)``, both
    needed by ``"baseline"`` only (the latter used where a time limit cut the episode).
    """
    weights = []
    for i, e in enumerate(episodes):
        if variant == "whole_return":
            weights.append(whole_returns(e.rewards, e.terminated, e.truncated, gamma))
        elif variant == "reward_to_go":
            weights.append(reward_to_go(e.rewards, e.terminated, e.truncated, gamma))
        elif variant == "baseline":
            if values is None or final_values is None:
                raise ValueError("the baseline credit needs the values V(s_t) and V(next_obs_t)")
            G = reward_to_go(e.rewards, e.terminated, e.truncated, gamma, final_values[i])
            weights.append(G - values[i])
        else:
            raise ValueError(f"credit must be one of {CREDITS}, got {variant!r}")
    return np.concatenate(weights)


def surrogate(actor: Actor, obs: Tensor, actions: Tensor, w: Tensor, n_episodes: int) -> Tensor:
    """``(1/N) sum_i sum_t log pi(a_t | s_t) w_t``: its gradient is Algorithm 4's estimate."""
    return (actor.log_prob(actor(obs), actions) * w).sum() / n_episodes


def train(
    env: EnvSource,
    config: Config | None = None,
    steps: int = 100_000,
    seed: int = 0,
    progress: Progress | None = None,
) -> TrainResult:
    """Train REINFORCE for at least ``steps`` environment steps (whole updates)."""
    config = config or Config()
    with torch_threads(1):
        return _train(env, config, steps, seed, progress)


def _train(
    env: EnvSource, config: Config, steps: int, seed: int, progress: Progress | None
) -> TrainResult:
    started = time.perf_counter()
    seeds = Seeds.of(seed)
    torch.manual_seed(seeds.torch)
    envs = make_vec_env(env, config.n_envs)
    activation = "tanh" if config.tanh else "relu"
    actor = Actor(
        envs.obs_encoding,
        envs.action_spec,
        config.hidden_sizes,
        activation,
        config.ortho_init,
        config.log_std_init,
    )
    value = critic(envs.obs_encoding, config.hidden_sizes, activation, config.ortho_init)
    optimizer = torch.optim.Adam(actor.parameters(), lr=config.learning_rate, fused=True)
    critic_optimizer = torch.optim.Adam(
        value.parameters(), lr=config.critic_learning_rate, fused=True
    )
    normalizer = ObsNormalizer(envs.obs_encoding.size, enabled=False)
    actor_np, rng = actor.numpy(normalizer), seeds.policy_rng()
    log = EpisodeLog(1)
    env_steps, update = 0, 0

    while env_steps < steps:
        # 1. Collect N whole trajectories with pi_theta (Alg. 4, line 2).
        episodes = collect_episodes(
            envs, actor_np, config.episodes_per_update, rng, seed=seeds.env + update
        )
        batch = Transitions.concatenate(episodes)
        for e in episodes:
            env_steps += len(e)
            log.add(env_steps, float(e.rewards.sum()), len(e))
        obs, next_obs = as_tensor(batch.obs), as_tensor(batch.next_obs)
        actions = as_tensor(batch.actions)

        # 2. Credit each decision (notes §4.3) and ascend the gradient (Alg. 4, lines 3-4).
        values = final_values = None
        if config.credit == "baseline":
            with torch.no_grad():
                V, V_next = (
                    value(obs)[:, 0].double().numpy(),
                    value(next_obs)[:, 0].double().numpy(),
                )
            cuts = np.cumsum([len(e) for e in episodes])[:-1]
            values, final_values = np.split(V, cuts), np.split(V_next, cuts)
        w = credit(episodes, config.credit, config.gamma, values, final_values)
        loss = -surrogate(actor, obs, actions, as_tensor(w), len(episodes))
        optimizer.zero_grad(set_to_none=True)
        loss.backward()  # type: ignore[no-untyped-call]
        optimizer.step()

        # 3. Fit the baseline V_psi to the reward-to-go (notes Eq. 11).
        if config.credit == "baseline":
            assert values is not None
            targets = w + np.concatenate(values)
            fit_critic(
                value,
                critic_optimizer,
                obs,
                as_tensor(targets),
                config.critic_epochs,
                config.critic_batch_size,
                rng,
            )
        update += 1
        if progress is not None:
            progress(env_steps, log.recent_mean())

    envs.close()
    return TrainResult(
        algorithm="reinforce",
        env=env_name(env),
        config=config,
        seed=seed,
        actor=actor,
        critic=value,
        normalizer=normalizer,
        episodes=log,
        env_steps=env_steps,
        seconds=time.perf_counter() - started,
    )
