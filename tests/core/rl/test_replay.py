"""The replay buffers a value-based learner relies on: prioritized sampling in proportion to the
priorities (a chi-square test), the importance weights of Schaul et al. (2016), the ring's
overwriting, n-step folding through episode ends, and hindsight relabelling's rewards."""

from __future__ import annotations

import numpy as np
import pytest

from sdm_core.rl.replay import GoalSlices, NStep, ReplayBuffer, SumTree, relabel

#: The chi-square distribution's 0.999 quantile with 6 degrees of freedom (tables; scipy.stats
#: gives 22.4577).
CHI2_6_DOF_P001 = 22.458


def filled(priorities: np.ndarray, alpha: float = 1.0, beta: float = 0.4) -> ReplayBuffer:
    n = len(priorities)
    buffer = ReplayBuffer(n, 1, (), np.int64, alpha=alpha, beta=beta, priority_eps=0.0)
    buffer.add(np.arange(n)[:, None], np.zeros(n), np.zeros(n), np.zeros((n, 1)), np.zeros(n))
    buffer.update_priorities(np.arange(n), priorities)  # |delta| = priorities, p = |delta|^alpha
    return buffer


def test_the_sum_tree_samples_in_proportion_to_priorities() -> None:
    """Chi-square goodness of fit of 40,000 draws (400 batches of 100) from 7 priorities
    spanning 50x; the critical value at p = 0.001 with 6 degrees of freedom is 22.5, so a
    correct sampler fails 1 run in 1000 (this seed passes with a margin); uniform sampling of
    the same buffer scores in the thousands."""
    priorities = np.array([1.0, 2.0, 3.0, 5.0, 8.0, 0.5, 25.0])
    buffer = filled(priorities)
    rng = np.random.default_rng(0)
    counts = np.zeros(len(priorities))
    for _ in range(400):
        np.add.at(counts, buffer.sample(100, rng).indices, 1)
    expected = counts.sum() * priorities / priorities.sum()
    statistic = float(((counts - expected) ** 2 / expected).sum())
    assert statistic < CHI2_6_DOF_P001, statistic
    uniform = np.bincount(rng.integers(0, 7, 40_000), minlength=7)
    assert float(((uniform - expected) ** 2 / expected).sum()) > 1000  # the test has power


def test_alpha_flattens_the_priorities() -> None:
    buffer = filled(np.array([1.0, 4.0, 16.0]), alpha=0.5)  # p = sqrt(|delta|) = 1, 2, 4
    np.testing.assert_allclose(buffer.probabilities(np.arange(3)), [1 / 7, 2 / 7, 4 / 7])


def test_importance_weights_are_the_formula() -> None:
    """w_i = (N P(i))^-beta / max_j (N P(j))^-beta, the max over the whole buffer (the
    smallest priority), not over the batch."""
    priorities = np.array([1.0, 2.0, 3.0, 4.0])
    buffer = filled(priorities, beta=0.6)
    P = priorities / priorities.sum()
    expected = (4 * P) ** -0.6 / (4 * P.min()) ** -0.6
    np.testing.assert_allclose(buffer.importance_weights(np.arange(4)), expected, rtol=1e-12)
    sample = buffer.sample(3, np.random.default_rng(1))
    np.testing.assert_allclose(sample.weights, expected[sample.indices], rtol=1e-12)


def test_new_transitions_get_the_largest_priority_seen() -> None:
    more = ReplayBuffer(3, 1, (), np.int64, alpha=1.0)
    more.add(np.zeros((2, 1)), np.zeros(2), np.zeros(2), np.zeros((2, 1)), np.zeros(2))
    more.update_priorities(np.array([0, 1]), np.array([3.0, 1.0]))
    more.add(np.zeros((1, 1)), np.zeros(1), np.zeros(1), np.zeros((1, 1)), np.zeros(1))
    assert more.tree is not None
    assert more.tree.get(np.array([2]))[0] == pytest.approx(3.0, rel=1e-5)


def test_the_ring_keeps_the_newest_transitions() -> None:
    buffer = ReplayBuffer(3, 1, (), np.int64)
    for i in range(5):
        buffer.add(np.full((1, 1), i), [i], [float(i)], np.zeros((1, 1)), [0.9])
    assert len(buffer) == 3 and sorted(buffer.rewards.tolist()) == [2.0, 3.0, 4.0]
    sample = buffer.sample(50, np.random.default_rng(0))
    np.testing.assert_array_equal(sample.obs[:, 0], sample.rewards)  # rows stay together


