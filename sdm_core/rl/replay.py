"""Experience replay for the off-policy learners of notes §9.2.3-§9.2.5 and §11 (NumPy only).

- :class:`ReplayBuffer`: the buffer ``Z`` of notes Algorithm 16, a preallocated ring of flat
  float32 observations; sampled uniformly (``B ~ Uniform(Z)``, Algorithm 16 line 7) or, with
  ``alpha > 0``, in proportion to priorities (Schaul et al. 2016), through a :class:`SumTree`.
- :class:`NStep`: folds ``n`` consecutive steps of each environment into one transition with
  return ``sum_{k<m} gamma^k r_{t+k}`` and discount ``gamma^m`` (``0`` after a terminal step),
  so every learner computes its target as ``y = r + discount * Q(s', .)``.
- :func:`relabel`: hindsight experience replay (Andrychowicz et al. 2017, notes §11.1): an
  episode's transitions again with goals it did achieve (``"final"`` or ``"future"`` with ``k``
  goals per step), rewards and terminations recomputed by the env's vectorized ``compute_reward``.

Each stored transition has a ``discount``, so a time limit is never a terminal state: a
truncated step keeps ``gamma`` and its ``next_obs`` is the observation the limit stopped in.

Prioritized replay (Schaul et al. 2016, §3.3): transition ``i`` has priority
``p_i = (|delta_i| + eps)^alpha``, is drawn with probability ``P(i) = p_i / sum_j p_j``, and its
loss is weighted by ``w_i = (N P(i))^-beta / max_j (N P(j))^-beta``; a new transition gets the
largest priority so far, so it is replayed at least once soon.

Example:
    >>> buffer = ReplayBuffer(capacity=4, obs_size=1, action_shape=(), action_dtype=np.int64)
    >>> buffer.add(np.zeros((3, 1)), np.array([0, 1, 0]), np.ones(3), np.ones((3, 1)),
    ...            np.array([0.99, 0.0, 0.99]))
    >>> len(buffer), buffer.sample(2, np.random.default_rng(0)).obs.shape
    (3, (2, 1))
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sdm_core.learner import BoolArray, FloatArray, IntArray
from sdm_core.rl.spaces import Float32Array


class SumTree:
    """A binary tree over ``capacity`` leaves whose every node holds the sum (and the minimum)
    of its leaves: setting priorities and drawing ``n`` leaves with probability proportional to
    them both cost ``O(n log capacity)``, vectorized over the ``n``.

    Example:
        >>> tree = SumTree(4)
        >>> tree.set(np.array([0, 1, 2, 3]), np.array([1.0, 0.0, 3.0, 0.0]))
        >>> tree.total, tree.find(np.array([0.5, 1.5, 3.9])).tolist()
        (4.0, [0, 2, 2])
    """

    def __init__(self, capacity: int) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be at least 1, got {capacity}")
        self.capacity = capacity
        self.leaves = 1 << max(0, (capacity - 1).bit_length())  # a power of two >= capacity
        self.sums = np.zeros(2 * self.leaves)  # node i has children 2i and 2i + 1; root is 1
        self.mins = np.full(2 * self.leaves, np.inf)

    @property
    def total(self) -> float:
        return float(self.sums[1])

    @property
    def min(self) -> float:
        """The smallest priority of a set leaf (``inf`` before any)."""
        return float(self.mins[1])

    def get(self, indices: IntArray) -> FloatArray:
        values: FloatArray = self.sums[self.leaves + indices]
        return values

    def set(self, indices: IntArray, priorities: FloatArray) -> None:
        """Leaves ``indices`` get ``priorities`` (> 0; a later duplicate index wins)."""
        nodes = self.leaves + np.asarray(indices, dtype=np.int64)
        self.sums[nodes] = priorities
        self.mins[nodes] = priorities
        nodes = np.unique(nodes // 2)
        while nodes[0] >= 1:  # recompute each level's affected parents from their children
            self.sums[nodes] = self.sums[2 * nodes] + self.sums[2 * nodes + 1]
            self.mins[nodes] = np.minimum(self.mins[2 * nodes], self.mins[2 * nodes + 1])
            if nodes[0] == 1:
                break
            nodes = np.unique(nodes // 2)

    def find(self, mass: FloatArray) -> IntArray:
        """For each ``mass`` in ``[0, total)``, the leaf ``i`` with
        ``sum_{j<i} p_j <= mass < sum_{j<=i} p_j``: a draw with ``P(i) = p_i / total`` when
        ``mass ~ U(0, total)``."""
        mass = np.array(mass, dtype=np.float64)
        nodes = np.ones(len(mass), dtype=np.int64)
        while nodes[0] < self.leaves:  # every path has the same depth
            left = 2 * nodes
            go_right = mass >= self.sums[left]
            mass -= np.where(go_right, self.sums[left], 0.0)
            nodes = left + go_right
        leaves: IntArray = nodes - self.leaves
        # Float rounding can step onto an empty leaf at the right edge: take the last set one.
        return np.minimum(leaves, self.capacity - 1)


@dataclass(frozen=True)
class ReplaySample:
    """A minibatch: rows of the buffer, their indices, and importance weights (ones unless
    prioritized)."""

    obs: Float32Array
    actions: NDArray[Any]
    rewards: FloatArray
    next_obs: Float32Array
    discounts: FloatArray
    indices: IntArray
    weights: FloatArray


class ReplayBuffer:
    """The replay buffer ``Z`` (notes Algorithm 16): the newest ``capacity`` transitions.

    Parameters:
        capacity: how many transitions it keeps (the oldest are overwritten).
        obs_size: length of the flat (encoded) observations.
        action_shape, action_dtype: ``()`` and int64 for discrete actions, ``(d,)`` and float32
            for continuous ones.
        alpha: prioritization exponent; 0 samples uniformly (no tree is kept).
        beta: importance-weight exponent of prioritized replay (annealed by the learner).
        priority_eps: added to ``|delta|`` so no transition gets priority 0.
    """

    def __init__(
        self,
        capacity: int,
        obs_size: int,
        action_shape: tuple[int, ...],
        action_dtype: type[np.generic],
        alpha: float = 0.0,
        beta: float = 0.4,
        priority_eps: float = 1e-6,
    ) -> None:
        if capacity < 1:
            raise ValueError(f"capacity must be at least 1, got {capacity}")
        if alpha < 0 or beta < 0:
            raise ValueError(f"alpha and beta must not be negative, got {alpha}, {beta}")
        self.capacity, self.alpha, self.beta, self.priority_eps = (
            capacity,
            alpha,
            beta,
            priority_eps,
        )
        self.obs = np.zeros((capacity, obs_size), dtype=np.float32)
        self.next_obs = np.zeros((capacity, obs_size), dtype=np.float32)
        self.actions = np.zeros((capacity, *action_shape), dtype=action_dtype)
        self.rewards = np.zeros(capacity)
        self.discounts = np.zeros(capacity)
        self.position, self.size = 0, 0
        self.tree = SumTree(capacity) if alpha > 0 else None
        self.max_priority = 1.0

    def __len__(self) -> int:
        return self.size

    @property
    def prioritized(self) -> bool:
        return self.tree is not None

    def add(
        self,
        obs: ArrayLike,
        actions: ArrayLike,
        rewards: ArrayLike,
        next_obs: ArrayLike,
        discounts: ArrayLike,
    ) -> None:
        """Append rows of transitions (``discounts``: ``gamma^m``, 0 after a terminal step)."""
        rewards = np.asarray(rewards, dtype=np.float64).reshape(-1)
        n = len(rewards)
        if n == 0:
            return
        if n > self.capacity:  # only the newest capacity rows would survive
            keep = slice(n - self.capacity, n)
            obs, actions = np.asarray(obs)[keep], np.asarray(actions)[keep]
            next_obs, discounts = np.asarray(next_obs)[keep], np.asarray(discounts)[keep]
            rewards, n = rewards[keep], self.capacity
        rows = (self.position + np.arange(n)) % self.capacity
        self.obs[rows] = obs
        self.actions[rows] = actions
        self.rewards[rows] = rewards
        self.next_obs[rows] = next_obs
        self.discounts[rows] = discounts
        if self.tree is not None:
            self.tree.set(rows, np.full(n, self.max_priority))
        self.position = int((self.position + n) % self.capacity)
        self.size = min(self.size + n, self.capacity)

    def sample(self, batch_size: int, rng: np.random.Generator) -> ReplaySample:
        """``batch_size`` rows: uniform with replacement, or prioritized (stratified: one draw
        from each of ``batch_size`` equal slices of the total priority, as Schaul et al.)."""
        if self.size == 0:
            raise ValueError("cannot sample from an empty replay buffer")
        if self.tree is None:
            indices = rng.integers(0, self.size, size=batch_size)
            weights = np.ones(batch_size)
        else:
            total = self.tree.total
            mass = (np.arange(batch_size) + rng.random(batch_size)) * (total / batch_size)
            indices = self.tree.find(np.minimum(mass, np.nextafter(total, 0.0)))
            weights = self.importance_weights(indices)
        return ReplaySample(
            obs=self.obs[indices],
            actions=self.actions[indices],
            rewards=self.rewards[indices],
            next_obs=self.next_obs[indices],
            discounts=self.discounts[indices],
            indices=indices,
            weights=weights,
        )

    def probabilities(self, indices: IntArray) -> FloatArray:
        """``P(i) = p_i / sum_j p_j`` (uniform ``1 / N`` without priorities)."""
        if self.tree is None:
            return np.full(len(indices), 1.0 / self.size)
        p: FloatArray = self.tree.get(indices) / self.tree.total
        return p

    def importance_weights(self, indices: IntArray) -> FloatArray:
        """``w_i = (N P(i))^-beta / max_j (N P(j))^-beta`` over the whole buffer (Schaul et al.
        2016, §3.4); the largest weight, that of the smallest priority, is 1."""
        if self.tree is None:
            return np.ones(len(indices))
        p_min = self.tree.min / self.tree.total
        w: FloatArray = (self.probabilities(indices) / p_min) ** -self.beta
        return w

    def update_priorities(self, indices: IntArray, td_errors: ArrayLike) -> None:
        """``p_i = (|delta_i| + eps)^alpha`` for the replayed rows."""
        if self.tree is None:
            return
        priorities = (np.abs(np.asarray(td_errors, dtype=np.float64)) + self.priority_eps) ** (
            self.alpha
        )
        self.tree.set(indices, priorities)
        self.max_priority = max(self.max_priority, float(priorities.max()))


class NStep:
    """Turns each environment's stream of steps into ``n``-step transitions (notes §4.4.2's
    n-step return used as the Q target, Hessel et al. 2018).

    :meth:`push` takes one step of every environment and returns the transitions that are now
    complete: the step of ``n`` steps ago with ``R = sum_{k<n} gamma^k r_{t+k}``,
    ``next_obs = s_{t+n}`` and ``discount = gamma^n``; where an episode ends, every pending
    step of it, with the rewards up to the end, the final observation and ``gamma^m``
    (``0`` if the end was terminal). With ``n = 1`` it is the plain one-step transition.

    Example (one environment, ``gamma = 0.5``, ``n = 2``):
        >>> fold = NStep(n=2, gamma=0.5, n_envs=1)
        >>> x = np.zeros((1, 1), np.float32)
        >>> fold.push(x, np.array([0]), np.array([1.0]), x + 1, np.array([False]),
        ...           np.array([False]))[2].tolist()
        []
        >>> fold.push(x + 1, np.array([0]), np.array([2.0]), x + 2, np.array([False]),
        ...           np.array([False]))[2].tolist()
        [2.0]
    """

    def __init__(self, n: int, gamma: float, n_envs: int) -> None:
        if n < 1:
            raise ValueError(f"n_step must be at least 1, got {n}")
        self.n, self.gamma = n, gamma
        self.pending: list[list[tuple[Any, Any, float]]] = [[] for _ in range(n_envs)]

    def push(
        self,
        obs: Float32Array,
        actions: NDArray[Any],
        rewards: FloatArray,
        next_obs: Float32Array,
        terminated: BoolArray,
        dones: BoolArray,
    ) -> tuple[Float32Array, NDArray[Any], FloatArray, Float32Array, FloatArray]:
        """One step of every environment (``next_obs``: the final observation where
        ``dones``); returns ``(obs, actions, returns, next_obs, discounts)`` rows."""
        if self.n == 1:  # the common case, without the per-environment bookkeeping
            discounts = np.where(terminated, 0.0, self.gamma)
            return obs, actions, np.asarray(rewards, dtype=np.float64), next_obs, discounts
        out_obs, out_actions, out_returns, out_next, out_discounts = [], [], [], [], []
        for i, queue in enumerate(self.pending):
            queue.append((obs[i], actions[i], float(rewards[i])))
            ready = len(queue) if dones[i] else (1 if len(queue) == self.n else 0)
            for _ in range(ready):
                steps = len(queue)
                G = sum(self.gamma**k * r for k, (_, _, r) in enumerate(queue))
                first_obs, first_action, _ = queue.pop(0)
                out_obs.append(first_obs)
                out_actions.append(first_action)
                out_returns.append(G)
                out_next.append(next_obs[i])
                out_discounts.append(0.0 if terminated[i] else self.gamma**steps)
            if dones[i]:
                queue.clear()
        if not out_obs:
            empty_obs = obs[:0]
            return empty_obs, actions[:0], np.zeros(0), empty_obs, np.zeros(0)
        return (
            np.stack(out_obs),
            np.stack(out_actions),
            np.array(out_returns),
            np.stack(out_next),
            np.array(out_discounts),
        )


#: ``compute_reward(achieved_goal, desired_goal, info)`` of a goal env, vectorized over rows.
RewardFunction = Callable[[NDArray[Any], NDArray[Any], Any], NDArray[Any]]
HER_STRATEGIES = ("none", "final", "future")


@dataclass(frozen=True)
class GoalSlices:
    """Where the achieved and desired goals sit in a goal env's flat observation (see
    :class:`sdm_core.rl.spaces.ObsEncoding` ``kind="goal"``)."""

    achieved: slice
    desired: slice


def relabel(
    obs: Float32Array,
    actions: NDArray[Any],
    next_obs: Float32Array,
    goals: GoalSlices,
    compute_reward: RewardFunction,
    compute_terminated: RewardFunction,
    gamma: float,
    strategy: str,
    k: int,
    rng: np.random.Generator,
) -> tuple[Float32Array, NDArray[Any], FloatArray, Float32Array, FloatArray]:
    """Hindsight relabelling of one finished episode of ``T`` steps (Andrychowicz et al. 2017,
    Algorithm 1; notes §11.1): the transitions again with goals the episode achieved.

    ``"final"``: each step once more with the goal achieved at the end of the episode;
    ``"future"``: each step ``t`` ``k`` more times, each with the goal achieved after a step
    ``t' >= t`` drawn uniformly. Rewards and terminations come from the env's vectorized
    ``compute_reward`` / ``compute_terminated`` on the achieved goal after the step and the new
    goal; the returned rows (``obs, actions, rewards, next_obs, discounts``) are to be added to
    the buffer beside the original transitions.
    """
    if strategy not in HER_STRATEGIES:
        raise ValueError(f"her strategy must be one of {HER_STRATEGIES}, got {strategy!r}")
    T = len(obs)
    if strategy == "none" or T == 0:
        return obs[:0], actions[:0], np.zeros(0), next_obs[:0], np.zeros(0)
    achieved_after = next_obs[:, goals.achieved]
    if strategy == "final":
        steps = np.arange(T)
        future = np.full(T, T - 1)
    else:
        steps = np.repeat(np.arange(T), k)
        future = steps + (rng.random(len(steps)) * (T - steps)).astype(np.int64)  # t' in [t, T)
    new_goals = achieved_after[future]
    new_obs, new_next = obs[steps].copy(), next_obs[steps].copy()
    new_obs[:, goals.desired] = new_goals
    new_next[:, goals.desired] = new_goals
    achieved = achieved_after[steps]
    rewards = np.asarray(compute_reward(achieved, new_goals, {}), dtype=np.float64)
    terminated = np.asarray(compute_terminated(achieved, new_goals, {}), dtype=bool)
    return new_obs, actions[steps], rewards, new_next, np.where(terminated, 0.0, gamma)
