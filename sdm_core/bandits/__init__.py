"""Bandit policies of notes §2: one uniform API (see :mod:`sdm_core.bandits.base`); build
them by name with :func:`sdm_core.policies.make_policy`."""

from __future__ import annotations

from sdm_core.bandits.base import BanditPolicy
from sdm_core.bandits.epsilon_greedy import EpsilonGreedy
from sdm_core.bandits.etc import ExploreThenCommit
from sdm_core.bandits.linucb import LinUCB
from sdm_core.bandits.thompson import ThompsonSampling
from sdm_core.bandits.ucb import UCB
from sdm_core.learner import Decision

__all__ = [
    "UCB",
    "BanditPolicy",
    "Decision",
    "EpsilonGreedy",
    "ExploreThenCommit",
    "LinUCB",
    "ThompsonSampling",
]
