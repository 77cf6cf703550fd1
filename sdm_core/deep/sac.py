"""Soft actor-critic (notes §9.2.5; Haarnoja et al. 2018, with the automatic temperature of
Haarnoja et al. 2018b): maximum-entropy RL with a squashed Gaussian actor and twin critics.

Objective: ``max_theta E[sum_t gamma^(t-1) r(s_t, a_t) + lambda H(pi_theta(. | s_t))]``. The
actor is ``a = tanh(u)``, ``u ~ N(mu_theta(s), sigma_theta(s)^2)``, with
``log pi(a | s) = log N(u) - sum_i log(1 - tanh(u_i)^2)``. On minibatches ``B``::

    y = r + discount * (min_{j=1,2} Q_phi_bar_j(s', a') - lambda log pi(a' | s')),
        a' ~ pi_theta(. | s')                                         (notes §9.2.5, target y)
    phi <- phi - alpha grad 1/|B| sum_B 1/2 sum_j (y - Q_phi_j(s, a))^2
    theta <- theta - alpha grad 1/|B| sum_B [lambda log pi(a~ | s) - min_j Q_phi_j(s, a~)],
        a~ = tanh(mu + sigma eps) (reparameterized)
    log lambda <- log lambda - alpha grad -log lambda (log pi(a~ | s) + H_target)   (auto)
    phi_bar <- (1 - tau) phi_bar + tau phi

``lambda`` (SB3's ``ent_coef``) is learned to keep the entropy near ``H_target = -dim(A)``
unless ``ent_coef`` fixes it. Defaults are SB3's; :data:`PENDULUM` holds rl-baselines3-zoo's
Pendulum-v1 settings (SB3's defaults with ``learning_rate = 1e-3``).
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor, nn

from sdm_core.deep.common import Progress, torch_threads
from sdm_core.deep.networks import LOG_SQRT_2PI, Critics, mlp, numpy_mlp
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

LOG_2 = math.log(2.0)


@dataclass
class Config(OffPolicyConfig):
    """SAC hyperparameters (SB3's defaults)."""

    hidden_sizes: tuple[int, ...] = (256, 256)
    learning_rate: float = 3e-4
    ent_coef: float | None = None
    ent_coef_init: float = 1.0
    target_entropy: float | None = None
    target_update_interval: int = 1

    def __post_init__(self) -> None:
        self.check()
        if self.ent_coef is not None and self.ent_coef < 0:
            raise ValueError(f"ent_coef must be >= 0 or None (learned), got {self.ent_coef}")
        if self.ent_coef_init <= 0 or self.target_update_interval < 1:
            raise ValueError("ent_coef_init must be positive, target_update_interval >= 1")


#: rl-baselines3-zoo's SAC settings for Pendulum-v1 (hyperparams/sac.yml), for 20k steps.
PENDULUM = Config(learning_rate=1e-3)


def squashed_sample(out: Tensor, d: int) -> tuple[Tensor, Tensor]:
    """``a = tanh(mu + sigma eps)`` and ``log pi(a | s)`` from the actor's outputs
    ``[mu, log sigma]`` (log sigma clipped to [-20, 2]); ``log(1 - tanh(u)^2)`` as
    ``2 (log 2 - u - softplus(-2u))``, which does not underflow."""
    mean, log_std = out[:, :d], out[:, d:].clamp(-20.0, 2.0)
    eps = torch.randn_like(mean)
    u = mean + log_std.exp() * eps
    log_prob = (-0.5 * eps.pow(2) - log_std - LOG_SQRT_2PI).sum(dim=1)
    log_prob = log_prob - (2.0 * (LOG_2 - u - nn.functional.softplus(-2.0 * u))).sum(dim=1)
    return torch.tanh(u), log_prob


def train(
    env: EnvSource,
    config: Config | None = None,
    steps: int = 100_000,
    seed: int = 0,
    progress: Progress | None = None,
) -> OffPolicyResult:
    """Train SAC for ``steps`` environment steps."""
    config = config or Config()
    with torch_threads(1):
        return _train(env, config, steps, seed, progress)


def _train(
    env: EnvSource, config: Config, steps: int, seed: int, progress: Progress | None
) -> OffPolicyResult:
    started = time.perf_counter()
    run = start(env, config, seed)
    spec, encoding = run.envs.action_spec, run.envs.obs_encoding
    if spec.discrete:
        raise ValueError("sac needs continuous (Box) actions; use dqn for discrete ones")
    d = spec.n
    actor = mlp([encoding.size, *config.hidden_sizes, 2 * d], "relu", False, 1.0)
    critics = Critics(2, encoding.size + d, config.hidden_sizes)
    critics_target = frozen_copy(critics)
    actor_optimizer = torch.optim.Adam(actor.parameters(), lr=config.learning_rate, fused=True)
    critic_optimizer = torch.optim.Adam(critics.parameters(), lr=config.learning_rate, fused=True)
    log_lambda = torch.full((1,), math.log(config.ent_coef_init), requires_grad=True)
    lambda_optimizer = torch.optim.Adam([log_lambda], lr=config.learning_rate)
    H_target = -float(d) if config.target_entropy is None else config.target_entropy
    acting = SquashedMLPPolicy(
        encoding, spec, numpy_mlp(actor, "relu"), ObsNormalizer(encoding.size, enabled=False)
    )
    rng = run.rng
    updates = 0

    def explore(x: Float32Array, env_steps: int) -> NDArray[np.float64]:
        """A draw from the squashed Gaussian (the policy explores by its own entropy)."""
        return acting.unit_action(x, rng)

    def update(sample: ReplaySample) -> None:
        nonlocal updates
        x, a, r, x_next, discount, _ = minibatch(sample)
        a_tilde, log_prob = squashed_sample(actor(x), d)
        # The temperature (automatic entropy adjustment).
        if config.ent_coef is None:
            lambda_loss = -(log_lambda * (log_prob.detach() + H_target)).mean()
            lambda_optimizer.zero_grad(set_to_none=True)
            lambda_loss.backward()  # type: ignore[no-untyped-call]
            lambda_optimizer.step()
            lam = log_lambda.detach().exp()
        else:
            lam = torch.tensor(config.ent_coef)
        # The critics' soft Bellman target.
        with torch.no_grad():  # the next actions off the graph: the actor's backward is for x only
            a_next, log_prob_next = squashed_sample(actor(x_next), d)
            Q_next = critics_target(x_next, a_next).min(dim=0).values - lam * log_prob_next
            y = r + discount * Q_next
        critic_loss = 0.5 * (critics(x, a) - y).pow(2).mean(dim=1).sum()
        critic_optimizer.zero_grad(set_to_none=True)
        critic_loss.backward()
        critic_optimizer.step()
        # The actor, through the reparameterized action (the critics' weights held: their
        # gradients would be thrown away, and cost a third of the backward pass).
        critics.requires_grad_(False)
        actor_loss: Tensor = (lam * log_prob - critics(x, a_tilde).min(dim=0).values).mean()
        actor_optimizer.zero_grad(set_to_none=True)
        actor_loss.backward()  # type: ignore[no-untyped-call]
        critics.requires_grad_(True)
        actor_optimizer.step()
        updates += 1
        if updates % config.target_update_interval == 0:
            polyak(critics_target, critics, config.tau)

    collect_and_learn(run, config, steps, explore, update, progress=progress)
    networks = {"actor": actor, "critics": critics, "log_lambda": nn.ParameterList([log_lambda])}
    return finish("sac", env, config, seed, run, started, "squashed", mlp_arrays(actor), networks)
