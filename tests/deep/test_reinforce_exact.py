"""REINFORCE's estimators on the landing-page MDP (notes §3) with a tabular softmax policy, where
the true gradient is computable by dynamic programming: all three credit assignments of §4.3
are unbiased, and their variances order as §4.3 says (whole return > reward-to-go > reward-to-go
minus a baseline). The deep implementation's surrogate has exactly the analytic gradient.

Episodes are drawn from the MDP's exact model ``(P, R, initial)``, vectorized: each step pays
its expected reward ``R(s, a)`` (the expected profit of the page shown), which leaves ``J`` and
its gradient unchanged and makes every step rewarded, so that dropping past rewards (reward-to-go)
has something to drop."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from sdm_core.deep import reinforce
from sdm_core.deep.networks import Actor, linear_layers
from sdm_core.dp import policy_evaluation
from sdm_core.envs import LandingPageMDP
from sdm_core.rl.batch import Transitions
from sdm_core.rl.evaluation import exact_return
from sdm_core.rl.mlp_policy import MLP, CategoricalMLPPolicy
from sdm_core.rl.spaces import ActionSpec, ObsEncoding

ENV = LandingPageMDP()
MODEL = ENV.model()
S, A = ENV.n_states, ENV.n_actions
#: The policy's logits theta[s, a], rounded to float32 as the network holds them.
THETA = np.random.default_rng(42).normal(0.0, 0.7, size=(S, A)).astype(np.float32).astype(float)
N_EPISODES = 10_000


def softmax_rows(theta: np.ndarray) -> np.ndarray:
    e = np.exp(theta - theta.max(axis=1, keepdims=True))
    p: np.ndarray = e / e.sum(axis=1, keepdims=True)
    return p


PI = softmax_rows(THETA)
V = policy_evaluation(MODEL.P, MODEL.R, PI, gamma=1.0)


def exact_gradient() -> np.ndarray:
    """``dJ/dtheta[s, a] = d(s) pi(a|s) (Q(s, a) - V(s))`` with ``d(s)`` the expected number of
    visits to ``s`` (the policy gradient theorem for a tabular softmax, gamma = 1)."""
    Q = MODEL.R + MODEL.P @ V
    visits, mu = np.zeros(S), MODEL.initial.copy()
    for _ in range(ENV.horizon):
        visits += mu
        mu = np.einsum("s,sa,sat->t", mu, PI, MODEL.P)
    grad: np.ndarray = visits[:, None] * PI * (Q - V[:, None])
    return grad


def tabular_actor() -> CategoricalMLPPolicy:
    policy = CategoricalMLPPolicy(
        n_arms=A, observation={"kind": "one_hot", "size": S, "shape": []}, hidden_sizes=[]
    )
    policy.actor = MLP([THETA.T.astype(np.float32)], [np.zeros(A, dtype=np.float32)])
    return policy


def sample_episodes(n: int, rng: np.random.Generator) -> list[Transitions]:
    """``n`` episodes of ``PI`` on ``(P, R, initial)``; a row's missing mass ends the episode."""
    s = rng.choice(S, size=n, p=MODEL.initial)
    alive = np.ones(n, dtype=bool)
    steps: list[tuple[np.ndarray, ...]] = []
    for _ in range(ENV.horizon):
        a = (PI[s].cumsum(axis=1) < rng.random(n)[:, None]).sum(axis=1).clip(max=A - 1)
        P = MODEL.P[s, a]
        end = 1.0 - P.sum(axis=1)
        outcome = (np.hstack([P, end[:, None]]).cumsum(axis=1) < rng.random(n)[:, None]).sum(axis=1)
        done = outcome >= S
        steps.append((s, a, MODEL.R[s, a], np.where(done, s, outcome.clip(max=S - 1)), done, alive))
        alive = alive & ~done
        s = np.where(done, s, outcome.clip(max=S - 1))
    eye = np.eye(S)
    episodes = []
    for i in range(n):
        rows = [(st[0][i], st[1][i], st[2][i], st[3][i], st[4][i]) for st in steps if st[5][i]]
        s_, a_, r_, next_, done_ = (np.array(c) for c in zip(*rows, strict=True))
        episodes.append(Transitions(eye[s_], a_, r_, eye[next_], done_, np.zeros(len(r_), bool)))
    assert all(e.terminated[-1] for e in episodes)  # every episode ends by the horizon
    return episodes


@pytest.fixture(scope="module")
def episodes() -> list[Transitions]:
    return sample_episodes(N_EPISODES, np.random.default_rng(7))


@pytest.fixture(scope="module")
def gradients(episodes: list[Transitions]) -> dict[str, np.ndarray]:
    return {variant: per_episode_gradients(episodes, variant) for variant in reinforce.CREDITS}


