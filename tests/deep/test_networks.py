"""The written-out heads agree with torch.distributions: log-probabilities, entropies and KL
divergences of the categorical and diagonal-Gaussian policies; orthogonal init is orthogonal."""

from __future__ import annotations

import math

import torch
from torch.distributions import Categorical, Normal, kl_divergence

from sdm_core.deep.common import clip_grad_norm
from sdm_core.deep.networks import Actor, linear_layers
from sdm_core.rl.spaces import ActionSpec, ObsEncoding

OBS = ObsEncoding("box", 3, (3,))


def test_categorical_head_matches_torch_distributions() -> None:
    torch.manual_seed(0)
    actor = Actor(OBS, ActionSpec("discrete", 4), [8], ortho_init=False)
    x = torch.randn(20, 3)
    out, old_out = actor(x), actor(x) + torch.randn(20, 4)
    actions = torch.randint(4, (20,))
    reference, old = Categorical(logits=out), Categorical(logits=old_out)
    expected_log_prob = reference.log_prob(actions)  # type: ignore[no-untyped-call]
    torch.testing.assert_close(actor.log_prob(out, actions), expected_log_prob)
    torch.testing.assert_close(actor.entropy(out), reference.entropy())  # type: ignore[no-untyped-call]
    torch.testing.assert_close(actor.kl(old_out, out), kl_divergence(old, reference))


def test_gaussian_head_matches_torch_distributions() -> None:
    torch.manual_seed(1)
    actor = Actor(OBS, ActionSpec("box", 2, (-1.0, -1.0), (1.0, 1.0)), [8], log_std_init=-0.5)
    x = torch.randn(20, 3)
    mean, old_mean = actor(x), actor(x) + 0.3 * torch.randn(20, 2)
    old_log_std = actor.log_std.detach() + torch.tensor([0.2, -0.1])
    actions = torch.randn(20, 2)
    reference = Normal(mean, actor.log_std.exp())
    old = Normal(old_mean, old_log_std.exp())
    expected_log_prob = reference.log_prob(actions).sum(1)  # type: ignore[no-untyped-call]
    expected_entropy = reference.entropy().sum(1)  # type: ignore[no-untyped-call]
    torch.testing.assert_close(actor.log_prob(mean, actions), expected_log_prob)
    torch.testing.assert_close(actor.entropy(mean), expected_entropy)
    torch.testing.assert_close(
        actor.kl(old_mean, mean, old_log_std), kl_divergence(old, reference).sum(1)
    )


def test_orthogonal_init_gives_orthogonal_weights_with_the_stated_gains() -> None:
    torch.manual_seed(2)
    actor = Actor(ObsEncoding("box", 64, (64,)), ActionSpec("discrete", 2), [64, 64])
    hidden, _, output = linear_layers(actor.net)
    W = hidden.weight.detach()
    torch.testing.assert_close(W @ W.T, 2.0 * torch.eye(64), atol=1e-4, rtol=0)  # gain sqrt 2
    assert math.isclose(float(output.weight.detach().norm(dim=1).max()), 0.01, rel_tol=1e-4)
    assert all(float(layer.bias.detach().abs().max()) == 0.0 for layer in linear_layers(actor.net))


def test_gradient_clipping_matches_torch_and_leaves_small_gradients_alone() -> None:
    torch.manual_seed(3)
    params = [torch.nn.Parameter(torch.randn(5, 3)), torch.nn.Parameter(torch.randn(3))]
    reference = [torch.nn.Parameter(p.detach().clone()) for p in params]
    for scale in (10.0, 0.01):  # above the bound, then below it
        for p, q in zip(params, reference, strict=True):
            p.grad = scale * torch.ones_like(p)
            q.grad = scale * torch.ones_like(q)
        clip_grad_norm(params, 0.5)
        torch.nn.utils.clip_grad_norm_(reference, 0.5)
        for p, q in zip(params, reference, strict=True):
            assert p.grad is not None and q.grad is not None
            torch.testing.assert_close(p.grad, q.grad)
