"""The natural gradient (notes §4.6.2) and TRPO (§4.6.3): the notes' own two-parameterization
example, conjugate gradient against a dense solve of the Fisher system, and every accepted TRPO
update inside the KL bound with a better surrogate, checked from the parameters themselves."""

from __future__ import annotations

import copy
import math

import numpy as np
import torch

from sdm_core.deep import trpo
from sdm_core.deep.common import fit_critic, start
from sdm_core.deep.natural import conjugate_gradient, fisher_vector_product, flat_grad, natural_step
from sdm_core.deep.networks import Actor
from sdm_core.deep.npg import Surrogate, policy_parameters
from sdm_core.rl.spaces import ActionSpec, ObsEncoding

EPSILON = 0.01


def outputs_under(parameterization: str, theta: torch.Tensor, X: torch.Tensor) -> torch.Tensor:
    """``f(x) = theta^T x`` written the two ways of notes §4.6.1: ``x_1`` repeated ten times
    (``theta in R^11``) or once (``theta in R^2``)."""
    if parameterization == "repeated":
        return theta[:10].sum() * X[:, 0] + theta[10] * X[:, 1]
    return theta[0] * X[:, 0] + theta[1] * X[:, 1]


def output_change(parameterization: str, natural: bool) -> torch.Tensor:
    """The change of ``f`` on a few inputs after one step from ``theta = 0`` that raises
    ``J = mean(w f(x))``, constrained to ``epsilon``: in parameter norm (§4.6.1) or in KL of the
    Gaussian policy ``N(f(x), 1)``, whose Fisher matrix is ``E[grad f grad f^T]`` (§4.6.2)."""
    X = torch.tensor([[0.5, 0.5], [1.0, -0.3], [-0.4, 0.8]], dtype=torch.float64)
    w = torch.tensor([1.0, 0.5, -0.2], dtype=torch.float64)
    theta = torch.zeros(
        11 if parameterization == "repeated" else 2, dtype=torch.float64, requires_grad=True
    )
    f_old = outputs_under(parameterization, theta, X).detach()
    g = flat_grad((w * outputs_under(parameterization, theta, X)).mean(), [theta])
    if natural:
        kl = 0.5 * (outputs_under(parameterization, theta, X) - f_old).pow(2).mean()
        step = natural_step(g, fisher_vector_product(kl, [theta], damping=0.0), EPSILON, 20)
        d = step.full_step
    else:
        d = math.sqrt(EPSILON / float(g @ g)) * g  # theta + sqrt(eps / |d*|^2) d*
    return outputs_under(parameterization, theta.detach() + d, X) - f_old


def test_natural_step_changes_the_output_alike_under_both_parameterizations() -> None:
    """Notes §4.6.1-§4.6.2: the plain step's output change depends on how theta is written
    (the repeated feature gets 10x the weight), the natural step's does not."""
    natural = [output_change(p, natural=True) for p in ("repeated", "once")]
    torch.testing.assert_close(natural[0], natural[1], atol=1e-9, rtol=0)
    plain = [output_change(p, natural=False) for p in ("repeated", "once")]
    assert (plain[0] - plain[1]).abs().max() > 0.05  # outputs of size ~0.1: a different step


def small_actor_and_kl() -> tuple[list[torch.nn.Parameter], torch.Tensor, torch.Tensor]:
    """A float64 categorical actor on 64 random CartPole-like states: its parameters, the mean
    KL from itself (zero, with the Fisher matrix as Hessian) and a surrogate gradient."""
    torch.manual_seed(0)
    actor = Actor(ObsEncoding("box", 4, (4,)), ActionSpec("discrete", 2), [8]).double()
    obs = torch.randn(64, 4, dtype=torch.float64)
    params = policy_parameters(actor)
    old_out = actor(obs).detach()
    out = actor(obs)
    g = flat_grad(actor.log_prob(out, torch.randint(2, (64,))).mean(), params, retain_graph=True)
    return params, actor.kl(old_out, out).mean(), g


def test_conjugate_gradient_matches_a_dense_solve_of_the_fisher_system() -> None:
    params, kl, g = small_actor_and_kl()
    fvp = fisher_vector_product(kl, params, damping=0.1)
    n = len(g)
    F = torch.stack([fvp(e) for e in torch.eye(n, dtype=torch.float64)])
    torch.testing.assert_close(F, F.T, atol=1e-10, rtol=0)  # a Hessian: symmetric
    dense = torch.linalg.solve(F, g)
    x = conjugate_gradient(fvp, g, iterations=n, tolerance=1e-30)
    assert (x - dense).abs().max() <= 1e-6
    assert (conjugate_gradient(fvp, g, iterations=2) - dense).abs().max() > 1e-3  # CG did work


def softmax(logits: torch.Tensor) -> torch.Tensor:
    return torch.exp(logits - torch.logsumexp(logits, dim=1, keepdim=True))


def test_every_accepted_trpo_update_satisfies_the_kl_bound_and_improves_the_surrogate() -> None:
    """Eight TRPO updates on CartPole rollouts. For each, from the actor before and after: the
    mean KL over the batch (computed here from the probabilities) is within ``max_kl``, and the
    importance-weighted surrogate is above its value at theta_old."""
    config = trpo.Config(n_envs=2, n_steps=256, max_kl=0.01, critic_epochs=5)
    run = start("CartPole-v1", config, seed=3)
    critic_optimizer = torch.optim.Adam(run.critic.parameters(), lr=1e-3)
    accepted = 0
    for _ in range(8):
        run.rollout.collect(run.buffer, run.actor_np, run.critic_np)
        b = run.buffer
        obs = torch.from_numpy(b.flat(b.obs))
        actions = torch.from_numpy(b.flat(b.actions))
        A = torch.from_numpy(b.flat(b.advantages(config.gamma, config.gae_lambda))).float()
        A = (A - A.mean()) / (A.std() + 1e-8)
        before = copy.deepcopy(run.actor)
        record = trpo.trust_region_step(Surrogate(run.actor, obs, actions, A), config)
        with torch.no_grad():
            p_old, p_new = softmax(before(obs)), softmax(run.actor(obs))
        kl = float((p_old * (p_old.log() - p_new.log())).sum(dim=1).mean())
        rows = torch.arange(len(actions))
        ratio = p_new[rows, actions] / p_old[rows, actions]
        gain = float((ratio * A).mean() - A.mean())
        if record.accepted:
            accepted += 1
            assert kl <= config.max_kl * (1 + 1e-4)
            assert gain > 0
            assert math.isclose(kl, record.kl, rel_tol=1e-3, abs_tol=1e-7)
        else:
            assert kl == 0.0  # theta_old kept
        returns = torch.from_numpy(b.flat(b.advantages(config.gamma, config.gae_lambda) + b.values))
        fit_critic(
            run.critic, critic_optimizer, obs, returns.float(), 5, 128, np.random.default_rng(0)
        )
    assert accepted >= 6  # the line search finds a step almost always
