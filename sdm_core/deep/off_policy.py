"""What the off-policy learners (DQN, DDPG, TD3, SAC; notes §9.2.3-§9.2.5) share: the loop of
notes Algorithms 16-18 around the replay buffer, hindsight relabelling (§11.1), target-network
updates, and the result of a run (a policy you can save, load and serve).

The loop, for ``steps`` environment steps of ``n_envs`` environments::

    observe s, act a (uniformly at random for the first learning_starts steps, then the
        learner's exploration: epsilon-greedy, action noise, or the stochastic policy)
    append (s, a, r, s', discount) to Z          (n-step folded; discount 0 after a terminal
                                                  step, gamma where a time limit cut the episode)
    at an episode's end, with HER: append the relabelled transitions too
    every train_freq steps: gradient_steps times, sample B ~ Z and update

Continuous actions live in ``[-1, 1]^d`` inside the learners and the buffer (the actor's
``tanh`` range) and are scaled to the environment's bounds when sent.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import nn

from sdm_core.deep.common import Progress, check_positive, check_unit, env_name
from sdm_core.rl.mlp_policy import (
    MLP,
    CategoricalMLPPolicy,
    MLPPolicy,
    SquashedMLPPolicy,
    save_policy,
)
from sdm_core.rl.normalization import ObsNormalizer
from sdm_core.rl.replay import (
    HER_STRATEGIES,
    GoalSlices,
    NStep,
    ReplayBuffer,
    ReplaySample,
    relabel,
)
from sdm_core.rl.rollout import EpisodeLog
from sdm_core.rl.seeding import Seeds
from sdm_core.rl.spaces import ActionSpec, Float32Array, ObsEncoding
from sdm_core.rl.vec_env import EnvSource, VecEnv, make_vec_env


@dataclass
class OffPolicyConfig:
    """The replay loop's settings, shared by every off-policy config (SB3's names and defaults
    where they agree with the papers)."""

    hidden_sizes: tuple[int, ...] = (256, 256)
    learning_rate: float = 3e-4
    buffer_size: int = 1_000_000
    learning_starts: int = 100
    batch_size: int = 256
    gamma: float = 0.99
    tau: float = 0.005
    train_freq: int = 1
    gradient_steps: int = 1
    n_envs: int = 1
    her: str = "none"
    her_k: int = 4

    def check(self) -> None:
        """Raise ValueError naming the first bad value (every config calls it)."""
        check_positive(self, "learning_rate", "buffer_size", "batch_size", "train_freq")
        check_positive(self, "n_envs", "her_k")
        check_unit(self, "gamma", "tau")
        if self.learning_starts < 0 or self.gradient_steps < 0:
            raise ValueError("learning_starts and gradient_steps must not be negative")
        if not self.hidden_sizes or min(self.hidden_sizes) < 1:
            raise ValueError(f"hidden_sizes must be positive layer sizes, got {self.hidden_sizes}")
        if self.her not in HER_STRATEGIES:
            raise ValueError(f"her must be one of {HER_STRATEGIES}, got {self.her!r}")


@dataclass
class OffPolicyRun:
    """The environments, seeds, buffer and counters of one run (see :func:`start`)."""

    envs: VecEnv
    seeds: Seeds
    rng: np.random.Generator
    buffer: ReplayBuffer
    nstep: NStep
    episodes: EpisodeLog
    goals: GoalSlices | None
    goal_env: Any
    env_steps: int = 0


def start(
    env: EnvSource, config: OffPolicyConfig, seed: int, alpha: float = 0.0, n_step: int = 1
) -> OffPolicyRun:
    """Seed torch, build the environments and an empty buffer (prioritized if ``alpha > 0``)."""
    seeds = Seeds.of(seed)
    torch.manual_seed(seeds.torch)
    envs = make_vec_env(env, config.n_envs)
    spec = envs.action_spec
    buffer = ReplayBuffer(
        config.buffer_size,
        envs.obs_encoding.size,
        () if spec.discrete else (spec.n,),
        np.int64 if spec.discrete else np.float32,
        alpha=alpha,
    )
    goals, goal_env = None, None
    if config.her != "none":
        if envs.obs_encoding.kind != "goal":
            raise ValueError("her needs a goal env (dict observations with goals)")
        if n_step != 1:
            raise ValueError("her relabels one-step transitions: use n_step=1 with it")
        goal_env = envs.env.envs[0].unwrapped  # type: ignore[attr-defined]
        goals = GoalSlices(*envs.obs_encoding.goal_slices)
    return OffPolicyRun(
        envs=envs,
        seeds=seeds,
        rng=seeds.policy_rng(),
        buffer=buffer,
        nstep=NStep(n_step, config.gamma, config.n_envs),
        episodes=EpisodeLog(config.n_envs),
        goals=goals,
        goal_env=goal_env,
    )


#: The learner's exploration: network inputs and the env steps so far -> actions (discrete
#: indices, or continuous ones in [-1, 1]^d).
Explore = Callable[[Float32Array, int], NDArray[Any]]
#: One gradient step on a minibatch; returns the new TD errors for prioritized replay (or None).
Update = Callable[[ReplaySample], NDArray[Any] | None]


def collect_and_learn(
    run: OffPolicyRun,
    config: OffPolicyConfig,
    steps: int,
    explore: Explore,
    update: Update,
    after_env_step: Callable[[int], None] | None = None,
    progress: Progress | None = None,
) -> None:
    """The replay loop of notes Algorithms 16-18 (see the module docstring) for ``steps``
    environment steps (rounded up to whole steps of every environment)."""
    envs, buffer, rng = run.envs, run.buffer, run.rng
    spec = envs.action_spec
    N = envs.num_envs
    obs = envs.reset(seed=run.seeds.env)
    her = run.goals is not None
    pending: list[list[tuple[Any, Any, Any]]] = [[] for _ in range(N)]
    low, half_range = np.asarray(spec.low), 0.5 * (np.asarray(spec.high) - np.asarray(spec.low))
    report_every = max(1, 1000 // N)
    for iteration in range(-(-steps // N)):
        actions: NDArray[Any]
        if run.env_steps < config.learning_starts:
            if spec.discrete:
                actions = rng.integers(0, spec.n, size=N)
            else:
                actions = rng.uniform(-1.0, 1.0, size=(N, spec.n))
        else:
            actions = explore(obs, run.env_steps)
        step = envs.step(actions if spec.discrete else low + (actions + 1.0) * half_range)
        run.env_steps += int(N)
        dones = step.dones
        run.episodes.record(step.rewards, dones, run.env_steps)
        buffer.add(
            *run.nstep.push(obs, actions, step.rewards, step.final_obs, step.terminated, dones)
        )
        if her:
            for i in range(N):
                pending[i].append((obs[i], actions[i], step.final_obs[i]))
            for done in np.flatnonzero(dones).tolist():
                relabelled(run, config, pending[done])
                pending[done] = []
        obs = step.obs
        if after_env_step is not None:
            after_env_step(run.env_steps)
        if run.env_steps > config.learning_starts and (iteration + 1) % config.train_freq == 0:
            for _ in range(config.gradient_steps):
                sample = buffer.sample(config.batch_size, rng)
                td_errors = update(sample)
                if td_errors is not None:
                    buffer.update_priorities(sample.indices, td_errors)
        if progress is not None and (iteration + 1) % report_every == 0:
            progress(run.env_steps, run.episodes.recent_mean())


def relabelled(
    run: OffPolicyRun, config: OffPolicyConfig, episode: list[tuple[Any, Any, Any]]
) -> None:
    """Add an episode's hindsight transitions (notes §11.1) to the buffer."""
    assert run.goals is not None
    obs, actions, next_obs = (np.stack(column) for column in zip(*episode, strict=True))
    run.buffer.add(
        *relabel(
            obs,
            actions,
            next_obs,
            run.goals,
            run.goal_env.compute_reward,
            run.goal_env.compute_terminated,
            config.gamma,
            config.her,
            config.her_k,
            run.rng,
        )
    )


