"""Deep RL against Stable-Baselines3 2.9.2 / sb3-contrib in the same run (issues 15 and 16).

For PPO, A2C, TRPO (CartPole-v1, 100k steps), DQN (CartPole-v1, 50k steps), SAC, TD3 and DDPG
(Pendulum-v1, 20k steps) with rl-baselines3-zoo's settings, trains this project's
implementation and SB3's with the same hyperparameters and the same step budget, one torch
thread each, alternating libraries seed by seed so that both see the same machine load. Each
trained policy plays the same 20 evaluation episodes (same seeds), acting deterministically.
Prints, per algorithm and library, the mean evaluation return over seeds with its 95% interval,
wall-clock and process CPU time, env steps/s, the ratios of ours to SB3's (the bar: at most 0.5
with SB3's return; on a machine shared with other work the CPU-time ratio is the steadier
figure, since the load of other processes moves wall-clock between runs), and how many seeds
reach the task's bar (475 on CartPole-v1, asked of PPO, TRPO and DQN on at least 2 of 3 seeds;
-200 on Pendulum-v1, asked of SAC, TD3 and DDPG).

Needs the benchmark extra: ``pip install -e '.[deep,bench]'``. Run::

    .venv/bin/python benchmarks/rl.py                      # PPO, A2C, TRPO, 3 seeds each
    .venv/bin/python benchmarks/rl.py --algo ppo --seeds 1 --json rl.json
    .venv/bin/python benchmarks/rl.py --algo dqn --algo sac --algo td3 --algo ddpg
    .venv/bin/python benchmarks/rl.py --algo sac --seeds 1 --steps 3000   # speed ratio only
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from threadpoolctl import threadpool_limits

from sdm_core.deep import a2c, ddpg, dqn, ppo, sac, td3, trpo
from sdm_core.rl.evaluation import evaluate, summarize
from sdm_core.rl.normalization import ObsNormalizer

#: Each algorithm's task and budget (the zoo's), and the return that counts as solved there.
TASKS = {
    "ppo": ("CartPole-v1", 100_000),
    "a2c": ("CartPole-v1", 100_000),
    "trpo": ("CartPole-v1", 100_000),
    "dqn": ("CartPole-v1", 50_000),
    "sac": ("Pendulum-v1", 20_000),
    "td3": ("Pendulum-v1", 20_000),
    "ddpg": ("Pendulum-v1", 20_000),
}
SOLVED = {"CartPole-v1": 475.0, "Pendulum-v1": -200.0}
EVAL_EPISODES, EVAL_SEED = 20, 10_000


def ours(algorithm: str) -> tuple[Callable[..., Any], Any]:
    """This project's train function and config with the zoo's settings for its task."""
    if algorithm == "dqn":
        return dqn.train, dqn.CARTPOLE
    if algorithm in ("sac", "td3", "ddpg"):
        module = {"sac": sac, "td3": td3, "ddpg": ddpg}[algorithm]
        return module.train, module.PENDULUM
    if algorithm == "ppo":
        return ppo.train, ppo.Config(
            n_envs=8,
            n_steps=32,
            batch_size=256,
            gae_lambda=0.8,
            gamma=0.98,
            n_epochs=20,
            ent_coef=0.0,
            learning_rate=1e-3,
            anneal_lr=True,
            clip_range=0.2,
            anneal_clip_range=True,
        )
    if algorithm == "a2c":
        return a2c.train, a2c.Config(n_envs=8, ent_coef=0.0)
    return trpo.train, trpo.Config(
        n_envs=2,
        n_steps=512,
        critic_batch_size=512,
        cg_damping=1e-3,
        gae_lambda=0.98,
        gamma=0.99,
        critic_learning_rate=1e-3,
        critic_epochs=20,
    )


def sb3(algorithm: str, seed: int) -> Any:
    """SB3's model with the same settings (zoo hyperparams/{algorithm}.yml for its task)."""
    from sb3_contrib import TRPO
    from stable_baselines3 import A2C, DDPG, DQN, PPO, SAC, TD3
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.noise import NormalActionNoise

    ENV = TASKS[algorithm][0]
    if algorithm == "dqn":
        return DQN(
            "MlpPolicy",
            make_vec_env(ENV, n_envs=1, seed=seed),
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
            policy_kwargs={"net_arch": [256, 256]},
            seed=seed,
            device="cpu",
        )
    if algorithm == "sac":
        return SAC(
            "MlpPolicy",
            make_vec_env(ENV, n_envs=1, seed=seed),
            learning_rate=1e-3,
            seed=seed,
            device="cpu",
        )
    if algorithm in ("td3", "ddpg"):
        return {"td3": TD3, "ddpg": DDPG}[algorithm](
            "MlpPolicy",
            make_vec_env(ENV, n_envs=1, seed=seed),
            gamma=0.98,
            buffer_size=200_000,
            learning_starts=10_000,
            action_noise=NormalActionNoise(np.zeros(1), 0.1 * np.ones(1)),
            gradient_steps=1,
            train_freq=1,
            learning_rate=1e-3,
            policy_kwargs={"net_arch": [400, 300]},
            seed=seed,
            device="cpu",
        )
    if algorithm == "ppo":
        return PPO(
            "MlpPolicy",
            make_vec_env(ENV, n_envs=8, seed=seed),
            n_steps=32,
            batch_size=256,
            gae_lambda=0.8,
            gamma=0.98,
            n_epochs=20,
            ent_coef=0.0,
            learning_rate=lambda progress: 1e-3 * progress,
            clip_range=lambda progress: 0.2 * progress,
            seed=seed,
            device="cpu",
        )
    if algorithm == "a2c":
        return A2C(
            "MlpPolicy",
            make_vec_env(ENV, n_envs=8, seed=seed),
            ent_coef=0.0,
            seed=seed,
            device="cpu",
        )
    return TRPO(
        "MlpPolicy",
        make_vec_env(ENV, n_envs=2, seed=seed),
        n_steps=512,
        batch_size=512,
        cg_damping=1e-3,
        gae_lambda=0.98,
        gamma=0.99,
        learning_rate=1e-3,
        n_critic_updates=20,
        seed=seed,
        device="cpu",
    )


