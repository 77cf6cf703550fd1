"""Tabular Q-learning (notes §9.2.1, Algorithm 13) with an epsilon-greedy behaviour policy.

Each observed step ``(s, a, r, s')`` moves one entry of the table toward its sampled Bellman
target (notes Eq. 42)::

    Q(s, a) <- Q(s, a) + alpha_t (r + gamma max_a' Q(s', a') - Q(s, a))

and a step that ends the episode (``next_state=None``: a purchase, a visitor who leaves, or an
abandoned session) has the target ``r`` alone. The step size is
``alpha_t = alpha / N(s, a)^alpha_decay`` with ``N(s, a)`` the number of updates of that entry,
this one included: ``alpha_decay = 0`` is the constant step of the notes, ``alpha_decay = 1``
with ``alpha = 1`` makes ``Q(s, a)`` the running mean of its targets, and any decay in
``(0.5, 1]`` meets the Robbins-Monro conditions under which Q-learning converges (Watkins and
Dayan 1992).

The behaviour policy is the notes' epsilon-greedy ``pi_b``: ``argmax_a Q(s, a)`` (ties split
evenly) with probability ``1 - epsilon``, uniform otherwise. Here ``epsilon`` is the
``exploration`` rate that mixes every policy of :mod:`sdm_core.learner`, so the logged
propensity of every step is exact and never zero.

The state is a state id ``s`` in ``[0, n_states)``; it takes the place of a bandit's context in
the uniform API (``probabilities``, ``select``, ``update``, ``to_dict``, and
``batch_probabilities`` with an ``(n,)`` array of state ids). With
``next_state=None`` on every update (every step terminal) Q-learning is a per-state bandit
that averages the rewards of each action: the myopic learner of notes §3.1.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from sdm_core.learner import (
    DiscretePolicy,
    Distribution,
    FloatArray,
    IntArray,
    Transition,
    argmax_probabilities,
    batch_argmax_probabilities,
    eligible_mask,
    eligible_masks,
)


@dataclass(kw_only=True)
class QLearning(DiscretePolicy):
    """Tabular Q-learning over ``n_states`` states and ``n_arms`` actions.

    Parameters:
        n_states: number of states ``|S|``; states are ids ``0 .. n_states - 1``.
        n_arms: number of actions ``|A|``.
        gamma: discount factor in ``[0, 1]`` (notes §3.3, Eq. 8).
        alpha: step size, in ``(0, 1]``.
        alpha_decay: ``alpha_t = alpha / N(s, a)^alpha_decay``; ``0`` keeps it constant.
        initial_q: the value every entry starts at (Algorithm 13, line 2: zero).
        exploration: epsilon of the epsilon-greedy behaviour policy.

    Example:
        >>> policy = QLearning(n_states=2, n_arms=2, gamma=0.9, alpha=0.5, exploration=0.1)
        >>> policy.update(0, 1, 1.0, next_state=1)  # Q(0, 1) += 0.5 (1 + 0.9 * 0 - 0)
        >>> policy.update(1, 0, 2.0)                # terminal: Q(1, 0) += 0.5 (2 - 0)
        >>> policy.Q.tolist()
        [[0.0, 0.5], [1.0, 0.0]]
        >>> policy.probabilities(0).round(3).tolist()  # greedy on action 1, epsilon = 0.1
        [0.05, 0.95]
    """

    algorithm = "qlearning"
    observes = "state"
    update_rule = "qlearning"
    update_parameters = ("gamma", "alpha", "alpha_decay")

    n_states: int
    gamma: float = 0.95
    alpha: float = 0.1
    alpha_decay: float = 0.0
    initial_q: float = 0.0
    exploration: float = 0.1

    Q: FloatArray = field(init=False)
    visits: FloatArray = field(init=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.n_states < 1:
            raise ValueError(f"n_states must be at least 1, got {self.n_states}")
        if not 0.0 <= self.gamma <= 1.0:
            raise ValueError(f"gamma must be in [0, 1], got {self.gamma}")
        if not 0.0 < self.alpha <= 1.0:
            raise ValueError(f"alpha must be in (0, 1], got {self.alpha}")
        if not 0.0 <= self.alpha_decay <= 1.0:
            raise ValueError(f"alpha_decay must be in [0, 1], got {self.alpha_decay}")
        if not math.isfinite(self.initial_q):
            raise ValueError(f"initial_q must be finite, got {self.initial_q}")
        self.Q = np.full((self.n_states, self.n_arms), float(self.initial_q))
        self.visits = np.zeros((self.n_states, self.n_arms))

    def distribution(
        self, context: ArrayLike | None = None, eligible: ArrayLike | None = None
    ) -> Distribution:
        """The epsilon-greedy ``pi_b(. | s)`` for the state id ``context``."""
        mask = None if eligible is None else eligible_mask(eligible, self.n_arms)
        greedy = argmax_probabilities(self.Q[self.state_index(context)], mask)
        return Distribution(self.mix_exploration(greedy, mask))

    def batch_probabilities(self, contexts: ArrayLike | None, eligible: ArrayLike) -> FloatArray:
        """:meth:`probabilities` of ``n`` steps at once; ``contexts``: their state ids ``(n,)``."""
        masks = eligible_masks(eligible, self.n_arms)
        s = self.state_indices(contexts, len(masks))
        greedy = batch_argmax_probabilities(self.Q[s], masks)
        return self.mix_exploration(greedy, masks)

    def update(
        self, context: ArrayLike | None, arm: int, reward: float, next_state: Any = None
    ) -> None:
        """Learn the step ``(s, a, r, s')`` (Eq. 42); ``next_state=None`` ends the episode."""
        s = self.state_index(context)
        self.check_arm_reward(arm, reward)
        target = reward
        if next_state is not None:
            target = reward + self.gamma * float(self.Q[self.state_index(next_state)].max())
        self.visits[s, arm] += 1.0
        step = self.alpha / float(self.visits[s, arm]) ** self.alpha_decay
        self.Q[s, arm] += step * (target - float(self.Q[s, arm]))

    def learn(self, transition: Transition) -> None:
        """Learn one step; a truncated step still bootstraps from ``next_obs``, a terminal one
        does not."""
        next_state = None if transition.terminated else transition.next_obs
        self.update(transition.obs, int(transition.action), float(transition.reward), next_state)

    def greedy_actions(self, observations: ArrayLike | None, n: int) -> IntArray:
        """``argmax_a Q(s, a)`` for each of ``n`` state ids, ties to the lowest action."""
        actions: IntArray = self.Q[self.state_indices(observations, n)].argmax(axis=1)
        return actions

    @property
    def bootstraps(self) -> bool:
        return self.gamma > 0.0

    def state_index(self, state: ArrayLike | None) -> int:
        """``state`` as a validated state id."""
        value = np.asarray(state)
        if value.ndim != 0 or not np.issubdtype(value.dtype, np.integer):
            raise ValueError(f"the state must be an integer id, got {state!r}")
        s = int(value)
        if not 0 <= s < self.n_states:
            raise ValueError(f"the state must be in [0, {self.n_states}), got {s}")
        return s

    def state_indices(self, states: ArrayLike | None, n: int) -> IntArray:
        """``n`` states as validated state ids, shape ``(n,)``."""
        if states is None:
            raise ValueError("Q-learning needs the state of every step; these events have none")
        s = np.asarray(states)
        if s.shape != (n,) or not (np.issubdtype(s.dtype, np.integer) or n == 0):
            raise ValueError(f"states must be {n} integer state ids, got {s.dtype} {s.shape}")
        if n and not (s.min() >= 0 and s.max() < self.n_states):
            raise ValueError(f"every state must be in [0, {self.n_states})")
        ids: IntArray = s.astype(np.int64)
        return ids
