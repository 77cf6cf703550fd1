"""Small torch networks for policy gradients: MLPs with orthogonal initialization, the actor with
a categorical or diagonal-Gaussian head, and the critic ``V_psi(s)`` (notes §4.3-§4.4).

The heads are written out (log-probability, entropy, KL) instead of going through
``torch.distributions``: the formulas are the notes', and the small batches of these methods
spend most of their time in per-call overhead. ``Actor.numpy()`` gives the NumPy policy of
:mod:`sdm_core.rl.mlp_policy` on views of the parameters, so rollouts act without torch calls
and always with the current weights.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch
from numpy.typing import NDArray
from torch import Tensor, nn

from sdm_core.rl.mlp_policy import MLP, CategoricalMLPPolicy, GaussianMLPPolicy, MLPPolicy
from sdm_core.rl.normalization import ObsNormalizer
from sdm_core.rl.spaces import ActionSpec, ObsEncoding

ACTIVATION_MODULES: dict[str, type[nn.Module]] = {"tanh": nn.Tanh, "relu": nn.ReLU}
LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)


def mlp(
    sizes: Sequence[int], activation: str, ortho_init: bool, output_gain: float
) -> nn.Sequential:
    """Linear layers of ``sizes`` with ``activation`` between them. With ``ortho_init``
    (notes §4.7.1): orthogonal weights, gain ``sqrt(2)`` in hidden layers and ``output_gain`` in
    the last, zero biases (as SB3 and Engstrom et al. 2020); otherwise torch's default."""
    layers: list[nn.Module] = []
    for i, (fan_in, fan_out) in enumerate(itertools.pairwise(sizes)):
        linear = nn.Linear(fan_in, fan_out)
        if ortho_init:
            last = i == len(sizes) - 2
            nn.init.orthogonal_(linear.weight, gain=output_gain if last else math.sqrt(2.0))
            nn.init.zeros_(linear.bias)
        layers.append(linear)
        if i < len(sizes) - 2:
            layers.append(ACTIVATION_MODULES[activation]())
    return nn.Sequential(*layers)


def linear_layers(net: nn.Sequential) -> list[nn.Linear]:
    return [layer for layer in net if isinstance(layer, nn.Linear)]


def numpy_mlp(net: nn.Sequential, activation: str) -> MLP:
    """The NumPy forward pass of ``net`` on views of its parameters (no copy)."""
    layers = linear_layers(net)
    return MLP(
        [layer.weight.detach().numpy() for layer in layers],
        [layer.bias.detach().numpy() for layer in layers],
        activation,
    )


