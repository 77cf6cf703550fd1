"""DQN and its switches (notes §9.2.3) and hindsight experience replay (§11.1): the max
estimator's overestimation and the double estimator's lack of it, the folded dueling head,
determinism and save/load of the greedy policy, and HER solving 10-bit flipping where the same
DQN without it never succeeds."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from sdm_core.deep import dqn
from sdm_core.rl.evaluation import evaluate
from sdm_core.rl.mlp_policy import CategoricalMLPPolicy, load_policy


def test_the_max_estimator_overestimates_and_the_double_estimator_does_not() -> None:
    """Van Hasselt et al. (2016) as notes §9.2.3 puts it: in a state where every one of K = 10
    actions has the true value V = 0, Q-estimates with errors (each action's value estimated
    from 8 noisy returns, reward noise N(0, 1)) make ``max_a Q(s', a)`` exceed V, at least by
    ``sqrt(C / (K - 1))`` whenever the errors average to zero (C: their mean square); DQN's
    ``bootstrap`` with an independent online estimate choosing the action is unbiased. Over
    400 seeds: the max estimator's mean is about +0.55 (E[max of 10 N(0, 1/8)]: 1.54 / sqrt 8),
    the double estimator's within 3 standard errors (~0.11) of 0."""
    K, returns_per_action, seeds = 10, 8, 400
    max_values, double_values = [], []
    for seed in range(seeds):
        rng = np.random.default_rng(seed)
        target_net = rng.normal(size=(K, returns_per_action)).mean(axis=1)  # Q_phi_bar(s', .)
        online_net = rng.normal(size=(K, returns_per_action)).mean(axis=1)  # Q_phi(s', .)
        Q_target, Q_online = torch.tensor(target_net)[None], torch.tensor(online_net)[None]
        max_values.append(float(dqn.bootstrap(Q_target)[0]))
        double_values.append(float(dqn.bootstrap(Q_target, Q_online)[0]))
        centred = target_net - target_net.mean()  # errors that average to zero
        C = float(np.mean(centred**2))
        bound = np.sqrt(C / (K - 1))
        assert float(dqn.bootstrap(torch.tensor(centred)[None])[0]) >= bound - 1e-12
    max_mean, double_mean = np.mean(max_values), np.mean(double_values)
    standard_error = np.std(double_values, ddof=1) / np.sqrt(seeds)
    assert max_mean > 0.4  # overestimates, by ~0.55 here
    assert abs(double_mean) < 3 * standard_error  # unbiased: the true value is 0
    assert max_mean > double_mean + 10 * standard_error


def test_a_dueling_head_folds_exactly_into_the_saved_plain_network() -> None:
    net = dqn.QNetwork(5, (16, 16), 3, dueling=True)
    x = torch.randn(64, 5)
    with torch.no_grad():
        expected = net(x).numpy()
    arrays = net.arrays()
    h = x.numpy()
    for i in range(2):
        h = np.maximum(h @ arrays[f"actor.{i}.weight"].T + arrays[f"actor.{i}.bias"], 0)
    folded = h @ arrays["actor.2.weight"].T + arrays["actor.2.bias"]
    np.testing.assert_allclose(folded, expected, atol=1e-5)
    np.testing.assert_allclose(dqn.NumpyQ(net)(x.numpy()), expected, atol=1e-5)


#: Every switch on, on a short CartPole run.
ALL_SWITCHES = dqn.Config(
    hidden_sizes=(32, 32),
    learning_starts=200,
    batch_size=32,
    target_update_interval=100,
    double=True,
    dueling=True,
    prioritized=True,
    n_step=3,
    n_envs=2,
)


def test_same_seed_same_run_and_the_saved_greedy_policy_acts_alike(tmp_path: Path) -> None:
    first = dqn.train("CartPole-v1", ALL_SWITCHES, steps=800, seed=3)
    again = dqn.train("CartPole-v1", ALL_SWITCHES, steps=800, seed=3)
    other = dqn.train("CartPole-v1", ALL_SWITCHES, steps=800, seed=4)
    assert first.episodes.returns == again.episodes.returns
    assert first.episodes.returns != other.episodes.returns
    for key, value in first.arrays.items():
        np.testing.assert_array_equal(value, again.arrays[key])
    policy = load_policy(first.save(tmp_path / "dqn"))
    assert isinstance(policy, CategoricalMLPPolicy) and policy.head == "greedy"
    obs = np.random.default_rng(0).normal(size=(200, 4)).astype(np.float32)
    with torch.no_grad():
        greedy = first.networks["q"](torch.from_numpy(obs)).argmax(dim=1).numpy()
    np.testing.assert_array_equal(policy.act(obs, np.random.default_rng(0)), greedy)
    p = policy.batch_probabilities(obs, np.ones((200, 2), bool))
    np.testing.assert_array_equal(p.argmax(axis=1), greedy)
    assert set(np.unique(p)) <= {0.0, 1.0}  # greedy: all mass on the argmax
    served = load_policy(tmp_path / "dqn", exploration=0.1)
    assert isinstance(served, CategoricalMLPPolicy)
    np.testing.assert_allclose(
        sorted(served.probabilities(obs[0])), [0.05, 0.95]
    )  # epsilon-greedy propensities


def test_epsilon_decays_linearly_then_stays() -> None:
    config = dqn.Config(exploration_fraction=0.5, exploration_final_eps=0.1)
    assert [dqn.epsilon(config, t, 1000) for t in (0, 250, 500, 900)] == pytest.approx(
        [1.0, 0.55, 0.1, 0.1]
    )


#: DQN for bit flipping, after the HER paper's setup (one hidden layer, Adam 1e-3, gamma 0.98).
BITS = dqn.Config(
    hidden_sizes=(128,),
    learning_rate=1e-3,
    batch_size=128,
    buffer_size=100_000,
    learning_starts=200,
    train_freq=1,
    gradient_steps=1,
    target_update_interval=250,
    gamma=0.98,
    exploration_fraction=0.3,
    exploration_final_eps=0.05,
    double=True,
)


@pytest.mark.parametrize(("her", "bound"), [("future", 0.9), ("none", 0.05)])
def test_her_solves_10_bit_flipping_and_dqn_alone_does_not(her: str, bound: float) -> None:
    """3000 steps (300 episodes of 10 steps) of DQN on 10 bits; success rate of the greedy
    policy over 100 new episodes. With HER ("future", k = 4) it is 1.0 on seeds 0 and 1 (and
    0.99 with "final"); without, 0.0: random flips rarely reach one of 1023 targets within 10
    steps, so the reward is -1 on almost every step and Q learns nothing about the goal."""
    config = dqn.Config(**{**BITS.__dict__, "her": her, "her_k": 4})
    result = dqn.train("sdm/BitFlipping-v0", config, steps=3000, seed=0)
    returns = evaluate(result.policy, "sdm/BitFlipping-v0", n_episodes=100, seed=1).returns
    success = float(np.mean(returns > -10))  # -10: ten steps without reaching the goal
    if her == "none":
        assert success <= bound
    else:
        assert success >= bound
