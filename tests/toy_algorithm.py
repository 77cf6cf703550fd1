"""A toy algorithm, defined outside the library, for the test that an algorithm is one file and
one registry line (``tests/service/test_new_algorithm.py``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sdm_core.bandits.counting import CountingPolicy
from sdm_core.learner import BoolArray, FloatArray, argmax_probabilities


@dataclass(kw_only=True)
class GreedyMean(CountingPolicy):
    """Plays the best empirical mean, arms never played first (pure exploitation)."""

    algorithm = "toy-greedy"

    def policy_probabilities(
        self, context: FloatArray | None, mask: BoolArray | None
    ) -> FloatArray:
        return argmax_probabilities(np.where(self.n > 0, self.mu_hat, np.inf), mask)
