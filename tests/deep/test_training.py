"""What a user of the trained policies relies on: one seed gives the same actions and learning
curve; save then load gives the same action probabilities in torch and in the NumPy forward
pass; continuous actions learn; a critic learns the value of a time-limited task; PPO's adaptive
KL penalty steers the KL toward its target; the CartPole returns of the reference libraries."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium import spaces

from sdm_core.deep import a2c, npg, ppo, reinforce, trpo
from sdm_core.deep.common import TrainResult, load_actor
from sdm_core.rl.evaluation import evaluate
from sdm_core.rl.mlp_policy import CategoricalMLPPolicy, GaussianMLPPolicy, load_policy

TINY = {
    "ppo": (ppo, ppo.Config(n_envs=2, n_steps=64, batch_size=64, n_epochs=2)),
    "a2c": (a2c, a2c.Config(n_envs=2)),
    "npg": (npg, npg.Config(n_envs=2, n_steps=128, critic_epochs=2)),
    "trpo": (trpo, trpo.Config(n_envs=2, n_steps=128, critic_epochs=2)),
    "reinforce": (reinforce, reinforce.Config(n_envs=2, episodes_per_update=4)),
}


def tiny_run(name: str, seed: int, env: Any = "CartPole-v1", steps: int = 1024) -> TrainResult:
    module, config = TINY[name]
    result: TrainResult = module.train(env, config, steps=steps, seed=seed)
    return result


@pytest.mark.parametrize("name", sorted(TINY))
def test_the_same_seed_gives_the_same_actions_and_learning_curve(name: str) -> None:
    first, again, other = tiny_run(name, 4), tiny_run(name, 4), tiny_run(name, 5)
    assert first.episodes.returns == again.episodes.returns
    assert first.episodes.steps == again.episodes.steps
    obs = np.random.default_rng(0).normal(size=(50, 4)).astype(np.float32)
    p, q = first.policy, again.policy
    assert isinstance(p, CategoricalMLPPolicy) and isinstance(q, CategoricalMLPPolicy)
    np.testing.assert_array_equal(
        p.batch_probabilities(obs, np.ones((50, 2), bool)),
        q.batch_probabilities(obs, np.ones((50, 2), bool)),
    )
    np.testing.assert_array_equal(
        p.act(obs, np.random.default_rng(1)), q.act(obs, np.random.default_rng(1))
    )
    assert first.episodes.returns != other.episodes.returns  # the seed does matter


def test_save_then_load_gives_identical_probabilities_in_torch_and_numpy(tmp_path: Path) -> None:
    result = ppo.train(
        "CartPole-v1",
        ppo.Config(n_envs=2, n_steps=64, batch_size=64, normalize_obs=True),
        steps=1024,
        seed=0,
    )
    path = result.save(tmp_path / "ppo")
    obs = torch.from_numpy(np.random.default_rng(0).normal(size=(100, 4)).astype(np.float32))
    x = result.normalizer(obs.numpy())
    with torch.no_grad():
        trained = torch.softmax(result.actor(torch.from_numpy(x)), dim=1)
        loaded = torch.softmax(load_actor(path)(torch.from_numpy(x)), dim=1)
    torch.testing.assert_close(loaded, trained, atol=0, rtol=0)  # the same float32 weights
    policy = load_policy(path)
    assert isinstance(policy, CategoricalMLPPolicy)
    numpy_p = policy.batch_probabilities(obs.numpy(), np.ones((100, 2), bool))  # normalizes too
    np.testing.assert_allclose(numpy_p, trained.double().numpy(), atol=1e-6)  # float32 rounding
    again = load_policy(path)
    assert isinstance(again, CategoricalMLPPolicy) and again.to_dict() == policy.to_dict()


class Target(gymnasium.Env[np.ndarray, np.ndarray]):
    """One-step continuous task: see ``s ~ U(-1, 1)``, act ``a``, get ``-(a - s)^2``. The best
    policy's mean is ``s`` itself."""

    observation_space = spaces.Box(-1.0, 1.0, shape=(1,))
    action_space = spaces.Box(-2.0, 2.0, shape=(1,))

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self.s = self.np_random.uniform(-1, 1, size=1).astype(np.float32)
        return self.s, {}

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        return self.s, -float((action[0] - self.s[0]) ** 2), True, False, {}


