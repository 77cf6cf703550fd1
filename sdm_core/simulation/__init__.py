"""Simulated runs of bandit policies: regret curves (notes §2.1 Eq. 2), plots and progress.

Compare policies on one environment as Figure 1b of the notes does::

    env = make_env("landing-pages", seed=0)
    results = compare(env, ["ucb", "etc", "thompson"], horizon=10_000, seeds=range(20))
    plot_regret(results, "regret.png", env_name="landing-pages")

Policy specs are described in :mod:`sdm_core.specs`, the runner and its seeding in
:mod:`sdm_core.simulation.runner`.
"""

from __future__ import annotations

from sdm_core.learner import Z_95
from sdm_core.simulation.loop import ProgressCallback
from sdm_core.simulation.progress import progress_bar
from sdm_core.simulation.report import plot_regret, summary
from sdm_core.simulation.runner import (
    Policy,
    PolicyFactory,
    RegretCurves,
    build_policy,
    check_specs,
    compare,
    run_policy,
    simulate,
)
from sdm_core.specs import PolicySpec, parse_policy_spec, parse_value

__all__ = [
    "Z_95",
    "Policy",
    "PolicyFactory",
    "PolicySpec",
    "ProgressCallback",
    "RegretCurves",
    "build_policy",
    "check_specs",
    "compare",
    "parse_policy_spec",
    "parse_value",
    "plot_regret",
    "progress_bar",
    "run_policy",
    "simulate",
    "summary",
]
