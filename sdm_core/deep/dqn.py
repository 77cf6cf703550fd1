"""Deep Q network (notes §9.2.3, Algorithm 17; Mnih et al. 2015) with the variants of §9.2.3 as
switches: double DQN, dueling heads, prioritized replay, n-step returns.

Minimized over ``phi`` on minibatches ``B`` of the replay buffer, with the target network
``phi_bar`` copied from ``phi`` every ``target_update_interval`` environment steps::

    y = r + discount * max_a' Q_phi_bar(s', a')                     (Algorithm 17, line 8)
    y = r + discount * Q_phi_bar(s', argmax_a' Q_phi(s', a'))       (double=True, van Hasselt
                                                                      et al. 2016)
    L = 1/|B| sum_B w_i rho(y - Q_phi(s, a))                        (line 9)

``discount`` is ``gamma^n`` for ``n``-step returns (``n_step``, the return of ``n`` rewards;
0 after a terminal step); ``rho`` is the Huber loss (Mnih et al. 2015's error clipping; ``"mse"``
for the notes' squared error); ``w_i`` are prioritized replay's importance weights (1 when
uniform). ``dueling=True`` splits the last layer into ``V_phi(s) + A_phi(s, a) - mean_a A``
(Wang et al. 2016). ``prioritized=True`` samples ``P(i) ~ (|delta_i| + eps)^alpha`` (Schaul et
al. 2016), annealing ``beta`` from ``prioritized_beta`` to 1 over the run.

Behaviour is epsilon-greedy (notes §9.2.1): ``epsilon`` decays linearly from
``exploration_initial_eps`` to ``exploration_final_eps`` over the first
``exploration_fraction`` of the run, then stays. Defaults are SB3's (Mnih et al.'s, scaled to
small tasks); :data:`CARTPOLE` holds rl-baselines3-zoo's CartPole-v1 settings.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor, nn

from sdm_core.deep.common import Progress, check_unit, clip_grad_norm, torch_threads
from sdm_core.deep.off_policy import (
    OffPolicyConfig,
    OffPolicyResult,
    collect_and_learn,
    finish,
    frozen_copy,
    minibatch,
    polyak,
    start,
)
from sdm_core.rl.replay import ReplaySample
from sdm_core.rl.spaces import Float32Array
from sdm_core.rl.vec_env import EnvSource

LOSSES = ("huber", "mse")


@dataclass
class Config(OffPolicyConfig):
    """DQN hyperparameters (SB3's defaults) and the §9.2.3 switches."""

    hidden_sizes: tuple[int, ...] = (64, 64)
    learning_rate: float = 1e-4
    buffer_size: int = 1_000_000
    learning_starts: int = 100
    batch_size: int = 32
    tau: float = 1.0
    train_freq: int = 4
    gradient_steps: int = 1
    target_update_interval: int = 10_000
    exploration_fraction: float = 0.1
    exploration_initial_eps: float = 1.0
    exploration_final_eps: float = 0.05
    max_grad_norm: float | None = 10.0
    loss: str = "huber"
    double: bool = False
    dueling: bool = False
    prioritized: bool = False
    prioritized_alpha: float = 0.6
    prioritized_beta: float = 0.4
    n_step: int = 1

    def __post_init__(self) -> None:
        self.check()
        check_unit(self, "exploration_fraction", "exploration_initial_eps")
        check_unit(self, "exploration_final_eps", "prioritized_beta")
        if self.target_update_interval < 1 or self.n_step < 1:
            raise ValueError("target_update_interval and n_step must be at least 1")
        if self.loss not in LOSSES:
            raise ValueError(f"loss must be one of {LOSSES}, got {self.loss!r}")
        if self.prioritized_alpha <= 0:
            raise ValueError(f"prioritized_alpha must be positive, got {self.prioritized_alpha}")


#: rl-baselines3-zoo's DQN settings for CartPole-v1 (hyperparams/dqn.yml), for 50k steps.
CARTPOLE = Config(
    learning_rate=2.3e-3,
    batch_size=64,
    buffer_size=100_000,
    learning_starts=1000,
    gamma=0.99,
    target_update_interval=10,
    train_freq=256,
    gradient_steps=128,
    exploration_fraction=0.16,
    exploration_final_eps=0.04,
    hidden_sizes=(256, 256),
)


class QNetwork(nn.Module):
    """``Q_phi(s, .)``: a ReLU trunk, then one linear layer to the ``K`` action values or, with
    ``dueling``, a value and an advantage layer combined as ``V + A - mean(A)``."""

    def __init__(self, n_inputs: int, hidden_sizes: Sequence[int], n_actions: int, dueling: bool):
        super().__init__()
        layers: list[nn.Module] = []
        for fan_in, fan_out in zip([n_inputs, *hidden_sizes[:-1]], hidden_sizes, strict=True):
            layers += [nn.Linear(fan_in, fan_out), nn.ReLU()]
        self.trunk = nn.Sequential(*layers)
        self.dueling = dueling
        self.head = nn.Linear(hidden_sizes[-1], n_actions)  # A_phi when dueling
        self.value = nn.Linear(hidden_sizes[-1], 1) if dueling else None

    def forward(self, x: Tensor) -> Tensor:
        z = self.trunk(x)
        out: Tensor = self.head(z)
        if self.value is not None:  # Wang et al. 2016, Eq. 9
            out = self.value(z) + out - out.mean(dim=1, keepdim=True)
        return out

    def arrays(self) -> dict[str, NDArray[np.float32]]:
        """The network as one plain MLP ``actor.{i}.*`` (a dueling head folds exactly into one
        linear layer: ``W = W_A - mean_rows(W_A) + w_V``), for the saved greedy policy."""
        arrays: dict[str, NDArray[np.float32]] = {}
        linears = [m for m in self.trunk if isinstance(m, nn.Linear)]
        for i, layer in enumerate(linears):
            arrays[f"actor.{i}.weight"] = layer.weight.detach().numpy().copy()
            arrays[f"actor.{i}.bias"] = layer.bias.detach().numpy().copy()
        W, b = self.head.weight.detach().numpy(), self.head.bias.detach().numpy()
        if self.value is not None:
            W_v, b_v = self.value.weight.detach().numpy(), self.value.bias.detach().numpy()
            W, b = W - W.mean(axis=0) + W_v, b - b.mean() + b_v
        arrays[f"actor.{len(linears)}.weight"], arrays[f"actor.{len(linears)}.bias"] = (
            W.copy(),
            b.copy(),
        )
        return arrays


class NumpyQ:
    """``Q_phi(s, .)`` in NumPy on views of the torch parameters (acting costs no torch call)."""

    def __init__(self, net: QNetwork) -> None:
        linears = [m for m in net.trunk if isinstance(m, nn.Linear)]
        self.layers = [(m.weight.detach().numpy(), m.bias.detach().numpy()) for m in linears]
        self.W, self.b = net.head.weight.detach().numpy(), net.head.bias.detach().numpy()
        self.value = (
            None
            if net.value is None
            else (net.value.weight.detach().numpy(), net.value.bias.detach().numpy())
        )

    def __call__(self, x: Float32Array) -> Float32Array:
        for W, b in self.layers:
            x = np.maximum(x @ W.T + b, np.float32(0.0))
        out: Float32Array = x @ self.W.T + self.b
        if self.value is not None:
            W_v, b_v = self.value
            out = x @ W_v.T + b_v + out - out.mean(axis=1, keepdims=True)
        return out


def bootstrap(Q_next_target: Tensor, Q_next_online: Tensor | None = None) -> Tensor:
    """The value a target bootstraps from: ``max_a' Q_phi_bar(s', a')`` (the max estimator,
    biased upward by the estimates' noise, notes §9.2.3 "Overestimation bias"), or with the
    online network's values, ``Q_phi_bar(s', argmax_a' Q_phi(s', a'))`` (double DQN: one
    estimate picks the action, an independent one values it)."""
    if Q_next_online is None:
        return Q_next_target.max(dim=1).values
    best = Q_next_online.argmax(dim=1, keepdim=True)
    return Q_next_target.gather(1, best)[:, 0]


def epsilon(config: Config, env_steps: int, total_steps: int) -> float:
    """The linear epsilon schedule (see the module docstring)."""
    fraction = min(1.0, env_steps / max(1.0, config.exploration_fraction * total_steps))
    start_eps, end_eps = config.exploration_initial_eps, config.exploration_final_eps
    return start_eps + fraction * (end_eps - start_eps)


def train(
    env: EnvSource,
    config: Config | None = None,
    steps: int = 100_000,
    seed: int = 0,
    progress: Progress | None = None,
) -> OffPolicyResult:
    """Train DQN for ``steps`` environment steps; the result's policy is greedy in ``Q``."""
    config = config or Config()
    with torch_threads(1):
        return _train(env, config, steps, seed, progress)


def _train(
    env: EnvSource, config: Config, steps: int, seed: int, progress: Progress | None
) -> OffPolicyResult:
    started = time.perf_counter()
    alpha = config.prioritized_alpha if config.prioritized else 0.0
    run = start(env, config, seed, alpha=alpha, n_step=config.n_step)
    spec = run.envs.action_spec
    if not spec.discrete:
        raise ValueError("DQN needs discrete actions; use ddpg, td3 or sac for continuous ones")
    q = QNetwork(run.envs.obs_encoding.size, config.hidden_sizes, spec.n, config.dueling)
    q_target = frozen_copy(q)
    q_numpy = NumpyQ(q)
    params = list(q.parameters())
    optimizer = torch.optim.Adam(params, lr=config.learning_rate, fused=True)
    rng = run.rng
    N = run.envs.num_envs

    def explore(x: Float32Array, env_steps: int) -> NDArray[np.int64]:
        """Epsilon-greedy on the current Q (notes §9.2.1)."""
        greedy: NDArray[np.int64] = q_numpy(x).argmax(axis=1)
        random = rng.random(N) < epsilon(config, env_steps, steps)
        if random.any():
            greedy = np.where(random, rng.integers(0, spec.n, size=N), greedy)
        return greedy

    def update(sample: ReplaySample) -> NDArray[np.float64] | None:
        x, a, r, x_next, discount, w = minibatch(sample)
        with torch.no_grad():
            Q_next_online = q(x_next) if config.double else None
            y = r + discount * bootstrap(q_target(x_next), Q_next_online)  # line 8
        Q = q(x).gather(1, a[:, None])[:, 0]
        delta = y - Q
        if config.loss == "huber":
            errors = nn.functional.smooth_l1_loss(Q, y, reduction="none")
        else:
            errors = delta.pow(2)
        loss: Tensor = (w * errors).mean() if run.buffer.prioritized else errors.mean()  # line 9
        optimizer.zero_grad(set_to_none=True)
        loss.backward()  # type: ignore[no-untyped-call]
        if config.max_grad_norm is not None:
            clip_grad_norm(params, config.max_grad_norm)
        optimizer.step()
        if not run.buffer.prioritized:
            return None
        td_errors: NDArray[np.float64] = delta.detach().abs().double().numpy()
        return td_errors

    def after_env_step(env_steps: int) -> None:
        if run.buffer.prioritized:  # anneal beta to 1 (Schaul et al. 2016, §3.4)
            fraction = min(1.0, env_steps / steps)
            run.buffer.beta = config.prioritized_beta + fraction * (1.0 - config.prioritized_beta)
        if (env_steps // N) % max(config.target_update_interval // N, 1) == 0:
            polyak(q_target, q, config.tau)  # Algorithm 17, lines 10-11

    collect_and_learn(run, config, steps, explore, update, after_env_step, progress)
    return finish(
        "dqn", env, config, seed, run, started, "greedy", q.arrays(), {"q": q, "q_target": q_target}
    )