def polyak(target: nn.Module, source: nn.Module, tau: float) -> None:
    """``phi_bar <- (1 - tau) phi_bar + tau phi`` (notes Algorithm 18, lines 10-11; ``tau = 1``
    copies, the target update of Algorithm 17 line 11)."""
    with torch.no_grad():
        targets: list[torch.Tensor] = list(target.parameters())
        sources: list[torch.Tensor] = list(source.parameters())
        if tau >= 1.0:
            torch._foreach_copy_(targets, sources)
        else:
            torch._foreach_lerp_(targets, sources, tau)


def frozen_copy(net: nn.Module) -> nn.Module:
    """A target network: a copy of ``net`` that no optimizer moves."""
    import copy

    target = copy.deepcopy(net)
    for p in target.parameters():
        p.requires_grad_(False)
    return target


def minibatch(sample: ReplaySample) -> Iterator[torch.Tensor]:
    """The sample's arrays as float32 tensors (actions as int64 when discrete)."""
    yield torch.from_numpy(sample.obs)
    actions = sample.actions
    yield torch.from_numpy(actions if actions.dtype == np.int64 else actions.astype(np.float32))
    yield torch.from_numpy(sample.rewards.astype(np.float32))
    yield torch.from_numpy(sample.next_obs)
    yield torch.from_numpy(sample.discounts.astype(np.float32))
    yield torch.from_numpy(sample.weights.astype(np.float32))


