"""Tabular Q-learning (notes §9.2.1, Algorithm 13, Eq. 42): the update by hand, convergence to
Q* of value iteration on a three-state chain, and on the landing-page MDP of notes §3 the
Table 1 contrast: Q-learning plans, a contextual bandit on the state stays myopic."""

from __future__ import annotations

import math

import numpy as np
import pytest

from sdm_core import dp
from sdm_core.envs import LandingPageMDP
from sdm_core.simulation.episodes import reference_values, simulate_episodes
from sdm_core.tabular import QLearning

# -- the update of Eq. 42 by hand -------------------------------------------------------------


def test_update_moves_q_toward_reward_plus_discounted_max_of_the_next_row() -> None:
    policy = QLearning(n_states=3, n_arms=2, gamma=0.9, alpha=0.5)
    policy.Q[1] = [1.0, 3.0]  # max is action 1's 3.0, not the played action's 1.0
    policy.Q[2] = [100.0, 100.0]  # another state: must not enter the target
    policy.update(0, 0, 2.0, next_state=1)
    assert policy.Q[0, 0] == pytest.approx(0.5 * (2.0 + 0.9 * 3.0))  # 2.35
    policy.update(0, 0, 2.0, next_state=1)  # constant step: 2.35 + 0.5 (4.7 - 2.35)
    assert policy.Q[0, 0] == pytest.approx(3.525)
    assert policy.Q[0, 1] == 0.0 and policy.Q[1].tolist() == [1.0, 3.0]  # one entry moves


def test_terminal_step_has_the_reward_alone_as_target() -> None:
    policy = QLearning(n_states=2, n_arms=2, gamma=1.0, alpha=0.5)
    policy.Q[:] = 10.0
    policy.update(0, 1, 4.0)  # next_state=None: a purchase, a visitor leaving, the last step
    assert policy.Q[0, 1] == pytest.approx(10.0 + 0.5 * (4.0 - 10.0))
    policy.update(0, 1, 4.0, next_state=1)  # the same step, bootstrapped: 7 + 0.5 (14 - 7)
    assert policy.Q[0, 1] == pytest.approx(10.5)


def test_alpha_decay_one_makes_q_the_running_mean_of_its_targets() -> None:
    policy = QLearning(n_states=1, n_arms=2, alpha=1.0, alpha_decay=1.0)
    rewards = [3.0, 5.0, 10.0, -2.0]
    for n, reward in enumerate(rewards, start=1):
        policy.update(0, 0, reward)
        assert policy.Q[0, 0] == pytest.approx(np.mean(rewards[:n]))
    assert policy.visits[0].tolist() == [4.0, 0.0]


def test_alpha_decay_sets_the_step_to_alpha_over_n_to_the_decay() -> None:
    policy = QLearning(n_states=1, n_arms=1, alpha=0.8, alpha_decay=0.5)
    policy.update(0, 0, 4.0)  # step 0.8 / 1
    policy.update(0, 0, 0.0)  # step 0.8 / sqrt(2)
    first = 0.8 * 4.0
    assert policy.Q[0, 0] == pytest.approx(first - 0.8 / math.sqrt(2.0) * first)


# -- convergence to Q* on a chain small enough to solve by hand -------------------------------

GO, STOP = 0, 1
GAMMA = 0.9


def chain_model() -> tuple[dp.FloatArray, dp.FloatArray]:
    """Three states in a row; ``stop`` ends the episode with a sure reward (1, 0.5, 1), ``go``
    moves on: 0 -> 1 surely, 1 -> 2 with probability 0.5 (else the episode ends), and in 2 it
    ends with reward 3 or 1, equally likely. By hand, with gamma = 0.9::

        Q*(2, go) = 2,   Q*(2, stop) = 1,    V*(2) = 2
        Q*(1, go) = 0.5 * 0.9 * 2 = 0.9,     Q*(1, stop) = 0.5,  V*(1) = 0.9
        Q*(0, go) = 0.9 * 0.9 = 0.81,        Q*(0, stop) = 1,    V*(0) = 1
    """
    P = np.zeros((3, 2, 3))
    P[0, GO, 1], P[1, GO, 2] = 1.0, 0.5
    R = np.array([[0.0, 1.0], [0.0, 0.5], [2.0, 1.0]])
    return P, R


Q_STAR = np.array([[0.81, 1.0], [0.9, 0.5], [2.0, 1.0]])


