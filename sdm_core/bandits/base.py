"""The bandit policies' common base (notes §2): a discrete policy learning one reward per round.

Every bandit answers the decision side of :class:`sdm_core.learner.DiscretePolicy`, and learns
with ``update(context, arm, reward)``, or ``learn(transition)`` with a transition whose ``obs``
is the context.
"""

from __future__ import annotations

from dataclasses import dataclass

from numpy.typing import ArrayLike

from sdm_core.learner import DiscretePolicy, Transition


@dataclass(kw_only=True)
class BanditPolicy(DiscretePolicy):
    """A bandit: each round's reward is learned on its own (no next state)."""

    def update(self, context: ArrayLike | None, arm: int, reward: float) -> None:
        """Learn from ``reward`` observed after playing ``arm`` in ``context``."""
        raise NotImplementedError

    def learn(self, transition: Transition) -> None:
        self.update(transition.obs, int(transition.action), float(transition.reward))