@dataclass
class OffPolicyResult:
    """A finished off-policy run: the trained networks, the saved policy's arrays (a copy at the
    end of training), the episodes it saw, its wall-clock time."""

    algorithm: str
    env: str
    config: Any
    seed: int
    encoding: ObsEncoding
    action_spec: ActionSpec
    head: str
    arrays: dict[str, NDArray[Any]]
    networks: dict[str, nn.Module]
    episodes: EpisodeLog
    env_steps: int
    seconds: float
    diagnostics: list[dict[str, float]] = field(default_factory=list)

    @property
    def hidden_sizes(self) -> list[int]:
        return list(self.config.hidden_sizes)

    @property
    def policy(self) -> MLPPolicy:
        """The trained policy in NumPy: greedy in ``Q`` (DQN) or the squashed actor."""
        return numpy_policy(
            self.encoding, self.action_spec, self.head, self.arrays, self.hidden_sizes
        )

    def save(self, path: str | Path) -> Path:
        """Save as ``policy.json`` + ``weights.npz`` in directory ``path`` (no pickle)."""
        config = dataclasses.asdict(self.config)
        return save_policy(
            path,
            algorithm=self.algorithm,
            env=self.env,
            encoding=self.encoding,
            action_spec=self.action_spec,
            hidden_sizes=self.hidden_sizes,
            activation="relu",
            normalizer=ObsNormalizer(self.encoding.size, enabled=False),
            arrays=self.arrays,
            config={k: list(v) if isinstance(v, tuple) else v for k, v in config.items()},
            head=self.head,
        )


def numpy_policy(
    encoding: ObsEncoding,
    action_spec: ActionSpec,
    head: str,
    arrays: dict[str, NDArray[Any]],
    hidden_sizes: list[int],
) -> MLPPolicy:
    """The NumPy policy of an off-policy learner's actor arrays (``actor.{i}.*``)."""
    normalizer = ObsNormalizer(encoding.size, enabled=False)
    if action_spec.discrete:
        policy = CategoricalMLPPolicy(
            n_arms=action_spec.n,
            observation=encoding.to_dict(),
            hidden_sizes=hidden_sizes,
            activation="relu",
            head=head,
        )
        policy.load_state(arrays)
        return policy
    return SquashedMLPPolicy(
        encoding=encoding,
        action_spec=action_spec,
        actor=MLP.from_arrays(arrays, "actor", "relu"),
        normalizer=normalizer,
    )


def finish(
    algorithm: str,
    env: EnvSource,
    config: Any,
    seed: int,
    run: OffPolicyRun,
    started: float,
    head: str,
    arrays: dict[str, NDArray[Any]],
    networks: dict[str, nn.Module],
    diagnostics: list[dict[str, float]] | None = None,
) -> OffPolicyResult:
    run.envs.close()
    return OffPolicyResult(
        algorithm=algorithm,
        env=env_name(env),
        config=config,
        seed=seed,
        encoding=run.envs.obs_encoding,
        action_spec=run.envs.action_spec,
        head=head,
        arrays={k: np.array(v, dtype=np.float32) for k, v in arrays.items()},
        networks=networks,
        episodes=run.episodes,
        env_steps=run.env_steps,
        seconds=time.perf_counter() - started,
        diagnostics=diagnostics or [],
    )


def mlp_arrays(net: nn.Sequential, prefix: str = "actor") -> dict[str, NDArray[Any]]:
    """``{prefix}.{i}.weight`` / ``.bias`` copies of the linear layers of ``net``."""
    layers = [m for m in net if isinstance(m, nn.Linear)]
    arrays: dict[str, NDArray[Any]] = {}
    for i, layer in enumerate(layers):
        arrays[f"{prefix}.{i}.weight"] = layer.weight.detach().numpy().copy()
        arrays[f"{prefix}.{i}.bias"] = layer.bias.detach().numpy().copy()
    return arrays
