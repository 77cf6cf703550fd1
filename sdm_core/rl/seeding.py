"""One seed for a whole run: it spawns independent streams for the environments, the policy's
action draws, the network initialization (torch) and evaluation, so that the same seed gives
the same actions and the same learning curve, and changing one stream's use leaves the others.

Example:
    >>> a, b = Seeds.of(7), Seeds.of(7)
    >>> (a.env, a.torch) == (b.env, b.torch)
    True
    >>> a.policy_rng().random() == b.policy_rng().random()
    True
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Seeds:
    """The streams of a run spawned from ``seed`` with ``numpy.random.SeedSequence``.

    ``env``: the vector env's reset seed (sub-environment ``i`` gets ``env + i``); ``torch``: the
    seed of ``torch.manual_seed`` for the networks; ``policy_rng()``: the action draws;
    ``evaluation``: the seed of evaluation episodes.
    """

    seed: int
    env: int
    torch: int
    evaluation: int
    policy: np.random.SeedSequence

    @classmethod
    def of(cls, seed: int) -> Seeds:
        if seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed}")
        env, torch, evaluation, policy = np.random.SeedSequence(seed).spawn(4)
        return cls(
            seed=seed,
            env=int(env.generate_state(1)[0]),
            torch=int(torch.generate_state(1)[0]),
            evaluation=int(evaluation.generate_state(1)[0]),
            policy=policy,
        )

    def policy_rng(self) -> np.random.Generator:
        """A fresh generator of the action draws (the same sequence each call)."""
        return np.random.default_rng(self.policy)