class Actor(nn.Module):
    """``pi_theta(a | s)``: an MLP giving logits (discrete) or the mean (continuous, with a
    state-independent ``log_std`` parameter)."""

    def __init__(
        self,
        encoding: ObsEncoding,
        action_spec: ActionSpec,
        hidden_sizes: Sequence[int],
        activation: str = "tanh",
        ortho_init: bool = True,
        log_std_init: float = 0.0,
    ) -> None:
        super().__init__()
        self.encoding, self.action_spec = encoding, action_spec
        self.hidden_sizes, self.activation = list(hidden_sizes), activation
        self.net = mlp([encoding.size, *hidden_sizes, action_spec.n], activation, ortho_init, 0.01)
        self.discrete = action_spec.discrete
        self.log_std = nn.Parameter(
            torch.full((0 if self.discrete else action_spec.n,), float(log_std_init))
        )

    def forward(self, obs: Tensor) -> Tensor:
        """Logits ``(n, K)`` or means ``(n, d)``."""
        out: Tensor = self.net(obs)
        return out

    def log_prob(self, out: Tensor, actions: Tensor) -> Tensor:
        """``log pi(a | s)`` per row."""
        if self.discrete:
            return torch.log_softmax(out, dim=1).gather(1, actions.long()[:, None])[:, 0]
        z = (actions - out) * torch.exp(-self.log_std)
        return (-0.5 * z.pow(2) - self.log_std - LOG_SQRT_2PI).sum(dim=1)

    def entropy(self, out: Tensor) -> Tensor:
        """``H(pi(. | s)) = -sum_a pi log pi`` per row (notes §4.5)."""
        if self.discrete:
            log_p = torch.log_softmax(out, dim=1)
            return -(log_p.exp() * log_p).sum(dim=1)
        return (0.5 + LOG_SQRT_2PI + self.log_std).sum().expand(len(out))

    def kl(self, old_out: Tensor, out: Tensor, old_log_std: Tensor | None = None) -> Tensor:
        """``D_KL(pi_old(. | s) || pi(. | s))`` per row (``old_log_std``: the Gaussian's old
        log standard deviation)."""
        if self.discrete:
            old_log_p = torch.log_softmax(old_out, dim=1)
            return (old_log_p.exp() * (old_log_p - torch.log_softmax(out, dim=1))).sum(dim=1)
        assert old_log_std is not None, "a Gaussian KL needs the old log_std"
        var, old_var = torch.exp(2 * self.log_std), torch.exp(2 * old_log_std)
        terms = self.log_std - old_log_std + (old_var + (old_out - out).pow(2)) / (2 * var) - 0.5
        return terms.sum(dim=1)

    def numpy(self, normalizer: ObsNormalizer) -> MLPPolicy:
        """This actor as a NumPy policy on views of its parameters (see module docstring)."""
        network = numpy_mlp(self.net, self.activation)
        if self.discrete:
            policy = CategoricalMLPPolicy(
                n_arms=self.action_spec.n,
                observation=self.encoding.to_dict(),
                hidden_sizes=self.hidden_sizes,
                activation=self.activation,
                obs_normalization=normalizer.to_dict(),
            )
            policy.actor, policy.normalizer = network, normalizer
            return policy
        return GaussianMLPPolicy(
            encoding=self.encoding,
            action_spec=self.action_spec,
            actor=network,
            log_std=self.log_std.detach().numpy(),
            normalizer=normalizer,
        )


def critic(
    encoding: ObsEncoding, hidden_sizes: Sequence[int], activation: str, ortho_init: bool
) -> nn.Sequential:
    """``V_psi(s)``: an MLP with one output (gain 1 at the output, as SB3)."""
    return mlp([encoding.size, *hidden_sizes, 1], activation, ortho_init, 1.0)


def as_tensor(array: NDArray[Any]) -> Tensor:
    """A NumPy array as a tensor sharing its memory (float64 rows become float32)."""
    if array.dtype == np.float64:
        array = array.astype(np.float32)
    return torch.from_numpy(np.ascontiguousarray(array))


class Critics(nn.Module):
    """``n`` critics ``Q_phi_j(s, a)`` (twin critics for TD3 and SAC, notes §9.2.4-§9.2.5) as one
    ensemble of ReLU MLPs: each layer is one batched matrix product over the critics, so two
    critics cost about one call. Initialized as ``nn.Linear`` (uniform in ``+/- 1/sqrt(fan_in)``),
    independently per critic. ``forward(x, a)`` gives ``(n, batch)`` values."""

    def __init__(self, n: int, n_inputs: int, hidden_sizes: Sequence[int]) -> None:
        super().__init__()
        sizes = [n_inputs, *hidden_sizes, 1]
        self.n = n
        self.weights = nn.ParameterList()
        self.biases = nn.ParameterList()
        for fan_in, fan_out in itertools.pairwise(sizes):
            bound = 1.0 / math.sqrt(fan_in)
            self.weights.append(
                nn.Parameter(torch.empty(n, fan_in, fan_out).uniform_(-bound, bound))
            )
            self.biases.append(nn.Parameter(torch.empty(n, 1, fan_out).uniform_(-bound, bound)))

    def forward(self, obs: Tensor, actions: Tensor) -> Tensor:
        h = torch.cat([obs, actions], dim=1).expand(self.n, -1, -1)
        last = len(self.weights) - 1
        for i, (W, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            h = torch.baddbmm(b, h, W)
            if i < last:
                h = torch.relu(h)
        return h[..., 0]
