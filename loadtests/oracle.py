"""The oracle's figures: what the simulated users' exact expected rewards and the landing-page
MDP's exact values say each policy should reach, and what each reached (regret, values)."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from loadtests.scenario import ENV_SEED, N_PAGES
from loadtests.tally import PolicyTally
from sdm_core import dp
from sdm_core.envs import ContextualVisitors, LandingPageMDP, all_visitors
from sdm_core.learner import FloatArray
from sdm_core.simulation.episodes import reference_values

#: Share of the run's decisions (first and last) compared to show learning.
EDGE_SHARE = 0.2


def bandit_references() -> dict[str, float]:
    """Exact per-visitor means over the whole visitor population: the oracle (best page for each
    visitor), the best single page (what a context-free policy can reach) and a uniform choice."""
    env = ContextualVisitors.random(n_pages=N_PAGES, seed=ENV_SEED, link="linear")
    X, weights = all_visitors()
    mu = env.profits * (X @ env.theta.T)
    return {
        "oracle": float(weights @ mu.max(axis=1)),
        "best_single_page": float((weights @ mu).max()),
        "uniform": float(weights @ mu.mean(axis=1)),
    }


def session_references() -> dict[str, float]:
    """Exact returns on the landing-page MDP: optimal, myopic, and uniform (the policy before
    learning: every Q is 0, so the greedy choice is a tie split evenly)."""
    model = LandingPageMDP().model()
    refs = reference_values(model)
    n_states, n_actions = model.R.shape
    uniform = np.full((n_states, n_actions), 1.0 / n_actions)
    return {
        "optimum": refs.optimum,
        "myopic": refs.myopic,
        "uniform": model.expected_return(dp.policy_evaluation(model.P, model.R, uniform, 1.0)),
    }


def _mean(values: FloatArray) -> float | None:
    return float(values.mean()) if values.size else None


def bandit_figures(tally: PolicyTally) -> dict[str, Any]:
    """Online regret of one bandit policy: per decision, the expected reward of the best arm
    minus that of the chosen arm (pseudo-regret, notes §2.1 Eq. 2), exact from the simulator."""
    s = {name: np.asarray(column, dtype=float) for name, column in tally.series.items()}
    n = s["t"].size
    regret = s["best"] - s["chosen"]
    edge = max(1, int(EDGE_SHARE * n))
    oracle = _mean(s["best"])
    mean_reward = _mean(s["chosen"])
    return {
        "decisions": n,
        "mean_reward": mean_reward,
        "observed_reward": _mean(s["reward"]),
        "policy_expected_reward": _mean(s["expected"]),
        "oracle_reward": oracle,
        "uniform_reward": _mean(s["uniform"]),
        "reward_rate": mean_reward / oracle if mean_reward is not None and oracle else None,
        "cumulative_regret": float(regret.sum()),
        "regret_per_decision": _mean(regret),
        "regret_per_decision_first": _mean(regret[:edge]),
        "regret_per_decision_last": _mean(regret[-edge:]),
        "mean_reward_last": _mean(s["chosen"][-edge:]),
    }


def learned_q(stats: dict[str, Any], n_states: int, arms: Sequence[str]) -> FloatArray:
    """The Q-table of a qlearning policy's ``/stats`` (states never learned in stay 0)."""
    Q = np.zeros((n_states, len(arms)))
    for state, entry in (stats.get("states") or {}).items():
        Q[int(state)] = [entry["q"][arm] for arm in arms]
    return Q


def q_policy_values(Q: FloatArray, exploration: float) -> tuple[float, float]:
    """The exact returns of the greedy policy of ``Q`` (ties split evenly, as the service
    splits them) and of the epsilon-greedy behaviour policy the service decides with."""
    model = LandingPageMDP().model()
    best = Q.max(axis=1, keepdims=True) == Q
    greedy = best / best.sum(axis=1, keepdims=True)
    behaviour = (1.0 - exploration) * greedy + exploration / Q.shape[1]
    values = [
        model.expected_return(dp.policy_evaluation(model.P, model.R, pi, 1.0))
        for pi in (greedy, behaviour)
    ]
    return values[0], values[1]


def session_figures(
    tally: PolicyTally, stats: dict[str, Any] | None, exploration: float
) -> dict[str, Any]:
    """Returns of the sessions against the MDP's exact optimum: the sessions not marked at
    arrival to be abandoned (an unbiased sample of the behaviour policy), their regret by the
    performance-difference lemma, and the exact value of the server's learned Q-table."""
    s = {name: np.asarray(column, dtype=float) for name, column in tally.series.items()}
    sampled = (s["sample"] > 0) & (s["done"] > 0)
    returns, regret = s["return"][sampled], s["regret"][sampled]
    third = max(1, returns.size // 3)
    figures: dict[str, Any] = {
        "sessions": int(s["t"].size),
        "sampled_sessions": int(returns.size),
        "mean_return": _mean(returns),
        "mean_return_first_third": _mean(returns[:third]),
        "mean_return_last_third": _mean(returns[-third:]),
        "regret_per_session": _mean(regret),
        "mean_steps": _mean(s["steps"][sampled]),
        **{f"{key}_return": value for key, value in session_references().items()},
        "greedy_value": None,
        "behaviour_value": None,
    }
    if stats is not None:
        env = LandingPageMDP()
        Q = learned_q(stats, env.n_states, env.action_names)
        figures["greedy_value"], figures["behaviour_value"] = q_policy_values(Q, exploration)
    return figures
