"""Natural policy gradient (notes §4.6.2; Kakade 2001), the Fisher solve by conjugate gradient.

Each update rolls out the current policy, estimates advantages by GAE (§4.4.2), and solves::

    max_d  g^T d   s.t.  (1/2) d^T F(theta) d <= epsilon
    d* = beta* F^{-1} g,   beta* = sqrt(2 epsilon / (g^T F^{-1} g))        (notes §4.6.2)

with ``g`` the gradient of the surrogate ``E[pi_theta(a|s) / pi_old(a|s) A]`` at ``theta_old``
(the policy gradient itself there) and ``F`` the Fisher matrix, never formed: CG uses
Fisher-vector products (:mod:`sdm_core.deep.natural`). The critic then regresses on the
lambda-returns (notes Eq. 11) for ``critic_epochs`` epochs of Adam.

TRPO (:mod:`sdm_core.deep.trpo`) keeps this loop and replaces the fixed step by a line search.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor

from sdm_core.deep.common import (
    CodeLevel,
    Progress,
    TrainResult,
    check_positive,
    check_unit,
    finish,
    fit_critic,
    linear_schedule,
    set_learning_rate,
    start,
    torch_threads,
)
from sdm_core.deep.natural import (
    NaturalStep,
    fisher_vector_product,
    flat,
    flat_grad,
    natural_step,
    set_flat,
)
from sdm_core.deep.networks import Actor, as_tensor
from sdm_core.rl.vec_env import EnvSource


@dataclass
class Config(CodeLevel):
    """NPG hyperparameters (Kakade 2001; the trust-region sizes of Schulman et al. 2015b) and
    the §4.7.1 switches."""

    n_envs: int = 1
    n_steps: int = 2048
    gamma: float = 0.99
    gae_lambda: float = 0.95
    max_kl: float = 0.01
    cg_iterations: int = 10
    cg_damping: float = 0.1
    normalize_advantage: bool = True
    critic_learning_rate: float = 1e-3
    critic_epochs: int = 10
    critic_batch_size: int = 128
    adam_eps: float = 1e-5
    max_grad_norm: float | None = None

    def __post_init__(self) -> None:
        self.check()
        check_positive(self, "n_envs", "n_steps", "max_kl", "cg_iterations")
        check_positive(self, "critic_learning_rate", "critic_epochs", "critic_batch_size")
        check_unit(self, "gamma", "gae_lambda")


@dataclass(frozen=True)
class PolicyUpdate:
    """What one policy update did: the mean KL from the old policy and the surrogate's gain,
    both measured after the step; ``accepted`` is False when TRPO's line search kept
    ``theta_old``."""

    kl: float
    improvement: float
    accepted: bool
    step_fraction: float

    def as_dict(self) -> dict[str, float]:
        return {
            "kl": self.kl,
            "improvement": self.improvement,
            "accepted": float(self.accepted),
            "step_fraction": self.step_fraction,
        }


class Surrogate:
    """``L(theta) = E[pi_theta(a|s) / pi_old(a|s) A]`` and ``E_s D_KL(pi_old || pi_theta)`` on one
    batch, with ``pi_old`` the actor's current parameters (notes §4.6.3, ``J-hat``)."""

    def __init__(self, actor: Actor, obs: Tensor, actions: Tensor, advantages: Tensor) -> None:
        self.actor, self.obs, self.actions, self.A = actor, obs, actions, advantages
        with torch.no_grad():
            self.old_out = actor(obs)
            self.old_log_prob = actor.log_prob(self.old_out, actions)
            self.old_log_std = actor.log_std.detach().clone()

    def value_and_kl(self) -> tuple[Tensor, Tensor]:
        out = self.actor(self.obs)
        ratio = (self.actor.log_prob(out, self.actions) - self.old_log_prob).exp()
        kl = self.actor.kl(self.old_out, out, self.old_log_std).mean()
        return (ratio * self.A).mean(), kl