class SB3Actor:
    """SB3's deterministic policy behind the interface :func:`evaluate` drives, so that both
    libraries' policies play the very same evaluation episodes."""

    def __init__(self, model: Any) -> None:
        self.model = model
        self.normalizer = ObsNormalizer(model.observation_space.shape[0], enabled=False)

    def sample(self, x: Any, rng: np.random.Generator, deterministic: bool = False) -> Any:
        return self.model.predict(x, deterministic=True)[0]


@dataclass
class Measure:
    """One training run: wall-clock and this process's CPU time (which other processes on a
    shared machine disturb far less), and the mean evaluation return."""

    library: str
    algorithm: str
    seed: int
    seconds: float
    cpu_seconds: float
    evaluation: float


def timed(library: str, algorithm: str, seed: int, train: Callable[[], Any]) -> Measure:
    wall, cpu = time.perf_counter(), time.process_time()
    policy = train()
    wall, cpu = time.perf_counter() - wall, time.process_time() - cpu
    score = evaluate(policy, TASKS[algorithm][0], n_episodes=EVAL_EPISODES, seed=EVAL_SEED).mean
    return Measure(library, algorithm, seed, wall, cpu, score)


def train_sb3(algorithm: str, seed: int) -> SB3Actor:
    model = sb3(algorithm, seed)
    model.learn(TASKS[algorithm][1])
    return SB3Actor(model)


def train_ours(algorithm: str, seed: int) -> Any:
    train, config = ours(algorithm)
    env, steps = TASKS[algorithm]
    return train(env, config, steps=steps, seed=seed).policy


def measure(algorithm: str, seed: int) -> tuple[Measure, Measure]:
    """Both libraries on one seed; who goes first alternates with the seed, so that a drift
    of the machine's load does not favour either."""
    runs = {
        "sdm": lambda: timed("sdm", algorithm, seed, lambda: train_ours(algorithm, seed)),
        "sb3": lambda: timed("sb3", algorithm, seed, lambda: train_sb3(algorithm, seed)),
    }
    order = ["sb3", "sdm"] if seed % 2 == 0 else ["sdm", "sb3"]
    done = {name: runs[name]() for name in order}
    return done["sdm"], done["sb3"]


