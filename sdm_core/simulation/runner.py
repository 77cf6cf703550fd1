"""Run bandit policies on simulated users and measure their regret (notes §2.1 Eq. 2, §2.2).

The quantity reported is the cumulative pseudo-regret of notes §2.1 Eq. 2 and its contextual
form of §2.2::

    Regret(T) = sum_{t=1}^T  max_k mu(x_t, k) - mu(x_t, a_t)

where ``mu(x, k)`` is the environment's exact expected reward (``env.expected_rewards``), not
the noisy reward drawn for the round, so a run measures the policy's choices and not the luck of
its rewards. The expectation of Eq. 2 is estimated by the mean over ``N`` seeds, with a 95%
normal confidence band ``mean +- 1.96 sd / sqrt(N)`` of that mean at every round ``t``.

Reproducibility: seed ``s`` makes one ``np.random.default_rng(s)``, spawned into three
independent streams, for the users' contexts, for their rewards and for the policy's own draws.
Two policies run on the same seeds therefore meet the same users in the same order (a paired
comparison), and the same seeds always give the same curves.

>>> import numpy as np
>>> class TwoArms:  # a context-free bandit with means 0.5 and 0.25
...     n_arms, context_shape = 2, None
...     def sample_context(self, rng): return None
...     def expected_rewards(self, context): return np.array([0.5, 0.25])
...     def sample_reward(self, context, arm, rng): return float(rng.random() < [0.5, 0.25][arm])
>>> result = simulate(TwoArms(), "ucb", horizon=200, seeds=range(5))
>>> result.cumulative_regret.shape
(5, 200)
>>> bool(result.lower[-1] <= result.mean[-1] <= result.upper[-1])
True
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from functools import cached_property

import numpy as np

from sdm_core.envs.base import BanditEnv, FloatArray
from sdm_core.learner import Z_95, DiscretePolicy
from sdm_core.policies import ALGORITHMS, make_policy
from sdm_core.simulation.loop import (
    Actor,
    ProgressCallback,
    Rounds,
    reporting,
    rollout,
    seed_streams,
)
from sdm_core.specs import PolicySpec, parse_policy_spec

#: Rounds between two progress reports (keeps the callback out of the per-round loop).
PROGRESS_EVERY = 500


Policy = Actor
"""What the runner needs of a policy: the ``select``/``learn`` pair of every learner."""


PolicyFactory = Callable[[np.random.Generator], Policy]
"""A fresh policy for one seed, given that seed's stream for the policy's own draws."""


@dataclass(frozen=True)
class RegretCurves:
    """One policy's cumulative regret on every seed, with its mean and 95% band over seeds.

    Attributes:
        label: the policy's name in tables and plots.
        seeds: the seeds run, one row each.
        cumulative_regret: ``Regret(t)`` of Eq. 2 for ``t = 1..T``, shape ``(N, T)``.
        total_reward: the sum of the rewards drawn on each seed, shape ``(N,)``.
    """

    label: str
    seeds: tuple[int, ...]
    cumulative_regret: FloatArray
    total_reward: FloatArray

    @property
    def horizon(self) -> int:
        """``T``, the number of rounds per seed."""
        return int(self.cumulative_regret.shape[1])

    @property
    def n_seeds(self) -> int:
        """``N``, the number of seeds."""
        return len(self.seeds)

    @cached_property
    def mean(self) -> FloatArray:
        """The mean cumulative regret over seeds at every round, shape ``(T,)``."""
        return np.asarray(self.cumulative_regret.mean(axis=0))

    @cached_property
    def half_width(self) -> FloatArray:
        """``1.96 sd / sqrt(N)`` at every round; NaN with one seed (no spread to estimate)."""
        if self.n_seeds < 2:
            return np.full(self.horizon, np.nan)
        sd = self.cumulative_regret.std(axis=0, ddof=1)
        return np.asarray(Z_95 * sd / np.sqrt(self.n_seeds))

    @property
    def lower(self) -> FloatArray:
        """Lower end of the 95% confidence band of the mean, shape ``(T,)``."""
        return self.mean - self.half_width

    @property
    def upper(self) -> FloatArray:
        """Upper end of the 95% confidence band of the mean, shape ``(T,)``."""
        return self.mean + self.half_width

    @property
    def final_regret(self) -> float:
        """The mean of ``Regret(T)`` over seeds."""
        return float(self.mean[-1])

    @property
    def mean_reward_per_round(self) -> float:
        """The mean over seeds of the total reward, divided by ``T``."""
        return float(self.total_reward.mean() / self.horizon)


def build_policy(
    spec: PolicySpec | str,
    env: BanditEnv,
    horizon: int,
    rng: np.random.Generator | None = None,
) -> DiscretePolicy:
    """A new policy for ``spec``, completed with what the environment and the run know.

    ``n_arms`` is the environment's; LinUCB's ``context_dim`` is the last axis of its
    ``context_shape`` (an error if it has no context); a policy with a ``horizon`` (ETC, which
    sets ``m = T^(2/3)`` from it, notes §2.1.1) gets ``horizon``; a policy with a ``seed`` for its
    own Monte Carlo draws (Thompson sampling) gets one from ``rng``, so seeds stay independent.
    Values given in the spec win.
    """
    spec = parse_policy_spec(spec) if isinstance(spec, str) else spec
    accepted = {f.name for f in dataclasses.fields(ALGORITHMS[spec.algorithm]) if f.init}
    params = {"n_arms": env.n_arms, **spec.params}
    if "context_dim" in accepted:
        if env.context_shape is None:
            raise ValueError(
                f"{spec.label} needs a context, but the environment has none "
                "(context_shape is None); use a contextual environment"
            )
        params["context_dim"] = env.context_shape[-1]
    if "horizon" in accepted and params.get("horizon") is None:
        params["horizon"] = horizon
    if "seed" in accepted and "seed" not in params and rng is not None:
        params["seed"] = int(rng.integers(2**32))
    try:
        return make_policy(spec.algorithm, **params)
    except ValueError as error:
        raise ValueError(f"policy {spec.label!r}: {error}") from None


def run_policy(
    env: BanditEnv,
    new_policy: PolicyFactory,
    horizon: int,
    seeds: Iterable[int],
    *,
    label: str,
    progress: ProgressCallback | None = None,
) -> RegretCurves:
    """Run a fresh ``new_policy(rng)`` for ``horizon`` rounds on each seed; its regret curves.

    This is the loop of every simulation; :func:`simulate` and :func:`compare` call it with
    policies built from specs, and any object with ``select``/``update`` can be run with it.
    """
    check_horizon(horizon)
    seed_tuple = check_seeds(seeds)
    regret = np.empty((len(seed_tuple), horizon))
    total_reward = np.empty(len(seed_tuple))
    for i, seed in enumerate(seed_tuple):
        env_rngs, policy_rng = seed_streams(seed, Rounds.streams)
        policy = new_policy(policy_rng)
        report = reporting(progress, PROGRESS_EVERY, horizon)
        steps = rollout(Rounds(env, env_rngs), policy, horizon, policy_rng, report)
        regret[i] = steps.cumulative_regret()  # Eq. 2: Regret(t) = sum of the per-round gaps
        total_reward[i] = steps.reward.sum()
    return RegretCurves(
        label=label, seeds=seed_tuple, cumulative_regret=regret, total_reward=total_reward
    )


def simulate(
    env: BanditEnv,
    spec: PolicySpec | str,
    horizon: int,
    seeds: Iterable[int],
    *,
    progress: ProgressCallback | None = None,
) -> RegretCurves:
    """The regret curves of the policy ``spec`` (see :mod:`sdm_core.specs`) on ``env``."""
    spec = parse_policy_spec(spec) if isinstance(spec, str) else spec
    check_horizon(horizon)
    build_policy(spec, env, horizon)  # a bad spec fails now, not after the first seed

    def new_policy(rng: np.random.Generator) -> Policy:
        return build_policy(spec, env, horizon, rng)

    return run_policy(env, new_policy, horizon, seeds, label=spec.label, progress=progress)


def compare(
    env: BanditEnv,
    specs: Sequence[PolicySpec | str],
    horizon: int,
    seeds: Iterable[int],
    *,
    progress: ProgressCallback | None = None,
) -> list[RegretCurves]:
    """The regret curves of several policies on the same seeds, hence the same users.

    Every spec is checked (:func:`check_specs`) before any is run.
    """
    parsed = check_specs(env, specs, horizon)
    seed_tuple = check_seeds(seeds)
    return [simulate(env, spec, horizon, seed_tuple, progress=progress) for spec in parsed]


def check_specs(
    env: BanditEnv, specs: Sequence[PolicySpec | str], horizon: int
) -> list[PolicySpec]:
    """The parsed specs, if each builds a policy for ``env`` and their labels are distinct."""
    parsed = distinct_specs(specs)
    check_horizon(horizon)
    for spec in parsed:
        build_policy(spec, env, horizon)
    return parsed


def distinct_specs(specs: Sequence[PolicySpec | str]) -> list[PolicySpec]:
    """The specs parsed, if there is at least one and no two share a label (a comparison
    tells its policies apart by label)."""
    parsed = [parse_policy_spec(s) if isinstance(s, str) else s for s in specs]
    if not parsed:
        raise ValueError("no policy to compare")
    labels = [spec.label for spec in parsed]
    for label in labels:
        if labels.count(label) > 1:
            raise ValueError(f"two policies are labelled {label!r}; give one a label=...")
    return parsed


def check_horizon(horizon: int) -> None:
    """Reject a horizon below one round."""
    if isinstance(horizon, bool) or not isinstance(horizon, int) or horizon < 1:
        raise ValueError(f"horizon must be a whole number of rounds >= 1, got {horizon!r}")


def check_seeds(seeds: Iterable[int]) -> tuple[int, ...]:
    """The seeds as a tuple of distinct non-negative integers, at least one."""
    seed_tuple = tuple(int(seed) for seed in seeds)
    if not seed_tuple:
        raise ValueError("at least one seed is needed")
    if min(seed_tuple) < 0:
        raise ValueError(f"seeds must be non-negative, got {min(seed_tuple)}")
    if len(set(seed_tuple)) < len(seed_tuple):
        raise ValueError("seeds must be distinct (a repeated seed repeats the same run)")
    return seed_tuple
