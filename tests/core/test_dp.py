"""Dynamic programming (notes §9.1): policy and value iteration agree on the optimal values."""

from __future__ import annotations

from collections import deque

import numpy as np
import pytest

from sdm_core.dp import (
    finite_horizon_evaluation,
    finite_horizon_policy_iteration,
    finite_horizon_value_iteration,
    one_hot,
    policy_evaluation,
    policy_iteration,
    q_values,
    value_iteration,
)


def random_mdp(seed: int, n_states: int = 30, n_actions: int = 4) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    P = rng.random((n_states, n_actions, n_states)) ** 4  # skewed, so actions differ
    P /= P.sum(axis=2, keepdims=True)
    return P, rng.normal(size=(n_states, n_actions))


@pytest.mark.parametrize("seed", range(5))
def test_policy_and_value_iteration_agree_on_random_mdps(seed: int) -> None:
    P, R = random_mdp(seed)
    gamma = 0.95
    pi_solution, vi_solution = policy_iteration(P, R, gamma), value_iteration(P, R, gamma)
    np.testing.assert_allclose(pi_solution.V, vi_solution.V, rtol=0, atol=1e-8)
    Q = q_values(P, R, pi_solution.V, gamma)
    np.testing.assert_allclose(Q.max(axis=1), pi_solution.V, atol=1e-8)  # Bellman optimality
    np.testing.assert_array_equal(pi_solution.actions, vi_solution.actions)
    assert pi_solution.iterations < vi_solution.iterations  # notes §9.1.3: fewer, costlier sweeps


def test_policy_evaluation_is_the_linear_solution() -> None:
    P, R = random_mdp(7)
    gamma = 0.9
    pi = np.random.default_rng(8).dirichlet(np.ones(4), size=30)
    P_pi, R_pi = np.einsum("sa,sat->st", pi, P), np.einsum("sa,sa->s", pi, R)
    exact = np.linalg.solve(np.eye(30) - gamma * P_pi, R_pi)
    np.testing.assert_allclose(policy_evaluation(P, R, pi, gamma), exact, atol=1e-8)


def dag_shortest_path(seed: int, layers: int = 12, width: int = 4) -> tuple[np.ndarray, ...]:
    """The DAG of notes §9 (Figure 6): chains of states layer by layer, each edge costing 1,
    here with random shortcuts that skip a layer. Returns P, R and each state's successors."""
    rng = np.random.default_rng(seed)
    n = layers * width + 1  # the last state is the goal
    goal = n - 1
    successors: list[list[int]] = []
    for state in range(goal):
        layer = state // width
        if layer == layers - 1:
            options = [goal]
        else:
            options = list(range((layer + 1) * width, (layer + 2) * width))
            if layer + 2 < layers and rng.random() < 0.3:
                options.append(int(rng.integers((layer + 2) * width, (layer + 3) * width)))
            elif layer + 2 >= layers and rng.random() < 0.3:
                options.append(goal)
        successors.append(options)
    n_actions = max(len(s) for s in successors)
    P = np.zeros((n, n_actions, n))
    R = np.zeros((n, n_actions))
    for state, options in enumerate(successors):
        for action in range(n_actions):
            P[state, action, options[action % len(options)]] = 1.0  # missing actions repeat one
            R[state, action] = -1.0
    return P, R, successors  # type: ignore[return-value]


def bfs_distances(successors: list[list[int]], goal: int) -> np.ndarray:
    """Edges to the goal by breadth-first search on the reversed graph."""
    predecessors: dict[int, list[int]] = {goal: []}
    for state, options in enumerate(successors):
        for nxt in options:
            predecessors.setdefault(nxt, []).append(state)
    distance = np.full(goal + 1, np.inf)
    distance[goal] = 0
    queue = deque([goal])
    while queue:
        node = queue.popleft()
        for previous in predecessors.get(node, []):
            if distance[previous] == np.inf:
                distance[previous] = distance[node] + 1
                queue.append(previous)
    return distance


@pytest.mark.parametrize("seed", range(3))
def test_dag_shortest_path_of_section_9(seed: int) -> None:
    P, R, successors = dag_shortest_path(seed)
    goal = P.shape[0] - 1
    expected = -bfs_distances(list(successors), goal)  # V*(s) = -Dist(s)
    for solution in (value_iteration(P, R, gamma=1.0), policy_iteration(P, R, gamma=1.0)):
        np.testing.assert_allclose(solution.V, expected, atol=1e-8)
    assert value_iteration(P, R, gamma=1.0).iterations <= 12 + 1  # one sweep per layer


def test_finite_horizon_value_and_policy_iteration_agree() -> None:
    P, R = random_mdp(3, n_states=20)
    V, actions = finite_horizon_value_iteration(P, R, horizon=15, gamma=0.97)
    V_pi, actions_pi, _ = finite_horizon_policy_iteration(P, R, horizon=15, gamma=0.97)
    np.testing.assert_allclose(V, V_pi, atol=1e-8)
    np.testing.assert_array_equal(actions, actions_pi)
    evaluated = finite_horizon_evaluation(P, R, one_hot(actions, 4), gamma=0.97)
    np.testing.assert_allclose(evaluated, V, atol=1e-12)
    assert np.all(V[-1] == 0)


def test_long_horizons_approach_the_discounted_optimum() -> None:
    """|V_T - V*| <= gamma^T max|r| / (1 - gamma): the tail the horizon cuts off."""
    P, R = random_mdp(4)
    gamma, horizon = 0.9, 200
    V, _ = finite_horizon_value_iteration(P, R, horizon, gamma)
    bound = gamma**horizon * np.abs(R).max() / (1 - gamma)
    assert np.abs(V[0] - value_iteration(P, R, gamma).V).max() <= bound + 1e-9


def test_bad_mdps_are_rejected() -> None:
    P, R = random_mdp(0, n_states=3, n_actions=2)
    with pytest.raises(ValueError, match="shape"):
        value_iteration(P, R[:, :1], 0.9)
    with pytest.raises(ValueError, match="distribution"):
        value_iteration(P * 2, R, 0.9)
    with pytest.raises(ValueError, match="gamma"):
        value_iteration(P, R, 1.5)
    with pytest.raises(ValueError, match="horizon"):
        finite_horizon_value_iteration(P, R, 0)