def a2c_gradient_gap() -> float:
    """Largest difference between this project's A2C gradient and SB3's on the same weights and
    the same batch: the two implement one loss, so what differs between them is speed and the
    random streams."""
    from stable_baselines3 import A2C
    from stable_baselines3.common.env_util import make_vec_env

    from sdm_core.deep.networks import Actor, critic, linear_layers
    from sdm_core.rl.spaces import ActionSpec, ObsEncoding

    env = TASKS["a2c"][0]
    policy = A2C("MlpPolicy", make_vec_env(env, n_envs=8, seed=0), seed=0, device="cpu").policy
    encoding = ObsEncoding("box", 4, (4,))
    actor = Actor(encoding, ActionSpec("discrete", 2), [64, 64])
    value = critic(encoding, [64, 64], "tanh", True)
    layers = (
        *policy.mlp_extractor.policy_net,
        policy.action_net,
        *policy.mlp_extractor.value_net,
        policy.value_net,
    )
    theirs = [m for m in layers if isinstance(m, torch.nn.Linear)]
    mine = [*linear_layers(actor.net), *linear_layers(value)]
    with torch.no_grad():
        for ours_layer, their_layer in zip(mine, theirs, strict=True):
            ours_layer.weight.copy_(their_layer.weight)
            ours_layer.bias.copy_(their_layer.bias)
    generator = torch.Generator().manual_seed(0)
    obs, A, R = (torch.randn(40, *shape, generator=generator) for shape in ((4,), (), ()))
    actions = torch.randint(2, (40,), generator=generator)
    values, log_prob, _ = policy.evaluate_actions(obs, actions)
    their_loss = -(A * log_prob).mean() + 0.5 * (values.flatten() - R).pow(2).mean()
    our_loss = -(actor.log_prob(actor(obs), actions) * A).mean()
    our_loss = our_loss + 0.5 * (value(obs)[:, 0] - R).pow(2).mean()
    their_grads = torch.autograd.grad(their_loss, [m.weight for m in theirs])
    our_grads = torch.autograd.grad(our_loss, [m.weight for m in mine])
    return max(float((a - b).abs().max()) for a, b in zip(our_grads, their_grads, strict=True))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--algo", action="append", choices=list(TASKS))
    parser.add_argument("--seeds", type=int, default=3)
    parser.add_argument("--json", help="write the measurements to this JSON file")
    parser.add_argument(
        "--steps",
        type=int,
        help="override every task's step budget (a quick speed ratio; returns then fall short)",
    )
    args = parser.parse_args()
    if args.steps:
        for name, (env, _) in TASKS.items():
            TASKS[name] = (env, args.steps)
    torch.set_num_threads(1)
    with threadpool_limits(limits=1):  # one BLAS thread too, for both libraries
        report(args.algo or ["ppo", "a2c", "trpo"], args.seeds, args.json)


def report(algorithms: list[str], seeds: int, json_path: str | None) -> None:
    rows: list[Measure] = []
    if "a2c" in algorithms:
        print(
            f"A2C gradient, ours vs SB3's on the same weights and batch: {a2c_gradient_gap():.1e}"
        )
    for algorithm in algorithms:
        for seed in range(seeds):
            mine, theirs = measure(algorithm, seed)
            rows += [mine, theirs]
            print(
                f"{algorithm} seed {seed}: sdm {mine.seconds:6.1f} s (cpu {mine.cpu_seconds:6.1f})"
                f" return {mine.evaluation:6.1f} | sb3 {theirs.seconds:6.1f} s"
                f" (cpu {theirs.cpu_seconds:6.1f}) return {theirs.evaluation:6.1f}"
                f" | ratio {mine.seconds / theirs.seconds:.2f}"
                f" (cpu {mine.cpu_seconds / theirs.cpu_seconds:.2f})",
                flush=True,
            )
    print(f"\n{EVAL_EPISODES} evaluation episodes per policy, 1 torch thread")
    print(
        f"{'algo':5} {'lib':4} {'env':12} {'steps':>7} {'return (95% CI)':>17} {'wall s':>7}"
        f" {'cpu s':>7} {'steps/s':>8} {'wall ratio':>10} {'cpu ratio':>9}  seeds solved"
    )
    for algorithm in dict.fromkeys(row.algorithm for row in rows):
        by_library = {
            library: [row for row in rows if row.algorithm == algorithm and row.library == library]
            for library in ("sdm", "sb3")
        }
        sb3_wall = float(np.mean([row.seconds for row in by_library["sb3"]]))
        sb3_cpu = float(np.mean([row.cpu_seconds for row in by_library["sb3"]]))
        env, steps = TASKS[algorithm]
        for library, measures in by_library.items():
            score = summarize(np.array([row.evaluation for row in measures]))
            wall = float(np.mean([row.seconds for row in measures]))
            cpu = float(np.mean([row.cpu_seconds for row in measures]))
            reached = sum(row.evaluation >= SOLVED[env] for row in measures)
            print(
                f"{algorithm:5} {library:4} {env:12} {steps:7d}"
                f" {score.mean:7.1f} +/- {score.half_width:5.1f}"
                f" {wall:7.1f} {cpu:7.1f} {steps / wall:8.0f} {wall / sb3_wall:10.2f}"
                f" {cpu / sb3_cpu:9.2f}  {reached}/{len(measures)}"
            )
    if json_path:
        with open(json_path, "w") as file:
            json.dump([row.__dict__ for row in rows], file, indent=2)


if __name__ == "__main__":
    main()
