"""Simulated users of the landing-page example (notes §2.1, §2.2, §3), by name: one registry.

``make_env(name, seed, **params)`` builds one from :data:`ENVS`. Bandit environments satisfy
:class:`~sdm_core.envs.base.BanditEnv` and know their exact expected rewards, so regret is exact:

- ``"landing-pages"``: :meth:`LandingPages.random`, no context (notes §2.1);
- ``"contextual-linear"`` / ``"contextual-logistic"``: :meth:`ContextualVisitors.random` with that
  link, one shared visitor context of shape ``(13,)`` (notes §2.2);
- ``"page-features"``: :meth:`PageFeatures.random`, per-page contexts of shape ``(K, 78)``
  (notes §2.2.1, Li et al. 2010).

Each takes ``n_pages`` (default 5) and ``seed`` (default 0), the seed of the instance.
The sequential one (notes §3), ``"landing-mdp"``, is the Gymnasium env :class:`LandingPageMDP`
with its exact :class:`TabularModel`. Every environment is also a Gymnasium id (``sdm/...``,
:data:`ENVS` gives each one's), usable with ``gymnasium.make`` once this package is imported; a
bandit is then episodes of one round (:class:`~sdm_core.envs.gym_bandit.BanditGymEnv`).
The goal-conditioned environments of notes §11 (:mod:`sdm_core.envs.goal`, bit flipping and a
2D point reach, for hindsight experience replay) are Gymnasium ids only (:data:`GOAL_ENVS`).

>>> import numpy as np
>>> env = make_env("contextual-linear", seed=1, n_pages=3)
>>> x = env.sample_context(np.random.default_rng(0))
>>> env.n_arms, env.context_shape, env.expected_rewards(x).shape
(3, (13,), (3,))
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Literal

import gymnasium

from sdm_core.envs.base import BanditEnv
from sdm_core.envs.goal import GOAL_ENVS, BitFlipping, GoalEnv, PointReach
from sdm_core.envs.landing_mdp import LandingPageMDP, TabularModel
from sdm_core.envs.landing_pages import LandingPages
from sdm_core.envs.page_features import PageFeatures, encode_page
from sdm_core.envs.visitors import (
    ContextualVisitors,
    all_visitors,
    context_gap,
    encode,
    sample_visitor,
)

__all__ = [
    "BANDIT_ENVS",
    "ENVS",
    "GOAL_ENVS",
    "SEQUENTIAL_ENVS",
    "BanditEnv",
    "BitFlipping",
    "ContextualVisitors",
    "GoalEnv",
    "LandingPageMDP",
    "LandingPages",
    "PageFeatures",
    "PointReach",
    "TabularModel",
    "all_visitors",
    "context_gap",
    "encode",
    "encode_page",
    "make_env",
    "sample_visitor",
]


def landing_pages(n_pages: int = 5, seed: int = 0) -> BanditEnv:
    """K context-free landing pages (notes §2.1); see :meth:`LandingPages.random`."""
    return LandingPages.random(n_pages=n_pages, seed=seed)


def contextual_linear(n_pages: int = 5, seed: int = 0) -> BanditEnv:
    """Visitors with linear purchase probabilities (notes §2.2); see :class:`ContextualVisitors`."""
    return ContextualVisitors.random(n_pages=n_pages, seed=seed, link="linear")


def contextual_logistic(n_pages: int = 5, seed: int = 0) -> BanditEnv:
    """Visitors with logistic purchase probabilities (notes §2.2), a misspecified LinUCB model."""
    return ContextualVisitors.random(n_pages=n_pages, seed=seed, link="logistic")


def page_features(n_pages: int = 5, seed: int = 0) -> BanditEnv:
    """Per-page contexts and one shared linear model (notes §2.2.1); see :class:`PageFeatures`."""
    return PageFeatures.random(n_pages=n_pages, seed=seed)


@dataclass(frozen=True)
class EnvEntry:
    """A registered environment: how to build it, whether it is a bandit (rounds) or
    sequential (episodes of steps), and its Gymnasium id."""

    factory: Callable[..., Any]
    kind: Literal["bandit", "sequential"]
    gym_id: str


ENVS: dict[str, EnvEntry] = {
    "landing-pages": EnvEntry(landing_pages, "bandit", "sdm/LandingPages-v0"),
    "contextual-linear": EnvEntry(contextual_linear, "bandit", "sdm/ContextualLinear-v0"),
    "contextual-logistic": EnvEntry(contextual_logistic, "bandit", "sdm/ContextualLogistic-v0"),
    "page-features": EnvEntry(page_features, "bandit", "sdm/PageFeatures-v0"),
    "landing-mdp": EnvEntry(LandingPageMDP, "sequential", "sdm/LandingMDP-v0"),
}
BANDIT_ENVS = tuple(name for name, entry in ENVS.items() if entry.kind == "bandit")
SEQUENTIAL_ENVS = tuple(name for name, entry in ENVS.items() if entry.kind == "sequential")

for _name, _entry in ENVS.items():
    if _entry.gym_id not in gymnasium.registry:
        if _entry.kind == "bandit":
            gymnasium.register(
                _entry.gym_id, "sdm_core.envs.gym_bandit:BanditGymEnv", kwargs={"name": _name}
            )
        else:
            gymnasium.register(
                _entry.gym_id, f"{_entry.factory.__module__}:{_entry.factory.__name__}"
            )


def make_env(name: str, seed: int = 0, **params: Any) -> Any:
    """The environment registered as ``name`` in :data:`ENVS`, its instance drawn from ``seed``
    (a bandit's arms; the sequential environment is one fixed MDP, its randomness comes from
    ``reset(seed=...)``).

    Parameters:
        name: one of :data:`ENVS`.
        seed: seed of the instance's parameters; the rewards' randomness comes from the ``rng``
            passed to ``sample_context`` and ``sample_reward``.
        params: the environment's other parameters (``n_pages``).

    Raises ValueError for an unknown name or parameter, naming the valid ones.

    Example:
        >>> make_env("landing-pages", seed=0, n_pages=3).n_arms
        3
    """
    try:
        factory = ENVS[name].factory
    except KeyError:
        raise ValueError(f"unknown environment {name!r}; expected one of {sorted(ENVS)}") from None
    signature = inspect.signature(factory).parameters
    accepted = [p for p in signature if p not in ("seed", "render_mode")]
    unknown = sorted(set(params) - set(accepted))
    if unknown:
        raise ValueError(f"unknown parameter(s) {unknown} for {name!r}; expected {accepted}")
    if "seed" in signature:
        params["seed"] = seed
    return factory(**params)