def policy_parameters(actor: Actor) -> list[torch.nn.Parameter]:
    return [p for p in actor.parameters() if p.numel()]


def natural_step_of(surrogate: Surrogate, config: Config) -> tuple[NaturalStep, Tensor, float]:
    """The natural step at ``theta_old``, the flat ``theta_old`` and ``L(theta_old)``."""
    params = policy_parameters(surrogate.actor)
    L_old, kl = surrogate.value_and_kl()
    g = flat_grad(L_old, params, create_graph=False, retain_graph=True)
    fvp = fisher_vector_product(kl, params, config.cg_damping)  # F v: the KL's Hessian times v
    step = natural_step(g, fvp, config.max_kl, config.cg_iterations)
    return step, flat(params).detach().clone(), float(L_old.detach())


def natural_policy_step(surrogate: Surrogate, config: Config) -> PolicyUpdate:
    """``theta <- theta_old + beta* F^{-1} g`` (notes §4.6.2), no line search."""
    step, theta_old, L_old = natural_step_of(surrogate, config)
    set_flat(policy_parameters(surrogate.actor), theta_old + step.full_step)
    with torch.no_grad():
        L_new, kl = surrogate.value_and_kl()
    return PolicyUpdate(
        kl=float(kl), improvement=float(L_new) - L_old, accepted=True, step_fraction=1.0
    )


PolicyStep = Callable[[Surrogate, Config], PolicyUpdate]


def train(
    env: EnvSource,
    config: Config | None = None,
    steps: int = 100_000,
    seed: int = 0,
    progress: Progress | None = None,
) -> TrainResult:
    """Train NPG for ``steps`` environment steps (rounded up to whole rollouts)."""
    config = config or Config()
    with torch_threads(1):
        return train_natural("npg", natural_policy_step, env, config, steps, seed, progress)


def train_natural(
    algorithm: str,
    policy_step: PolicyStep,
    env: EnvSource,
    config: Config,
    steps: int,
    seed: int,
    progress: Progress | None,
) -> TrainResult:
    """The loop of NPG and TRPO: roll out, GAE, one ``policy_step``, refit the critic."""
    started = time.perf_counter()
    run = start(env, config, seed)
    actor, critic, buffer = run.actor, run.critic, run.buffer
    optimizer = torch.optim.Adam(
        critic.parameters(), lr=config.critic_learning_rate, eps=config.adam_eps, fused=True
    )
    shuffle = np.random.default_rng(run.seeds.policy.spawn(1)[0])
    n_updates = -(-steps // (config.n_envs * config.n_steps))
    diagnostics: list[dict[str, float]] = []

    for update in range(n_updates):
        lr = linear_schedule(config.critic_learning_rate, update / n_updates, config.anneal_lr)
        set_learning_rate(optimizer, lr)

        # 1. Roll out pi_old; GAE advantages and lambda-returns (notes §4.4.2).
        run.rollout.collect(buffer, run.actor_np, run.critic_np)
        obs = torch.from_numpy(buffer.flat(buffer.obs))
        actions = as_tensor(buffer.flat(buffer.actions))
        A = as_tensor(buffer.flat(buffer.advantages(config.gamma, config.gae_lambda)))
        returns = A + as_tensor(buffer.flat(buffer.values))
        if config.normalize_advantage:
            A = (A - A.mean()) / (A.std() + 1e-8)

        # 2. The policy step under the KL constraint, then the critic's regression (Eq. 11).
        record = policy_step(Surrogate(actor, obs, actions, A), config)
        fit_critic(
            critic,
            optimizer,
            obs,
            returns,
            config.critic_epochs,
            config.critic_batch_size,
            shuffle,
        )
        diagnostics.append(record.as_dict())
        if progress is not None:
            progress(run.rollout.env_steps, run.rollout.episodes.recent_mean())

    return finish(algorithm, env, config, seed, run, started, diagnostics)
