"""What the policy-gradient algorithms share: the code-level switches of notes §4.7.1, building
the environments, networks and rollout from one seed, the result of a run (a policy you can
save, load and serve), and the critic's regression on returns (notes Eq. 11).

The switches of Engstrom et al. (2020, §3), each a field of every actor-critic config:

==================  ===========================================================================
``ortho_init``      orthogonal weights (gain sqrt 2, 0.01 on the policy output, 1 on V), zero bias
``tanh``            tanh activations (``False``: ReLU)
``normalize_obs``   observations standardized by running statistics, then clipped to
                    ``+/- clip_obs``; the statistics are saved with the policy
``scale_rewards``   rewards divided by the running std of the discounted return, clipped to
                    ``+/- clip_reward``
``anneal_lr``       learning rate decayed linearly to 0 over the run
``max_grad_norm``   gradients clipped to this global norm (``None``: no clipping)
``clip_range_vf``   PPO: value predictions clipped around the old ones (``None``: off)
==================  ===========================================================================
"""

from __future__ import annotations

import contextlib
import dataclasses
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from threadpoolctl import threadpool_limits
from torch import nn

from sdm_core.deep.networks import Actor, as_tensor, critic, linear_layers, numpy_mlp
from sdm_core.rl.mlp_policy import MLP, MLPPolicy, read_policy_files, save_policy
from sdm_core.rl.normalization import ObsNormalizer, RewardScaler
from sdm_core.rl.rollout import EpisodeLog, Rollout, RolloutBuffer
from sdm_core.rl.seeding import Seeds
from sdm_core.rl.spaces import ActionSpec, ObsEncoding
from sdm_core.rl.vec_env import EnvSource, VecEnv, make_vec_env

#: Called after each update with the env steps so far and the recent mean episode return.
Progress = Callable[[int, float], None]


@dataclass
class CodeLevel:
    """The §4.7.1 switches and the network shape, shared by every actor-critic config."""

    hidden_sizes: tuple[int, ...] = (64, 64)
    ortho_init: bool = True
    tanh: bool = True
    normalize_obs: bool = False
    clip_obs: float = 10.0
    scale_rewards: bool = False
    clip_reward: float = 10.0
    anneal_lr: bool = False
    max_grad_norm: float | None = 0.5
    log_std_init: float = 0.0

    def check(self) -> None:
        """Raise ValueError naming the first bad value (every config calls it)."""
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if isinstance(value, bool) or value is None or isinstance(value, tuple):
                continue
            if isinstance(value, int | float) and value < 0 and f.name != "log_std_init":
                raise ValueError(f"{f.name} must not be negative, got {value}")
        if not self.hidden_sizes or min(self.hidden_sizes) < 1:
            raise ValueError(f"hidden_sizes must be positive layer sizes, got {self.hidden_sizes}")
        if self.max_grad_norm is not None and self.max_grad_norm <= 0:
            raise ValueError(f"max_grad_norm must be positive or None, got {self.max_grad_norm}")

    @property
    def activation(self) -> str:
        return "tanh" if self.tanh else "relu"


def check_positive(config: Any, *names: str) -> None:
    for name in names:
        if not getattr(config, name) > 0:
            raise ValueError(f"{name} must be positive, got {getattr(config, name)}")


def check_unit(config: Any, *names: str) -> None:
    for name in names:
        if not 0.0 <= getattr(config, name) <= 1.0:
            raise ValueError(f"{name} must be in [0, 1], got {getattr(config, name)}")


@contextlib.contextmanager
def torch_threads(n: int) -> Iterator[None]:
    """Run with ``n`` torch and BLAS threads: one is fastest for these small networks (threads
    spinning on 256-row products cost more than they save) and leaves the other cores free."""
    before = torch.get_num_threads()
    torch.set_num_threads(n)
    try:
        with threadpool_limits(limits=n):
            yield
    finally:
        torch.set_num_threads(before)


@dataclass
class Run:
    """Everything one training run builds from its seed (see :func:`start`)."""

    envs: VecEnv
    seeds: Seeds
    actor: Actor
    critic: nn.Sequential
    normalizer: ObsNormalizer
    rollout: Rollout
    buffer: RolloutBuffer
    actor_np: MLPPolicy
    critic_np: MLP


