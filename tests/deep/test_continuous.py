"""DDPG, TD3 and SAC (notes §9.2.4-§9.2.5): the saved squashed policy acts as the torch actor
does, one seed gives one run, SAC's log-probability is the change of variables', and each
learns the continuous identity task; plus the goal env contract HER relies on."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import gymnasium
import numpy as np
import pytest
import torch
from gymnasium import spaces

from sdm_core.deep import ddpg, sac, td3
from sdm_core.deep.off_policy import OffPolicyResult
from sdm_core.envs import BitFlipping, PointReach
from sdm_core.rl.mlp_policy import SquashedMLPPolicy, load_policy


class Identity(gymnasium.Env[np.ndarray, np.ndarray]):
    """One-step continuous task: see ``s ~ U(-1, 1)``, act ``a`` in ``[-2, 2]``, get
    ``-(a - s)^2``; the best action is ``s`` itself."""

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


SMALL: dict[str, Any] = {"hidden_sizes": (32, 32), "learning_starts": 100, "batch_size": 64}
MODULES = {"ddpg": ddpg, "td3": td3, "sac": sac}


def small_run(name: str, seed: int, steps: int = 200) -> OffPolicyResult:
    module = MODULES[name]
    result: OffPolicyResult = module.train(Identity, module.Config(**SMALL), steps=steps, seed=seed)
    return result


@pytest.mark.parametrize("name", sorted(MODULES))
def test_same_seed_same_run_and_the_saved_policy_is_the_torch_actor(
    name: str, tmp_path: Path
) -> None:
    first, again, other = small_run(name, 1), small_run(name, 1), small_run(name, 2)
    assert first.episodes.returns == again.episodes.returns
    assert first.episodes.returns != other.episodes.returns
    policy = load_policy(first.save(tmp_path / name))
    assert isinstance(policy, SquashedMLPPolicy) and policy.stochastic == (name == "sac")
    obs = np.linspace(-1, 1, 50, dtype=np.float32)[:, None]
    with torch.no_grad():
        out = first.networks["actor"](torch.from_numpy(obs))[:, :1]
    expected = 2.0 * torch.tanh(out).double().numpy()  # [-1, 1] scaled to [-2, 2]
    acted = policy.act(obs, np.random.default_rng(0), deterministic=True)
    np.testing.assert_allclose(acted, expected, atol=1e-5)
    assert (np.abs(policy.act(obs, np.random.default_rng(0))) <= 2.0).all()


def test_sac_log_probability_is_the_change_of_variables() -> None:
    """``log pi(tanh u) = log N(u) - sum log(1 - tanh(u)^2)``, checked against torch's
    distributions on 1000 draws (in float64, where the naive formula holds; far out, where
    ``tanh(u)`` rounds to 1, it gives infinity and ours stays finite)."""
    torch.manual_seed(0)
    out = torch.randn(1000, 4, dtype=torch.float64)  # mean and log-std of a 2-d action
    torch.manual_seed(1)
    a, log_prob = sac.squashed_sample(out, 2)
    torch.manual_seed(1)
    mean, std = out[:, :2], out[:, 2:].clamp(-20, 2).exp()
    u = mean + std * torch.randn_like(mean)
    base = torch.distributions.Normal(mean, std).log_prob(u).sum(dim=1)  # type: ignore[no-untyped-call]
    expected = base - torch.log(1 - torch.tanh(u).pow(2)).sum(dim=1)
    torch.testing.assert_close(a, torch.tanh(u))
    moderate = (u.abs() < 5).all(dim=1)  # where the naive formula is still accurate
    torch.testing.assert_close(log_prob[moderate], expected[moderate], atol=1e-9, rtol=1e-9)
    assert (~moderate).sum() > 0 and torch.isfinite(log_prob).all()  # naive: inf when saturated


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(MODULES))
def test_each_learns_the_continuous_identity(name: str) -> None:
    """1500 steps (one-step episodes; the target is the reward alone): the deterministic action
    tracks the observation within 0.25 over [-0.9, 0.9]. An untrained actor acts ~0, off by up
    to 0.9; these runs are off by at most 0.131 (TD3), 0.166 (DDPG), 0.119 (SAC), and by 0.16
    or less at 3000 steps (the critic's fit of the quadratic reward limits the precision)."""
    result = small_run(name, seed=0, steps=1500)
    grid = np.linspace(-0.9, 0.9, 7, dtype=np.float32)[:, None]
    actions = result.policy.act(grid, np.random.default_rng(0), deterministic=True)
    assert np.abs(actions - grid).max() < 0.25


@pytest.mark.parametrize("env", [BitFlipping(n_bits=6), PointReach()])
def test_goal_envs_reward_is_their_vectorized_compute_reward(env: Any) -> None:
    obs, _ = env.reset(seed=0)
    rng = np.random.default_rng(0)
    achieved, desired, rewards, ended = [], [], [], []
    for _ in range(200):
        obs, reward, terminated, truncated, info = env.step(env.action_space.sample())
        achieved.append(obs["achieved_goal"])
        desired.append(obs["desired_goal"])
        rewards.append(reward)
        ended.append(terminated)
        assert info["is_success"] == terminated
        if terminated or truncated:
            obs, _ = env.reset(seed=int(rng.integers(1 << 30)))
    batch = env.compute_reward(np.array(achieved), np.array(desired), {})
    np.testing.assert_array_equal(batch, rewards)
    np.testing.assert_array_equal(
        env.compute_terminated(np.array(achieved), np.array(desired), {}), ended
    )
    assert set(rewards) == {-1.0, 0.0} or isinstance(env, PointReach)  # bits: some successes
