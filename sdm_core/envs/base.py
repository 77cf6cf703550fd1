"""What a simulated bandit environment offers: seeded users and their exact expected rewards.

An environment is one fixed problem instance (drawn from its own seed when it is random). Each
round it shows a context, the learner picks an arm and the environment samples a reward. The
randomness of a run comes from the ``rng`` passed in, so one instance serves many seeds. Because
every environment knows the expected reward of every arm in every context, regret is computed
exactly (pseudo-regret, notes §2.1 Eq. 2 and §2.2), not from noisy rewards.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from sdm_core.learner import FloatArray


class BanditEnv(Protocol):
    """A bandit problem: ``n_arms`` arms; contexts of shape ``context_shape`` (``None`` if none)."""

    @property
    def n_arms(self) -> int: ...

    @property
    def context_shape(self) -> tuple[int, ...] | None:
        """``None`` (no context), ``(d,)`` (shared context) or ``(K, d)`` (per-arm contexts)."""
        ...

    def sample_context(self, rng: np.random.Generator) -> FloatArray | None:
        """The next user's context (``None`` for a context-free bandit)."""
        ...

    def expected_rewards(self, context: FloatArray | None) -> FloatArray:
        """The exact expected reward of every arm for ``context``, shape ``(K,)``."""
        ...

    def sample_reward(
        self, context: FloatArray | None, arm: int, rng: np.random.Generator
    ) -> float:
        """A reward drawn for playing ``arm`` in ``context``."""
        ...