def chain_step(state: int, action: int, rng: np.random.Generator) -> tuple[float, int | None]:
    """A sampled reward and next state (``None``: the episode ended) of :func:`chain_model`."""
    if action == STOP:
        return (1.0, 0.5, 1.0)[state], None
    if state == 0:
        return 0.0, 1
    if state == 1:
        return 0.0, 2 if rng.random() < 0.5 else None
    return 3.0 if rng.random() < 0.5 else 1.0, None


def test_hand_computed_q_star_is_value_iterations() -> None:
    P, R = chain_model()
    solution = dp.value_iteration(P, R, GAMMA)
    np.testing.assert_allclose(dp.q_values(P, R, solution.V, GAMMA), Q_STAR, atol=1e-12)
    assert solution.actions.tolist() == [STOP, GO, GO]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_q_learning_converges_to_q_star_on_the_chain(seed: int) -> None:
    """10,000 episodes, each from a uniformly random state, under a uniform behaviour policy
    (Q-learning is off-policy), with running-mean steps (``alpha_t = 1/N``): every entry within
    0.1 of Q*. Each entry gets >= 1,600 targets; the noisiest, Q(2, go) with reward sd 1, about
    2,300, so its error has sd ~0.02 and 0.1 is 5 sd (the largest error over 40 seeds was 0.07).
    The closest greedy gap is 0.19 (state 0), so the greedy policy is the optimal one."""
    rng = np.random.default_rng(seed)
    policy = QLearning(
        n_states=3, n_arms=2, gamma=GAMMA, alpha=1.0, alpha_decay=1.0, exploration=1.0
    )
    for _ in range(10_000):
        state: int | None = int(rng.integers(3))
        while state is not None:
            action = policy.select(state, rng).arm
            reward, next_state = chain_step(state, action, rng)
            policy.update(state, action, reward, next_state)
            state = next_state
    np.testing.assert_allclose(policy.Q, Q_STAR, atol=0.1)
    assert policy.greedy_actions(np.arange(3), 3).tolist() == [STOP, GO, GO]


# -- the landing-page MDP: Q-learning plans, the contextual bandit stays myopic ----------------

ENV = LandingPageMDP()
REFERENCES = reference_values(ENV.model())


@pytest.mark.slow
def test_q_learning_greedy_policy_reaches_95_percent_of_the_optimum() -> None:
    """With the episodic defaults (gamma = 1, alpha_t = 1/N^0.8, epsilon = 0.2) and 40,000
    episodes, the exact return of each seed's greedy policy is >= 95% of the optimum (11.331).
    Over seeds 0..11 the lowest seen was 97.2%, so 95% leaves ~2 points for noise; it starts at
    16% (the all-zero table plays the first page everywhere). About 10 s on 2 cores."""
    run = simulate_episodes(ENV, "qlearning", episodes=40_000, seeds=range(3), n_checkpoints=4)
    assert run.setting == "SDM"
    assert np.all(run.greedy_value[:, 0] < 0.2 * REFERENCES.optimum)
    assert np.all(run.greedy_value[:, -1] >= 0.95 * REFERENCES.optimum)
    assert np.all(run.greedy_value[:, -1] <= REFERENCES.optimum + 1e-9)  # nothing beats DP


@pytest.mark.slow
@pytest.mark.parametrize(("spec", "margin"), [("qlearning:gamma=0", 0.1), ("linucb", 0.5)])
def test_contextual_bandit_on_the_state_learns_only_the_myopic_policy(
    spec: str, margin: float
) -> None:
    """A CB with the state as its context learns E[r | s, a] and so converges to argmax_a R[s, a],
    whose exact return is 7.771 (69% of the optimum): the offer page has the best immediate
    reward in every state, so it never learns to earn the click that doubles conversion (notes
    §3.1). After 20,000 episodes each seed's greedy return is within ``margin`` of 7.771 and more
    than 3 below the optimum 11.331. Margins, from 10-12 seeds while tuning: epsilon-greedy
    ``qlearning:gamma=0`` estimates every R[s, a] consistently and deviated by at most 0.05
    (rarely visited late states); LinUCB's bonus (alpha = 2.4 on a one-hot state) is small next
    to profits of 25-60, so after a few unlucky offers it may keep a browsing page in a rare
    state, which deviated by up to 0.24 (3 of 10 seeds). About 3 s and 8 s on 2 cores."""
    run = simulate_episodes(ENV, spec, episodes=20_000, seeds=range(3), n_checkpoints=4)
    assert run.setting == "CB"
    final = run.greedy_value[:, -1]
    np.testing.assert_allclose(final, REFERENCES.myopic, atol=margin)
    assert np.all(final <= REFERENCES.optimum - 3.0)