def per_episode_gradients(episodes: list[Transitions], variant: str) -> np.ndarray:
    """One REINFORCE estimate ``sum_t grad log pi(a_t|s_t) w_t`` per episode, ``(N, S * A)``,
    with the analytic score ``e_s (e_a - pi(. | s))`` of a tabular softmax."""
    states = [e.obs.argmax(axis=1) for e in episodes]
    values = [V[s] for s in states]
    never_cut = [np.zeros(len(e)) for e in episodes]  # no time limit: every episode terminates
    w = reinforce.credit(episodes, variant, 1.0, values, never_cut)
    s = np.concatenate(states)
    a = np.concatenate([e.actions for e in episodes])
    which = np.repeat(np.arange(len(episodes)), [len(e) for e in episodes])
    weighted_score = w[:, None] * (np.eye(A)[a] - PI[s])
    row = which * S * A + s * A  # where (episode, s, action 0) sits in the flat (N, S * A)
    G = sum(
        np.bincount(row + k, weights=weighted_score[:, k], minlength=len(episodes) * S * A)
        for k in range(A)
    )
    return np.asarray(G).reshape(len(episodes), S * A)


def test_the_exact_gradient_matches_finite_differences_of_the_exact_return() -> None:
    grad = exact_gradient()
    for k in np.argsort(-np.abs(grad).reshape(-1))[:4]:  # the four steepest coordinates
        s, a = divmod(int(k), A)
        step = np.zeros_like(THETA)
        step[s, a] = 1e-5
        plus = exact_return(MODEL, softmax_rows(THETA + step))
        minus = exact_return(MODEL, softmax_rows(THETA - step))
        assert (plus - minus) / 2e-5 == pytest.approx(grad[s, a], abs=1e-6)


@pytest.mark.parametrize("variant", reinforce.CREDITS)
def test_each_credit_assignment_is_an_unbiased_estimate_of_the_gradient(
    gradients: dict[str, np.ndarray], variant: str
) -> None:
    """The estimate's mean lies within 3 standard errors of the exact gradient along the
    gradient's direction and on its five largest components (six checks at 99.7% each: a
    family-wise error below 2% for an unbiased estimator)."""
    G = gradients[variant]
    truth = exact_gradient().reshape(-1)
    directions = [truth / np.linalg.norm(truth)]
    directions += [np.eye(S * A)[k] for k in np.argsort(-np.abs(truth))[:5]]
    for u in directions:
        projected = G @ u
        standard_error = projected.std(ddof=1) / np.sqrt(len(G))
        assert abs(projected.mean() - truth @ u) <= 3 * standard_error


def test_variances_order_whole_return_then_reward_to_go_then_baseline(
    gradients: dict[str, np.ndarray],
) -> None:
    """Total variance (trace of the covariance) of one episode's estimate. Reward-to-go drops
    the rewards before each decision, the baseline subtracts V(s_t) from what is left (notes
    §4.3). Measured here: 135, 107 and 58 (ratios 1.26 and 1.86); the bounds 1.1 and 1.5 leave
    more than twice the few-percent sampling error of a variance over 10,000 episodes."""
    total = {v: G.var(axis=0, ddof=1).sum() for v, G in gradients.items()}
    assert total["whole_return"] > 1.1 * total["reward_to_go"]
    assert total["reward_to_go"] > 1.5 * total["baseline"]


def test_the_deep_surrogate_has_the_analytic_reinforce_gradient(
    episodes: list[Transitions],
) -> None:
    """A network without hidden layers on one-hot states is the tabular softmax: autograd on
    :func:`reinforce.surrogate` gives the mean of the analytic per-episode estimates."""
    batch = episodes[:200]
    actor = Actor(ObsEncoding("one_hot", S), ActionSpec("discrete", A), hidden_sizes=[])
    (layer,) = linear_layers(actor.net)
    with torch.no_grad():
        layer.weight.copy_(torch.from_numpy(THETA.T.astype(np.float32)))
        layer.bias.zero_()
    obs = torch.from_numpy(np.concatenate([e.obs for e in batch]).astype(np.float32))
    actions = torch.from_numpy(np.concatenate([e.actions for e in batch]))
    w = reinforce.credit(batch, "reward_to_go", 1.0)
    gain = reinforce.surrogate(actor, obs, actions, torch.from_numpy(w).float(), len(batch))
    (grad,) = torch.autograd.grad(gain, [layer.weight])
    autograd = grad.numpy().T.reshape(-1)
    analytic = per_episode_gradients(batch, "reward_to_go").mean(axis=0)
    np.testing.assert_allclose(autograd, analytic, atol=2e-4 * np.abs(analytic).max())