def start(env: EnvSource, config: Any, seed: int) -> Run:
    """From an actor-critic ``config`` (a :class:`CodeLevel` with ``n_envs``, ``n_steps`` and
    ``gamma``): seed torch, build the environments, actor, critic, normalizer and a rollout
    buffer of ``n_steps`` steps per environment; the NumPy views act in the rollouts."""
    seeds = Seeds.of(seed)
    torch.manual_seed(seeds.torch)
    n_envs, n_steps = config.n_envs, config.n_steps
    envs = make_vec_env(env, n_envs)
    code: CodeLevel = config
    actor = Actor(
        envs.obs_encoding,
        envs.action_spec,
        code.hidden_sizes,
        code.activation,
        code.ortho_init,
        code.log_std_init,
    )
    value = critic(envs.obs_encoding, code.hidden_sizes, code.activation, code.ortho_init)
    normalizer = ObsNormalizer(
        envs.obs_encoding.size, enabled=code.normalize_obs, clip=code.clip_obs
    )
    scaler = RewardScaler(n_envs, config.gamma, enabled=code.scale_rewards, clip=code.clip_reward)
    spec = envs.action_spec
    buffer = RolloutBuffer(
        n_steps,
        n_envs,
        envs.obs_encoding.size,
        () if spec.discrete else (spec.n,),
        np.int64 if spec.discrete else np.float64,
    )
    rollout = Rollout(envs, seeds.env, seeds.policy_rng(), scaler, normalizer)
    return Run(
        envs=envs,
        seeds=seeds,
        actor=actor,
        critic=value,
        normalizer=normalizer,
        rollout=rollout,
        buffer=buffer,
        actor_np=actor.numpy(normalizer),
        critic_np=numpy_mlp(value, code.activation),
    )


def clip_grad_norm(params: list[nn.Parameter], max_norm: float) -> None:
    """Scale the gradients of ``params`` so that their global L2 norm is at most ``max_norm``
    (notes §4.7.1): ``torch.nn.utils.clip_grad_norm_``'s rule in two fused calls, without its
    per-call bookkeeping, which costs more than the arithmetic on networks this small."""
    grads = [p.grad for p in params if p.grad is not None]
    norm = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads)))
    torch._foreach_mul_(grads, torch.clamp(max_norm / (norm + 1e-6), max=1.0))


def linear_schedule(initial: float, progress: float, anneal: bool) -> float:
    """``initial * (1 - progress)`` when annealing (progress in [0, 1]), else ``initial``."""
    return initial * (1.0 - progress) if anneal else initial


def set_learning_rate(optimizer: torch.optim.Optimizer, lr: float) -> None:
    for group in optimizer.param_groups:
        group["lr"] = lr


def fit_critic(
    value: nn.Sequential,
    optimizer: torch.optim.Optimizer,
    obs: torch.Tensor,
    returns: torch.Tensor,
    epochs: int,
    batch_size: int,
    rng: np.random.Generator,
) -> float:
    """Regress ``V_psi(s_t)`` on the targets (notes Eq. 11): ``epochs`` passes over shuffled
    minibatches; returns the last minibatch's loss."""
    n = len(obs)
    loss = torch.zeros(())
    for _ in range(epochs):
        order = torch.from_numpy(rng.permutation(n))
        for start_row in range(0, n, batch_size):
            rows = order[start_row : start_row + batch_size]
            loss = (value(obs[rows])[:, 0] - returns[rows]).pow(2).mean()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
    return float(loss.detach())


@dataclass
class TrainResult:
    """A finished run: the trained networks, the episodes it saw, its wall-clock time."""

    algorithm: str
    env: str
    config: Any
    seed: int
    actor: Actor
    critic: nn.Sequential
    normalizer: ObsNormalizer
    episodes: EpisodeLog
    env_steps: int
    seconds: float
    diagnostics: list[dict[str, float]] = field(default_factory=list)

    @property
    def policy(self) -> MLPPolicy:
        """The trained policy in NumPy (a copy: later training does not change it)."""
        return detached_policy(self)

    def save(self, path: str | Path) -> Path:
        """Save as ``policy.json`` + ``weights.npz`` in directory ``path`` (no pickle)."""
        return save_run(path, self)


