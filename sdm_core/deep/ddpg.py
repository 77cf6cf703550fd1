"""Deep deterministic policy gradient (notes §9.2.4, Algorithm 18; Lillicrap et al. 2016), and
the deterministic actor-critic update that TD3 (:mod:`sdm_core.deep.td3`) extends with the
notes' three tricks, here as switches.

A deterministic actor ``pi_theta(s) = tanh(MLP(s))`` in ``[-1, 1]^d`` (scaled to the action
bounds when sent to the environment) solves ``max_a Q_phi(s, a)``; on minibatches ``B``::

    a' = pi_theta_bar(s') [+ clip(N(0, target_policy_noise), -c, c), clipped to [-1, 1]]
    y = r + discount * min_{j <= n_critics} Q_phi_bar_j(s', a')      (Algorithm 18, line 8)
    phi <- phi - alpha grad_phi 1/|B| sum_B sum_j (y - Q_phi_j(s, a))^2   (line 9)
    every policy_delay updates:
        theta <- theta + alpha grad_theta 1/|B| sum_B Q_phi_1(s, pi_theta(s))
        phi_bar <- (1 - tau) phi_bar + tau phi,  theta_bar <- (1 - tau) theta_bar + tau theta
                                                                      (lines 10-11)

``discount`` is ``gamma`` (0 after a terminal step; a time limit keeps it). Exploration adds
``N(0, action_noise)`` to the actor's action (notes §9.2.4, "Exploration"), clipped to the
bounds. DDPG is ``n_critics=1, policy_delay=1, target_policy_noise=0``. Defaults are SB3's;
:data:`PENDULUM` holds rl-baselines3-zoo's Pendulum-v1 settings.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor

from sdm_core.deep.common import Progress, check_positive, torch_threads
from sdm_core.deep.networks import Critics, mlp, numpy_mlp
from sdm_core.deep.off_policy import (
    OffPolicyConfig,
    OffPolicyResult,
    collect_and_learn,
    finish,
    frozen_copy,
    minibatch,
    mlp_arrays,
    polyak,
    start,
)
from sdm_core.rl.mlp_policy import SquashedMLPPolicy
from sdm_core.rl.normalization import ObsNormalizer
from sdm_core.rl.replay import ReplaySample
from sdm_core.rl.spaces import Float32Array
from sdm_core.rl.vec_env import EnvSource


@dataclass
class Config(OffPolicyConfig):
    """DDPG hyperparameters (SB3's defaults) and the TD3 switches (off)."""

    hidden_sizes: tuple[int, ...] = (400, 300)
    learning_rate: float = 1e-3
    action_noise: float = 0.1
    n_critics: int = 1
    policy_delay: int = 1
    target_policy_noise: float = 0.0
    target_noise_clip: float = 0.5

    def __post_init__(self) -> None:
        self.check()
        check_positive(self, "n_critics", "policy_delay")
        if self.action_noise < 0 or self.target_policy_noise < 0 or self.target_noise_clip < 0:
            raise ValueError("action_noise, target_policy_noise and target_noise_clip must be >= 0")


#: rl-baselines3-zoo's DDPG settings for Pendulum-v1 (hyperparams/ddpg.yml), for 20k steps.
PENDULUM = Config(
    gamma=0.98,
    buffer_size=200_000,
    learning_starts=10_000,
    action_noise=0.1,
    learning_rate=1e-3,
    hidden_sizes=(400, 300),
)


def train(
    env: EnvSource,
    config: Config | None = None,
    steps: int = 100_000,
    seed: int = 0,
    progress: Progress | None = None,
) -> OffPolicyResult:
    """Train DDPG for ``steps`` environment steps."""
    config = config or Config()
    with torch_threads(1):
        return train_deterministic("ddpg", env, config, steps, seed, progress)


def train_deterministic(
    name: str, env: EnvSource, config: Config, steps: int, seed: int, progress: Progress | None
) -> OffPolicyResult:
    """The loop of Algorithm 18 with the TD3 switches of ``config`` (see the module docstring)."""
    started = time.perf_counter()
    run = start(env, config, seed)
    spec, encoding = run.envs.action_spec, run.envs.obs_encoding
    if spec.discrete:
        raise ValueError(f"{name} needs continuous (Box) actions; use dqn for discrete ones")
    d = spec.n
    actor = mlp([encoding.size, *config.hidden_sizes, d], "relu", False, 1.0)
    critics = Critics(config.n_critics, encoding.size + d, config.hidden_sizes)
    actor_target, critics_target = frozen_copy(actor), frozen_copy(critics)
    actor_optimizer = torch.optim.Adam(actor.parameters(), lr=config.learning_rate, fused=True)
    critic_optimizer = torch.optim.Adam(critics.parameters(), lr=config.learning_rate, fused=True)
    acting = SquashedMLPPolicy(
        encoding, spec, numpy_mlp(actor, "relu"), ObsNormalizer(encoding.size, enabled=False)
    )
    rng = run.rng
    updates = 0

    def explore(x: Float32Array, env_steps: int) -> NDArray[np.float64]:
        """``pi_theta(s) + N(0, sigma)``, clipped to the bounds (notes §9.2.4)."""
        action = acting.unit_action(x, rng, deterministic=True)
        noisy: NDArray[np.float64] = np.clip(
            action + config.action_noise * rng.standard_normal(action.shape), -1.0, 1.0
        )
        return noisy

    def update(sample: ReplaySample) -> None:
        nonlocal updates
        x, a, r, x_next, discount, _ = minibatch(sample)
        with torch.no_grad():
            a_next = torch.tanh(actor_target(x_next))
            if config.target_policy_noise > 0:  # target policy smoothing (TD3)
                noise = torch.randn_like(a_next) * config.target_policy_noise
                c = config.target_noise_clip
                a_next = (a_next + noise.clamp(-c, c)).clamp(-1.0, 1.0)
            Q_next = critics_target(x_next, a_next).min(dim=0).values  # clipped double Q (TD3)
            y = r + discount * Q_next  # line 8
        critic_loss = (critics(x, a) - y).pow(2).mean(dim=1).sum()  # line 9
        critic_optimizer.zero_grad(set_to_none=True)
        critic_loss.backward()
        critic_optimizer.step()
        updates += 1
        if updates % config.policy_delay == 0:  # delayed policy updates (TD3)
            critics.requires_grad_(False)  # only the actor's gradient is wanted here
            actor_loss: Tensor = -critics(x, torch.tanh(actor(x)))[0].mean()
            actor_optimizer.zero_grad(set_to_none=True)
            actor_loss.backward()  # type: ignore[no-untyped-call]
            critics.requires_grad_(True)
            actor_optimizer.step()
            polyak(critics_target, critics, config.tau)  # lines 10-11
            polyak(actor_target, actor, config.tau)

    collect_and_learn(run, config, steps, explore, update, progress=progress)
    networks = {"actor": actor, "critics": critics, "actor_target": actor_target}
    return finish(name, env, config, seed, run, started, "squashed", mlp_arrays(actor), networks)
