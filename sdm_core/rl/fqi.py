"""Fitted Q iteration (notes §9.2.2, Algorithm 14; Ernst et al. 2005, Riedmiller 2005): Q-learning
as a sequence of regressions on one fixed batch of transitions ``D``, from any policy.

Each iteration computes the targets with the current ``Q`` and refits::

    y = r(s, a) + gamma (1 - terminated) max_a' Q(s', a')          (Algorithm 14, line 6)
    Q <- argmin_Q' 1/|D| sum_D || y - Q'(s, a) ||^2                 (line 7)

A time-limited step (``truncated``) is not terminal: its target bootstraps from the observation
the limit stopped in. Any regressor with ``fit(obs, actions, targets)`` and
``predict(obs) -> (n, K)`` serves: :class:`TabularRegressor` (the least-squares fit of a table is
the mean target of each ``(s, a)``, so FQI is then value iteration on the empirical model of
``D``), :class:`LinearRegressor` on features ``phi(s)`` (notes §9.2.2: ``Q(s, a) = sum_i w_i
phi_i(s, a)``, one weight vector per action), or the torch MLP of
:class:`sdm_core.deep.fqi.MLPRegressor`.

Example (a two-state chain: action 1 in state 0 pays 1 and ends; action 0 moves to state 1,
where anything pays 2 and ends):
    >>> from sdm_core.rl.batch import Transitions
    >>> D = Transitions(obs=[0, 0, 1, 1], actions=[0, 1, 0, 1], rewards=[0, 1, 2, 2],
    ...                 next_obs=[1, 0, 1, 1], terminated=[False, True, True, True],
    ...                 truncated=[False] * 4)
    >>> result = fitted_q_iteration(D, TabularRegressor(2, 2), gamma=0.9)
    >>> result.regressor.predict(np.array([0, 1])).round(3).tolist(), result.iterations
    ([[1.8, 1.0], [2.0, 2.0]], 3)
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Protocol

import numpy as np
from numpy.typing import NDArray

from sdm_core.learner import FloatArray, IntArray
from sdm_core.rl.batch import Transitions


class Regressor(Protocol):
    """What FQI fits: ``Q(s, .)`` for every action from observations."""

    n_actions: int

    def fit(self, obs: NDArray[Any], actions: IntArray, targets: FloatArray) -> None: ...

    def predict(self, obs: NDArray[Any]) -> FloatArray: ...


class TabularRegressor:
    """``Q[s, a]``, fitted as the mean target of each visited ``(s, a)`` (the least-squares
    solution); unvisited pairs keep 0, as the empirical model gives them no reward and no
    successor."""

    def __init__(self, n_states: int, n_actions: int) -> None:
        self.n_states, self.n_actions = n_states, n_actions
        self.Q = np.zeros((n_states, n_actions))

    def fit(self, obs: NDArray[Any], actions: IntArray, targets: FloatArray) -> None:
        cells = np.asarray(obs, dtype=np.int64).reshape(-1) * self.n_actions + actions
        size = self.n_states * self.n_actions
        counts = np.bincount(cells, minlength=size)
        sums = np.bincount(cells, weights=targets, minlength=size)
        Q = np.divide(sums, counts, out=np.zeros(size), where=counts > 0)
        self.Q = Q.reshape(self.n_states, self.n_actions)

    def predict(self, obs: NDArray[Any]) -> FloatArray:
        values: FloatArray = self.Q[np.asarray(obs, dtype=np.int64).reshape(-1)]
        return values


class LinearRegressor:
    """``Q(s, a) = w_a . phi(s)``: ridge regression of each action's targets on the features
    (``ridge`` keeps the normal equations solvable where features are collinear)."""

    def __init__(
        self,
        features: Callable[[NDArray[Any]], FloatArray],
        n_features: int,
        n_actions: int,
        ridge: float = 1e-6,
    ) -> None:
        self.features, self.n_actions, self.ridge = features, n_actions, ridge
        self.W = np.zeros((n_actions, n_features))

    def fit(self, obs: NDArray[Any], actions: IntArray, targets: FloatArray) -> None:
        phi = self.features(obs)
        eye = np.eye(phi.shape[1])
        for a in range(self.n_actions):
            rows = actions == a
            if rows.any():
                X = phi[rows]
                self.W[a] = np.linalg.solve(X.T @ X + self.ridge * eye, X.T @ targets[rows])

    def predict(self, obs: NDArray[Any]) -> FloatArray:
        values: FloatArray = self.features(obs) @ self.W.T
        return values


@dataclass
class FQIResult:
    """The fitted regressor (its ``predict`` is ``Q``), the sweeps run, and the last change of
    the targets (``max |y_k - y_{k-1}|``)."""

    regressor: Any
    iterations: int
    change: float

    def greedy(self, obs: NDArray[Any]) -> IntArray:
        """``argmax_a Q(s, a)`` (notes Algorithm 11), ties to the lowest action."""
        actions: IntArray = self.regressor.predict(obs).argmax(axis=1)
        return actions


def fitted_q_iteration(
    data: Transitions,
    regressor: Regressor,
    gamma: float,
    iterations: int = 1000,
    tolerance: float = 1e-12,
) -> FQIResult:
    """Fitted Q iteration on the fixed batch ``data`` (notes §9.2.2, Algorithm 14) until the
    targets change by at most ``tolerance`` or after ``iterations`` sweeps."""
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma must be in [0, 1], got {gamma}")
    actions = np.asarray(data.actions, dtype=np.int64)
    if actions.ndim != 1 or actions.min() < 0 or actions.max() >= regressor.n_actions:
        raise ValueError(f"FQI needs discrete actions in [0, {regressor.n_actions})")
    continues = ~data.terminated  # truncated steps bootstrap from where the limit stopped
    y_before = None
    change = np.inf
    for k in range(1, iterations + 1):
        bootstrap = regressor.predict(data.next_obs).max(axis=1) if k > 1 else 0.0
        y = data.rewards + gamma * np.where(continues, bootstrap, 0.0)  # line 6
        regressor.fit(data.obs, actions, y)  # line 7
        if y_before is not None:
            change = float(np.abs(y - y_before).max())
            if change <= tolerance:
                return FQIResult(regressor, k, change)
        y_before = y
    return FQIResult(regressor, iterations, change)
