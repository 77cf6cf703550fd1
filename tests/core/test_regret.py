"""Measured regret against the bounds of notes §2 (fixed seeds, so the figures are exact).

Rewards here are Bernoulli, in [0, 1], hence 1/2-subgaussian and so 1-subgaussian: the
assumption under which the notes state Eq. 3 (ETC) and the Auer et al. bound (UCB). Both bound
the expected regret; the tests compare the mean over 30 seeds, whose standard error (about 8 for
ETC and 2 for UCB, from the spread of these same runs) is far below each margin.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from sdm_core.bandits.etc import default_m
from sdm_core.envs import make_env
from sdm_core.envs.landing_pages import LandingPages
from sdm_core.simulation import RegretCurves, simulate

pytestmark = pytest.mark.slow

MEANS = [0.5, 0.45, 0.4, 0.3]
GAPS = max(MEANS) - np.array(MEANS)
T = 5000
SEEDS = range(30)


def run(spec: str, env: object = None, horizon: int = T, seeds: range = SEEDS) -> RegretCurves:
    return simulate(env or LandingPages.bernoulli(MEANS), spec, horizon, seeds)  # type: ignore[arg-type]


def test_etc_regret_is_under_eq_3_and_explores_m_times_each_arm() -> None:
    """Eq. 3 with m = T^(2/3) = 293 gives 487; ETC measures about 116 (a margin of 4x).

    Exploring costs exactly m * sum(Delta_k) = 102.6 on every seed, so each run's regret is at
    least that: a smaller value would mean ETC did not explore each arm m times.
    """
    m = default_m(T, len(MEANS))
    assert m == math.ceil(T ** (2 / 3))
    bound = m * GAPS.sum() + (T - m * len(MEANS)) * np.sum(GAPS * np.exp(-m * GAPS**2 / 4))
    curves = run("etc")
    assert curves.final_regret <= bound
    assert curves.final_regret <= bound / 3
    assert curves.cumulative_regret[:, -1].min() >= m * GAPS.sum() - 1e-9


def test_ucb_regret_is_under_the_auer_et_al_bound() -> None:
    """8 sum log(T)/Delta_k + (1 + pi^2/3) sum Delta_k = 2386 here; UCB measures about 214."""
    positive = GAPS[GAPS > 0]
    bound = 8 * np.sum(math.log(T) / positive) + (1 + math.pi**2 / 3) * GAPS.sum()
    curves = run("ucb")
    assert curves.final_regret <= bound / 5
    # Regret grows like log t, not like t: the second half of the run costs less than the first.
    assert curves.final_regret - curves.mean[T // 2 - 1] < curves.mean[T // 2 - 1]


def test_linucb_regret_is_sublinear_and_well_below_ucb_and_etc_with_context() -> None:
    """On visitors whose best page depends on who they are, the context-free bandits pay a
    constant regret per round for ever, LinUCB (notes §2.2.1) learns the linear model.

    Measured over 5 seeds at T = 3000: LinUCB about 103 (95% half-width 11), UCB 647, ETC 622.
    LinUCB's second half costs about 0.3 of its first half (sublinear), UCB's about 1.0
    (linear). The bounds below leave a margin of at least 1.5x on each side of these figures.
    """
    env = make_env("contextual-linear", seed=0)
    horizon, half = 3000, 1499
    linucb, ucb, etc = (run(spec, env, horizon, range(5)) for spec in ("linucb", "ucb", "etc"))
    assert linucb.final_regret < 0.3 * min(ucb.final_regret, etc.final_regret)
    assert linucb.final_regret - linucb.mean[half] < 0.5 * linucb.mean[half]
    assert ucb.final_regret - ucb.mean[half] > 0.7 * ucb.mean[half]
