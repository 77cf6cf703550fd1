"""Advantage actor-critic, A2C (notes §4.4.1; Mnih et al. 2016, synchronous), with generalized
advantage estimation (§4.4.2) and an entropy bonus (§4.5, Eq. 12).

Each update rolls out ``n_steps`` steps of ``n_envs`` environments with the current policy and
takes one gradient step on::

    maximize  E[ log pi_theta(a_t | s_t) A_t ] + ent_coef E[ H(pi_theta(. | s_t)) ]     (Eq. 12)
    minimize  vf_coef E[ (V_psi(s_t) - (A_t + V_psi(s_t)))^2 ]                           (Eq. 11)

with ``A_t = GAE(gamma, lam)``: ``lam = 1`` (the default) is the n-step advantage of A2C,
``r_t + ... + gamma^k V(s_{t+k}) - V(s_t)`` up to the end of the rollout; ``lam = 0`` the
one-step ``r(s_t, a_t) + gamma V(s_{t+1}) - V(s_t)`` of §4.4.1. The optimizer is RMSprop as in
the paper. Defaults: Mnih et al. (2016) and SB3 (``n_steps = 5``, ``lr = 7e-4``).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import torch

from sdm_core.deep.common import (
    CodeLevel,
    Progress,
    TrainResult,
    check_positive,
    check_unit,
    clip_grad_norm,
    finish,
    linear_schedule,
    set_learning_rate,
    start,
    torch_threads,
)
from sdm_core.deep.networks import as_tensor
from sdm_core.rl.vec_env import EnvSource


@dataclass
class Config(CodeLevel):
    """A2C hyperparameters (Mnih et al. 2016; SB3's A2C) and the §4.7.1 switches."""

    n_envs: int = 8
    n_steps: int = 5
    gamma: float = 0.99
    gae_lambda: float = 1.0
    learning_rate: float = 7e-4
    ent_coef: float = 0.01
    vf_coef: float = 0.5
    normalize_advantage: bool = False
    rms_alpha: float = 0.99
    rms_eps: float = 1e-5

    def __post_init__(self) -> None:
        self.check()
        check_positive(self, "n_envs", "n_steps", "learning_rate", "rms_eps")
        check_unit(self, "gamma", "gae_lambda", "rms_alpha")


def train(
    env: EnvSource,
    config: Config | None = None,
    steps: int = 100_000,
    seed: int = 0,
    progress: Progress | None = None,
) -> TrainResult:
    """Train A2C for ``steps`` environment steps (rounded up to whole rollouts)."""
    config = config or Config()
    with torch_threads(1):
        return _train(env, config, steps, seed, progress)


def _train(
    env: EnvSource, config: Config, steps: int, seed: int, progress: Progress | None
) -> TrainResult:
    started = time.perf_counter()
    run = start(env, config, seed)
    actor, critic, buffer = run.actor, run.critic, run.buffer
    params = [p for p in (*actor.parameters(), *critic.parameters()) if p.numel()]
    optimizer = torch.optim.RMSprop(
        params, lr=config.learning_rate, alpha=config.rms_alpha, eps=config.rms_eps, foreach=True
    )
    n_updates = -(-steps // (config.n_envs * config.n_steps))
    report_every = max(1, n_updates // 200)

    for update in range(n_updates):
        lr = linear_schedule(config.learning_rate, update / n_updates, config.anneal_lr)
        set_learning_rate(optimizer, lr)

        # 1. Roll out the current policy; advantages by GAE (notes §4.4.2).
        run.rollout.collect(buffer, run.actor_np, run.critic_np)
        obs = torch.from_numpy(buffer.flat(buffer.obs))
        actions = as_tensor(buffer.flat(buffer.actions))
        A_np = buffer.advantages(config.gamma, config.gae_lambda)
        A = as_tensor(buffer.flat(A_np))
        returns = A + as_tensor(buffer.flat(buffer.values))
        if config.normalize_advantage:
            A = (A - A.mean()) / (A.std() + 1e-8)

        # 2. One gradient step on the actor-critic objective (Eq. 12 and Eq. 11).
        out = actor(obs)
        policy_gain = (actor.log_prob(out, actions) * A).mean()
        value_loss = (critic(obs)[:, 0] - returns).pow(2).mean()
        loss = -policy_gain + config.vf_coef * value_loss
        if config.ent_coef:  # Eq. 12's bonus; skipped, not multiplied by 0, when off
            loss = loss - config.ent_coef * actor.entropy(out).mean()
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if config.max_grad_norm is not None:
            clip_grad_norm(params, config.max_grad_norm)
        optimizer.step()
        if progress is not None and (update % report_every == 0 or update == n_updates - 1):
            progress(run.rollout.env_steps, run.rollout.episodes.recent_mean())

    return finish("a2c", env, config, seed, run, started)
