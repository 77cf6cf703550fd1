"""Proximal policy optimization (notes §4.6.3, "Clipping" and "Adaptive Lagrangian method";
Schulman et al. 2017), with the code-level optimizations of §4.7.1 as switches.

Objective, maximized over ``theta`` on data from ``pi_old`` with ``c_t = pi_theta / pi_old``::

    clip:       E[ min(c_t A_t, clip(c_t, 1 - eps, 1 + eps) A_t) ]            (notes §4.6.3)
    kl_penalty: E[ c_t A_t - beta D_KL(pi_old(. | s_t) || pi_theta(. | s_t)) ]  (notes Eq. 19)

with ``A_t`` = GAE(gamma, lam) (§4.4.2), minus ``vf_coef`` times the critic's squared error on
the lambda-returns ``A_t + V(s_t)`` and plus ``ent_coef`` times the entropy (§4.5). Each update
runs ``n_epochs`` passes of minibatch Adam steps over one rollout of ``n_envs * n_steps`` steps.
For ``kl_penalty``, ``beta`` halves when the update's KL was below ``kl_target / 1.5`` and
doubles above ``kl_target * 1.5`` (the rule of notes §4.6.3).

Defaults are the paper's MuJoCo settings (Schulman et al. 2017, Table 3) with SB3's network.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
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

OBJECTIVES = ("clip", "kl_penalty")


@dataclass
class Config(CodeLevel):
    """PPO hyperparameters (Schulman et al. 2017, Table 3) and the §4.7.1 switches."""

    n_envs: int = 1
    n_steps: int = 2048
    batch_size: int = 64
    n_epochs: int = 10
    gamma: float = 0.99
    gae_lambda: float = 0.95
    learning_rate: float = 3e-4
    objective: str = "clip"
    clip_range: float = 0.2
    anneal_clip_range: bool = False
    kl_target: float = 0.01
    kl_beta_init: float = 1.0
    ent_coef: float = 0.0
    vf_coef: float = 0.5
    clip_range_vf: float | None = None
    normalize_advantage: bool = True
    adam_eps: float = 1e-5

    def __post_init__(self) -> None:
        self.check()
        check_positive(self, "n_envs", "n_steps", "batch_size", "n_epochs", "learning_rate")
        check_positive(self, "clip_range", "kl_target", "kl_beta_init")
        check_unit(self, "gamma", "gae_lambda")
        if self.objective not in OBJECTIVES:
            raise ValueError(f"objective must be one of {OBJECTIVES}, got {self.objective!r}")


def minibatches(
    batch: int, batch_size: int, rng: np.random.Generator
) -> list[slice] | list[torch.Tensor]:
    """One epoch's minibatch rows: shuffled chunks of ``batch_size``, or the whole batch as it
    is when one minibatch holds it all (a full-batch gradient does not depend on the order)."""
    if batch_size >= batch:
        return [slice(None)]
    order = torch.from_numpy(rng.permutation(batch))
    return [order[first : first + batch_size] for first in range(0, batch, batch_size)]


def train(
    env: EnvSource,
    config: Config | None = None,
    steps: int = 100_000,
    seed: int = 0,
    progress: Progress | None = None,
) -> TrainResult:
    """Train PPO for ``steps`` environment steps (rounded up to whole rollouts)."""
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
    optimizer = torch.optim.Adam(params, lr=config.learning_rate, eps=config.adam_eps, fused=True)
    shuffle = np.random.default_rng(run.seeds.policy.spawn(1)[0])
    batch = config.n_envs * config.n_steps
    n_updates = -(-steps // batch)
    beta = config.kl_beta_init
    diagnostics: list[dict[str, float]] = []

    for update in range(n_updates):
        fraction = update / n_updates
        set_learning_rate(
            optimizer, linear_schedule(config.learning_rate, fraction, config.anneal_lr)
        )
        eps = linear_schedule(config.clip_range, fraction, config.anneal_clip_range)

        # 1. Roll out pi_old and compute GAE advantages and lambda-returns (notes §4.4.2).
        run.rollout.collect(buffer, run.actor_np, run.critic_np)
        advantages = buffer.advantages(config.gamma, config.gae_lambda)
        obs = torch.from_numpy(buffer.flat(buffer.obs))
        actions = as_tensor(buffer.flat(buffer.actions))
        old_values = as_tensor(buffer.flat(buffer.values))
        A_all = as_tensor(buffer.flat(advantages))
        returns = A_all + old_values
        with torch.no_grad():
            old_out = actor(obs)
            old_log_prob = actor.log_prob(old_out, actions)
            old_log_std = actor.log_std.detach().clone()

        # 2. n_epochs passes of minibatch steps on the surrogate objective.
        for _ in range(config.n_epochs):
            for rows in minibatches(batch, config.batch_size, shuffle):
                out = actor(obs[rows])
                log_ratio = actor.log_prob(out, actions[rows]) - old_log_prob[rows]
                ratio = log_ratio.exp()  # c_t
                A = A_all[rows]
                if config.normalize_advantage and len(A) > 1:
                    A = (A - A.mean()) / (A.std() + 1e-8)
                if config.objective == "clip":
                    surrogate = torch.min(ratio * A, ratio.clamp(1 - eps, 1 + eps) * A).mean()
                else:  # Eq. 19
                    kl = actor.kl(old_out[rows], out, old_log_std).mean()
                    surrogate = (ratio * A).mean() - beta * kl
                V = critic(obs[rows])[:, 0]
                value_error = (V - returns[rows]).pow(2)
                if config.clip_range_vf is not None:  # value clipping (notes §4.7.1)
                    V_clipped = old_values[rows] + (V - old_values[rows]).clamp(
                        -config.clip_range_vf, config.clip_range_vf
                    )
                    value_error = torch.max(value_error, (V_clipped - returns[rows]).pow(2))
                loss = -surrogate + config.vf_coef * value_error.mean()
                if config.ent_coef:  # the entropy bonus (§4.5), skipped when off
                    loss = loss - config.ent_coef * actor.entropy(out).mean()
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if config.max_grad_norm is not None:
                    clip_grad_norm(params, config.max_grad_norm)
                optimizer.step()

        # 3. Adapt the KL penalty's beta (notes §4.6.3).
        with torch.no_grad():
            update_kl = float(actor.kl(old_out, actor(obs), old_log_std).mean())
        if config.objective == "kl_penalty":
            if update_kl < config.kl_target / 1.5:
                beta /= 2.0
            elif update_kl > config.kl_target * 1.5:
                beta *= 2.0
        diagnostics.append({"kl": update_kl, "beta": beta})
        if progress is not None:
            progress(run.rollout.env_steps, run.rollout.episodes.recent_mean())

    return finish("ppo", env, config, seed, run, started, diagnostics)