def test_a_gaussian_policy_learns_a_continuous_action(tmp_path: Path) -> None:
    """PPO's diagonal-Gaussian head on the one-step target task: the mean action tracks the
    observation to within 0.1 everywhere (an untrained mean is ~0, off by up to 0.9; this run
    gets 0.02) and the noise shrinks (log std 0 -> -3.3 here); the saved policy acts without
    torch."""
    config = ppo.Config(
        n_envs=4,
        n_steps=64,
        batch_size=64,
        n_epochs=10,
        learning_rate=3e-3,
        gamma=0.0,
        hidden_sizes=(16,),
    )
    result = ppo.train(Target, config, steps=12_000, seed=0)
    grid = np.linspace(-0.9, 0.9, 7, dtype=np.float32)[:, None]
    policy = load_policy(result.save(tmp_path / "gaussian"))
    assert isinstance(policy, GaussianMLPPolicy)
    means = policy.act(grid, np.random.default_rng(0), deterministic=True)
    assert np.abs(means - grid).max() < 0.1
    assert float(result.actor.log_std.detach()[0]) < -1.5


class Forever(gymnasium.Env[np.ndarray, np.int64]):
    """Reward 1 each step, constant observation, never terminal; a 10-step time limit cuts it.
    The value of its state is 1 / (1 - gamma) = 10 at gamma = 0.9; a learner that took the
    limit for a terminal state would learn the mean remaining return, about 4.1."""

    observation_space = spaces.Box(-1.0, 1.0, shape=(1,))
    action_space = spaces.Discrete(2)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        return np.zeros(1, dtype=np.float32), {}

    def step(self, action: np.int64) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        return np.zeros(1, dtype=np.float32), 1.0, False, False, {}


def forever_limited() -> gymnasium.Env[Any, Any]:
    return gymnasium.wrappers.TimeLimit(Forever(), max_episode_steps=10)


def test_the_critic_learns_the_true_value_through_time_limits() -> None:
    config = a2c.Config(n_envs=4, gamma=0.9, learning_rate=3e-3, hidden_sizes=(16,))
    result = a2c.train(forever_limited, config, steps=20_000, seed=0)
    with torch.no_grad():
        value = float(result.critic(torch.zeros(1, 1))[0, 0])
    assert value == pytest.approx(10.0, abs=0.5)  # 4.1 if time limits were terminal


def test_adaptive_kl_penalty_moves_beta_toward_the_kl_target() -> None:
    """Notes §4.6.3: beta doubles when the KL overshoots 1.5x the target and halves below
    target/1.5. With a tiny target the KL overshoots and beta grows; with a huge one beta
    shrinks."""

    def betas(kl_target: float) -> list[float]:
        config = ppo.Config(
            n_envs=2,
            n_steps=128,
            batch_size=64,
            objective="kl_penalty",
            kl_target=kl_target,
            learning_rate=1e-3,
        )
        return [d["beta"] for d in ppo.train("CartPole-v1", config, 2048, seed=0).diagnostics]

    assert betas(1e-5)[-1] >= 2.0**6  # doubled on (nearly) every one of the 8 updates
    assert betas(10.0)[-1] <= 2.0**-6


#: rl-baselines3-zoo's CartPole-v1 settings, as benchmarks/rl.py runs them.
ZOO = {
    "ppo": (
        ppo,
        ppo.Config(
            n_envs=8,
            n_steps=32,
            batch_size=256,
            gae_lambda=0.8,
            gamma=0.98,
            n_epochs=20,
            ent_coef=0.0,
            learning_rate=1e-3,
            anneal_lr=True,
            anneal_clip_range=True,
        ),
    ),
    "trpo": (
        trpo,
        trpo.Config(
            n_envs=2,
            n_steps=512,
            critic_batch_size=512,
            cg_damping=1e-3,
            gae_lambda=0.98,
            critic_learning_rate=1e-3,
            critic_epochs=20,
        ),
    ),
}


@pytest.mark.slow
@pytest.mark.parametrize(
    ("name", "steps", "bound"), [("ppo", 30_000, 300.0), ("trpo", 20_000, 150.0)]
)
def test_ppo_and_trpo_learn_cartpole_with_the_zoo_settings_in_a_smaller_budget(
    name: str, steps: int, bound: float
) -> None:
    """The zoo's settings for a fifth to a third of their 100k steps (annealing over the
    shorter run), one seed: PPO reaches 500 at 30k (seeds 0 and 1; at 20k it swings between 177
    and 500 with the float rounding of the update), TRPO 307 at 20k, on 10 evaluation episodes;
    a random policy gets ~22. The full budget's claim (475 on at least 2 of 3 seeds) is measured
    by benchmarks/rl.py."""
    module, config = ZOO[name]
    result = module.train("CartPole-v1", config, steps=steps, seed=0)
    assert evaluate(result.policy, "CartPole-v1", n_episodes=10, seed=1).mean >= bound