def test_a_tree_over_a_non_power_of_two_never_draws_an_empty_leaf() -> None:
    tree = SumTree(5)
    tree.set(np.arange(5), np.ones(5))
    leaves = tree.find(np.linspace(0, 5, 1001)[:-1])
    assert leaves.max() == 4 and np.bincount(leaves).tolist() == [200] * 5


def test_n_step_returns_fold_through_episode_ends_and_time_limits() -> None:
    """gamma = 0.5, n = 3, one env: rewards 1, 2, 4 then a terminal step with reward 8."""
    fold = NStep(n=3, gamma=0.5, n_envs=1)
    rows = []
    for t, (r, term) in enumerate([(1.0, False), (2.0, False), (4.0, False), (8.0, True)]):
        x = np.full((1, 1), t, np.float32)
        rows.append(
            fold.push(x, np.array([t]), np.array([r]), x + 1, np.array([term]), np.array([term]))
        )
    obs = np.concatenate([r[0] for r in rows])[:, 0].tolist()
    returns = np.concatenate([r[2] for r in rows]).tolist()
    next_obs = np.concatenate([r[3] for r in rows])[:, 0].tolist()
    discounts = np.concatenate([r[4] for r in rows]).tolist()
    assert obs == [0.0, 1.0, 2.0, 3.0]
    assert returns == [1 + 1 + 1, 2 + 2 + 2, 4 + 4, 8]  # 1 + 0.5*2 + 0.25*4, ...
    assert next_obs == [3.0, 4.0, 4.0, 4.0]  # s_{t+3}, then the final observation
    assert discounts == [0.125, 0.0, 0.0, 0.0]  # nothing after the terminal step
    # A time limit (done, not terminated) keeps the value of where it stopped.
    limit = NStep(n=3, gamma=0.5, n_envs=1)
    x = np.zeros((1, 1), np.float32)
    limit.push(x, np.array([0]), np.array([1.0]), x + 1, np.array([False]), np.array([False]))
    out = limit.push(
        x + 1, np.array([0]), np.array([1.0]), x + 2, np.array([False]), np.array([True])
    )
    assert out[2].tolist() == [1.5, 1.0] and out[4].tolist() == [0.25, 0.5]


def test_hindsight_relabelling_recomputes_rewards_with_the_env_function() -> None:
    """An episode of 4 steps on a 1-d line, flat obs [position | achieved | desired]; reward 0
    at the goal, -1 elsewhere. 'final' relabels with where it ended (reached on the last step
    only); 'future' draws t' >= t, so every relabelled goal was achieved at or after t."""
    positions = np.arange(5, dtype=np.float32)  # 0 -> 1 -> 2 -> 3 -> 4
    obs = np.stack([positions[:-1], positions[:-1], np.full(4, 9.0)], axis=1).astype(np.float32)
    next_obs = np.stack([positions[1:], positions[1:], np.full(4, 9.0)], axis=1).astype(np.float32)
    goals = GoalSlices(achieved=slice(1, 2), desired=slice(2, 3))

    def reward(achieved: np.ndarray, desired: np.ndarray, info: object) -> np.ndarray:
        far: np.ndarray = np.abs(achieved - desired).sum(axis=-1) > 0
        return -far.astype(np.float64)

    def terminated(achieved: np.ndarray, desired: np.ndarray, info: object) -> np.ndarray:
        reached: np.ndarray = reward(achieved, desired, info) == 0
        return reached

    args = (goals, reward, terminated, 0.9)
    o, a, r, n, d = relabel(obs, np.arange(4), next_obs, *args, "final", 1, None)  # type: ignore[arg-type]
    assert (o[:, 2] == 4).all() and (n[:, 2] == 4).all()
    assert r.tolist() == [-1, -1, -1, 0] and d.tolist() == [0.9, 0.9, 0.9, 0.0]
    o, a, r, n, d = relabel(
        obs, np.arange(4), next_obs, *args, "future", 4, np.random.default_rng(0)
    )
    assert len(o) == 16 and (o[:, 2] >= o[:, 0] + 1).all()  # the goal is reached after t
    np.testing.assert_array_equal(r == 0, o[:, 2] == o[:, 0] + 1)
    np.testing.assert_array_equal(a, np.repeat(np.arange(4), 4))
