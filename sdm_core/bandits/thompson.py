"""Thompson sampling with Beta-Bernoulli or Gaussian posteriors (Thompson 1933; Russo et al. 2018,
"A Tutorial on Thompson Sampling", §3 and §4; the notes' landing-page bandit of §2.1).

Thompson sampling plays arm ``k`` with the posterior probability that ``k`` is the best arm,
``P(k = argmax_j mu_j | data)``. That probability has no closed form, so it is estimated by Monte
Carlo: ``n_draws`` joint draws of all arms' means from the posterior, vectorized, and the
fraction of draws each eligible arm wins. The decision is then drawn from these probabilities,
so the logged propensity is exactly the probability the arm was chosen with. The draws are
seeded by ``seed`` and the number of rewards learned, so the probabilities are a function of the
model state: the same state always yields the same distribution.

Posteriors, from the additive statistics ``n_k`` and ``s_k = sum of rewards``:

- ``bernoulli``: rewards in [0, 1] (a fractional reward counts as a fractional success),
  ``mu_k ~ Beta(alpha0 + s_k, beta0 + n_k - s_k)``;
- ``gaussian``: known noise ``sigma``, prior ``N(mu0, sigma0^2)``; the posterior is normal with
  precision ``1/sigma0^2 + n_k/sigma^2`` and mean ``(mu0/sigma0^2 + s_k/sigma^2) / precision``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike

from sdm_core.bandits.counting import CountingPolicy
from sdm_core.learner import BoolArray, FloatArray

#: The most posterior draws (``n_draws x n_arms``) one distribution takes: about 40 ms on a
#: 2-core test machine, recomputed at each decision after a reward.
MAX_DRAWS = 250_000


@dataclass(kw_only=True)
class ThompsonSampling(CountingPolicy):
    """Thompson sampling whose arm probabilities are estimated from ``n_draws`` posterior draws.

    Parameters:
        n_arms: number of arms ``K``.
        likelihood: ``"bernoulli"`` (rewards in [0, 1]) or ``"gaussian"``.
        n_draws: posterior draws used to estimate each arm's probability of being best.
        seed: seed of the posterior draws.
        alpha0, beta0: Beta prior (bernoulli).
        mu0, sigma0, sigma: Normal prior on the mean and known reward noise (gaussian).
        exploration: uniform mixing rate (see :mod:`sdm_core.bandits.base`).

    Example:
        >>> policy = ThompsonSampling(n_arms=2, n_draws=10_000)
        >>> for _ in range(20):
        ...     policy.update(None, 0, 1.0); policy.update(None, 1, 0.0)
        >>> float(policy.probabilities()[0])
        1.0
    """

    algorithm = "thompson"
    derived_fields = ("cache",)

    likelihood: Literal["bernoulli", "gaussian"] = "bernoulli"
    n_draws: int = 1000
    seed: int = 0
    alpha0: float = 1.0
    beta0: float = 1.0
    mu0: float = 0.0
    sigma0: float = 1.0
    sigma: float = 1.0
    cache: dict[tuple[float, bytes], FloatArray] = field(
        init=False, default_factory=dict, repr=False, compare=False
    )

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.likelihood not in ("bernoulli", "gaussian"):
            raise ValueError(f"likelihood must be 'bernoulli' or 'gaussian': {self.likelihood!r}")
        if self.n_draws < 1:
            raise ValueError(f"n_draws must be at least 1, got {self.n_draws}")
        if self.n_draws * self.n_arms > MAX_DRAWS:
            raise ValueError(
                f"n_draws x arms must be at most {MAX_DRAWS:,} (each decision after a reward "
                f"draws that many posterior samples), got {self.n_draws * self.n_arms:,}"
            )
        if self.seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {self.seed}")
        if min(self.alpha0, self.beta0, self.sigma0, self.sigma) <= 0.0:
            raise ValueError("alpha0, beta0, sigma0 and sigma must be positive")

    def posterior_draws(self, rng: np.random.Generator) -> FloatArray:
        """``n_draws`` joint draws of every arm's mean reward, shape ``(n_draws, K)``."""
        size = (self.n_draws, self.n_arms)
        if self.likelihood == "bernoulli":
            a = self.alpha0 + self.reward_sum
            b = self.beta0 + self.n - self.reward_sum
            return rng.beta(a, b, size=size)
        precision = 1.0 / self.sigma0**2 + self.n / self.sigma**2
        mean = (self.mu0 / self.sigma0**2 + self.reward_sum / self.sigma**2) / precision
        return rng.normal(mean, 1.0 / np.sqrt(precision), size=size)

    def policy_probabilities(
        self, context: FloatArray | None, mask: BoolArray | None
    ) -> FloatArray:
        key = (float(self.n.sum()), b"" if mask is None else mask.tobytes())
        cached = self.cache.get(key)
        if cached is None:
            rng = np.random.default_rng([self.seed, int(key[0])])
            draws = self.posterior_draws(rng)
            if mask is not None:
                draws[:, ~mask] = -np.inf
            wins = np.bincount(draws.argmax(axis=1), minlength=self.n_arms)
            cached = wins / self.n_draws
            self.cache.clear()  # one entry: the state only moves forward
            self.cache[key] = cached
        return cached

    def reward_range(self) -> tuple[float, float]:
        return (0.0, 1.0) if self.likelihood == "bernoulli" else super().reward_range()

    def update(self, context: ArrayLike | None, arm: int, reward: float) -> None:
        if self.likelihood == "bernoulli" and not 0.0 <= reward <= 1.0:
            raise ValueError(f"bernoulli Thompson sampling needs rewards in [0, 1], got {reward}")
        super().update(context, arm, reward)

    def refresh_derived(self) -> None:
        self.cache.clear()