def detached_policy(result: TrainResult) -> MLPPolicy:
    """A NumPy copy of the result's actor and observation statistics."""
    arrays = policy_arrays(result.actor, None)
    normalizer = ObsNormalizer.restore(
        result.normalizer.size,
        result.normalizer.to_dict(),
        {k: v.copy() for k, v in result.normalizer.arrays().items()},
    )
    actor = Actor(
        result.actor.encoding,
        result.actor.action_spec,
        result.actor.hidden_sizes,
        result.actor.activation,
    )
    load_arrays(actor, critic=None, arrays=arrays)
    return actor.numpy(normalizer)


def policy_arrays(actor: Actor, value: nn.Sequential | None) -> dict[str, NDArray[Any]]:
    """The actor's (and critic's) parameters as named NumPy copies."""
    arrays = {
        k: v.copy() for k, v in numpy_mlp(actor.net, actor.activation).arrays("actor").items()
    }
    if not actor.discrete:
        arrays["log_std"] = actor.log_std.detach().numpy().copy()
    if value is not None:
        arrays.update(
            {k: v.copy() for k, v in numpy_mlp(value, actor.activation).arrays("critic").items()}
        )
    return arrays


def load_arrays(actor: Actor, critic: nn.Sequential | None, arrays: dict[str, Any]) -> None:
    """Copy saved arrays into the networks' parameters."""
    with torch.no_grad():
        for prefix, net in (("actor", actor.net), ("critic", critic)):
            if net is None:
                continue
            for i, layer in enumerate(linear_layers(net)):
                layer.weight.copy_(as_tensor(np.asarray(arrays[f"{prefix}.{i}.weight"])))
                layer.bias.copy_(as_tensor(np.asarray(arrays[f"{prefix}.{i}.bias"])))
        if not actor.discrete:
            actor.log_std.copy_(as_tensor(np.asarray(arrays["log_std"])))


def save_run(path: str | Path, result: TrainResult) -> Path:
    config = dataclasses.asdict(result.config)
    return save_policy(
        path,
        algorithm=result.algorithm,
        env=result.env,
        encoding=result.actor.encoding,
        action_spec=result.actor.action_spec,
        hidden_sizes=result.actor.hidden_sizes,
        activation=result.actor.activation,
        normalizer=result.normalizer,
        arrays=policy_arrays(result.actor, result.critic),
        config={k: list(v) if isinstance(v, tuple) else v for k, v in config.items()},
    )


def load_actor(path: str | Path) -> Actor:
    """The torch actor of a saved policy (for fine-tuning or checks; serving needs only
    :func:`sdm_core.rl.mlp_policy.load_policy`)."""
    description, arrays = read_policy_files(path)
    actor = Actor(
        ObsEncoding.from_dict(description["observation"]),
        ActionSpec.from_dict(description["action"]),
        [int(h) for h in description["hidden_sizes"]],
        str(description["activation"]),
    )
    load_arrays(actor, critic=None, arrays=arrays)
    return actor


def env_name(env: EnvSource) -> str:
    """What a saved policy records as its environment: the id, or the factory's name."""
    return env if isinstance(env, str) else getattr(env, "__name__", "custom")


def finish(
    algorithm: str,
    env: EnvSource,
    config: Any,
    seed: int,
    run: Run,
    started: float,
    diagnostics: list[dict[str, float]] | None = None,
) -> TrainResult:
    run.envs.close()
    return TrainResult(
        algorithm=algorithm,
        env=env_name(env),
        config=config,
        seed=seed,
        actor=run.actor,
        critic=run.critic,
        normalizer=run.normalizer,
        episodes=run.rollout.episodes,
        env_steps=run.rollout.env_steps,
        seconds=time.perf_counter() - started,
        diagnostics=diagnostics or [],
    )
