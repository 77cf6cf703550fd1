"""A trained MLP policy in NumPy: its forward pass, its file format, and the decision API.

A policy trained by :mod:`sdm_core.deep` is saved as a directory of two files, neither pickled:

- ``policy.json``: the format version, the algorithm and environment it was trained with, the
  observation encoding and action space (:mod:`sdm_core.rl.spaces`), the hidden layer sizes and
  activation, the observation-normalization settings and the hyperparameters;
- ``weights.npz``: the arrays ``actor.{i}.weight`` ``(out, in)`` and ``actor.{i}.bias`` of each
  linear layer ``i``, ``log_std`` for a Gaussian head, ``critic.{i}.*`` for the value network,
  and ``obs_mean`` / ``obs_var`` when observations are normalized.

The ``head`` (format version 2; version 1 files are ``softmax`` or ``gaussian`` by their action
space) says what the network's outputs are: ``softmax`` logits, ``greedy`` action values
(``argmax_a Q(s, a)``, DQN's policy, notes §9.2.3), a ``gaussian`` mean, or a ``squashed``
action ``tanh`` scaled to the bounds (DDPG and TD3, notes §9.2.4; SAC's mean and log-std,
§9.2.5).

:func:`load_policy` reads it without torch and returns a :class:`CategoricalMLPPolicy` for
discrete actions (a :class:`~sdm_core.learner.DiscretePolicy`: the service and offline
evaluation take it as they take a bandit), a :class:`GaussianMLPPolicy` or a
:class:`SquashedMLPPolicy` for continuous ones. All answer ``act(obs, rng, deterministic)``.
Readers accept every format version up to :data:`FORMAT_VERSION` and ignore keys they do not
know, so files load across versions.

The forward pass ``x -> act(x W_1^T + b_1) -> ... -> x W_L^T + b_L`` runs in float32 like
torch's, so it also acts during training rollouts on views of the torch parameters; the decision
API (``probabilities``, ``batch_probabilities``) runs it in float64, so a row's probabilities do
not depend on the batch it came in.
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, ClassVar, TypeVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sdm_core.learner import (
    BoolArray,
    DiscretePolicy,
    FloatArray,
    IntArray,
    batch_argmax_probabilities,
    batch_contexts,
    eligible_masks,
)
from sdm_core.rl.normalization import ObsNormalizer
from sdm_core.rl.spaces import ActionSpec, Float32Array, ObsEncoding, Observations

ArrayFloat = TypeVar("ArrayFloat", np.float32, np.float64)

FORMAT = "sdm-mlp-policy"
#: Version of the files :func:`save_policy` writes; 1 is the first, 2 adds the ``head``.
FORMAT_VERSION = 2
#: What a network's outputs are (see the module docstring), by action space.
DISCRETE_HEADS, CONTINUOUS_HEADS = ("softmax", "greedy"), ("gaussian", "squashed")
POLICY_FILE, WEIGHTS_FILE = "policy.json", "weights.npz"

ACTIVATIONS: dict[str, Callable[[Any], Any]] = {
    "tanh": np.tanh,
    "relu": lambda x: np.maximum(x, np.float32(0.0)),
}


@dataclass
class MLP:
    """A multilayer perceptron's forward pass: linear layers with ``activation`` between them."""

    weights: list[Float32Array]
    biases: list[Float32Array]
    activation: str = "tanh"

    def __post_init__(self) -> None:
        if self.activation not in ACTIVATIONS:
            raise ValueError(
                f"activation must be one of {sorted(ACTIVATIONS)}, got {self.activation!r}"
            )
        if len(self.weights) != len(self.biases) or not self.weights:
            raise ValueError("an MLP needs one bias per weight matrix and at least one layer")
        for i, (W, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            if W.ndim != 2 or b.shape != (W.shape[0],):
                raise ValueError(f"layer {i}: weight {W.shape} and bias {b.shape} do not match")
            if i and W.shape[1] != self.weights[i - 1].shape[0]:
                raise ValueError(f"layer {i} takes {W.shape[1]} inputs, the previous gives more")
        self._act = ACTIVATIONS[self.activation]

    @classmethod
    def zeros(cls, sizes: Sequence[int], activation: str = "tanh") -> MLP:
        """An MLP of layer sizes ``[inputs, *hidden, outputs]`` with zero weights."""
        pairs = list(itertools.pairwise(sizes))
        return cls(
            [np.zeros((o, i), dtype=np.float32) for i, o in pairs],
            [np.zeros(o, dtype=np.float32) for _, o in pairs],
            activation,
        )

    @property
    def sizes(self) -> list[int]:
        return [self.weights[0].shape[1], *(W.shape[0] for W in self.weights)]

    def __call__(self, x: NDArray[ArrayFloat]) -> NDArray[ArrayFloat]:
        """The outputs for rows ``x``, in ``x``'s precision (float32 or float64)."""
        last = len(self.weights) - 1
        for i, (W, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            x = x @ W.T + b
            if i < last:
                x = self._act(x)
        return x

    def arrays(self, prefix: str) -> dict[str, Float32Array]:
        """The layers as ``{prefix}.{i}.weight`` / ``.bias`` arrays."""
        out: dict[str, Float32Array] = {}
        for i, (W, b) in enumerate(zip(self.weights, self.biases, strict=True)):
            out[f"{prefix}.{i}.weight"], out[f"{prefix}.{i}.bias"] = W, b
        return out

    @classmethod
    def from_arrays(cls, arrays: Any, prefix: str, activation: str) -> MLP:
        n_layers = sum(
            1 for key in arrays if key.startswith(f"{prefix}.") and key.endswith(".weight")
        )
        return cls(
            [np.asarray(arrays[f"{prefix}.{i}.weight"], dtype=np.float32) for i in range(n_layers)],
            [np.asarray(arrays[f"{prefix}.{i}.bias"], dtype=np.float32) for i in range(n_layers)],
            activation,
        )


def softmax(logits: FloatArray) -> FloatArray:
    """Row-wise softmax of ``(n, K)`` logits in float64 (``-inf`` logits get probability 0)."""
    z = logits - logits.max(axis=1, keepdims=True)
    e = np.exp(z)
    p: FloatArray = e / e.sum(axis=1, keepdims=True)
    return p


@dataclass(kw_only=True)
class CategoricalMLPPolicy(DiscretePolicy):
    """``pi(a | s) = softmax(MLP(normalize(encode(s))))_a``, a discrete policy of the notes' §4.

    Parameters:
        n_arms: number of actions.
        observation: the :class:`~sdm_core.rl.spaces.ObsEncoding` as a dict.
        hidden_sizes: sizes of the hidden layers.
        activation: ``"tanh"`` or ``"relu"``.
        obs_normalization: the :class:`~sdm_core.rl.normalization.ObsNormalizer` settings.
        head: ``"softmax"`` (the outputs are logits) or ``"greedy"`` (they are action values
            ``Q(s, a)``; probability 1 on the argmax, split between exact ties).
        exploration: mixed with the uniform choice over eligible actions, as every policy
            (with a greedy head: epsilon-greedy, notes §9.2.1).

    The learned state is the actor's weights and the observation statistics.
    """

    algorithm: ClassVar[str] = "mlp_categorical"

    observation: dict[str, Any]
    hidden_sizes: list[int]
    activation: str = "tanh"
    obs_normalization: dict[str, Any] = field(
        default_factory=lambda: {"enabled": False, "clip": 10.0, "epsilon": 1e-8}
    )
    head: str = "softmax"

    encoding: ObsEncoding = field(init=False)
    actor: MLP = field(init=False)
    normalizer: ObsNormalizer = field(init=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.head not in DISCRETE_HEADS:
            raise ValueError(f"head must be one of {DISCRETE_HEADS}, got {self.head!r}")
        self.encoding = ObsEncoding.from_dict(self.observation)
        self.actor = MLP.zeros(
            [self.encoding.size, *self.hidden_sizes, self.n_arms], self.activation
        )
        self.normalizer = ObsNormalizer.from_settings(self.encoding.size, self.obs_normalization)

    # -- the decision API --------------------------------------------------------------------

    def check_context(self, context: ArrayLike | None) -> FloatArray | None:
        if context is None:
            raise ValueError("an MLP policy needs the observation")
        return np.asarray(context)

    def policy_probabilities(
        self, context: FloatArray | None, mask: BoolArray | None
    ) -> FloatArray:
        x = self.encoding.encode_one(np.asarray(context))
        p: FloatArray = self._probabilities(x, None if mask is None else mask[None, :])[0]
        return p

    def batch_probabilities(self, contexts: ArrayLike | None, eligible: ArrayLike) -> FloatArray:
        """:meth:`probabilities` of ``n`` observations in one forward pass."""
        masks = eligible_masks(eligible, self.n_arms)
        obs = batch_contexts(contexts, len(masks))
        if obs is None:
            raise ValueError("an MLP policy needs the observation of every event")
        return self.mix_exploration(self._probabilities(self.encoding.encode(obs), masks), masks)

    def _probabilities(self, x: Float32Array, masks: BoolArray | None) -> FloatArray:
        # In float64, so one row alone and the same row in a batch give the same numbers.
        logits: FloatArray = self.actor(self.normalizer(x).astype(np.float64))
        if self.head == "greedy":
            return batch_argmax_probabilities(logits, masks)
        if masks is not None:
            logits = np.where(masks, logits, -np.inf)
        return softmax(logits)

    def act(
        self, obs: Observations, rng: np.random.Generator, deterministic: bool = False
    ) -> IntArray:
        """Actions for a batch of raw observations: drawn, or the most likely."""
        return self.sample(self.normalizer(self.encoding.encode(obs)), rng, deterministic)

    def sample(
        self, x: Float32Array, rng: np.random.Generator, deterministic: bool = False
    ) -> IntArray:
        """Actions for network inputs ``x`` (already encoded and normalized), the training
        rollouts' hot path: ``argmax(logits + Gumbel noise)`` is a draw from the softmax in three
        array operations (Gumbel 1954; the Gumbel-max trick). A greedy head takes the argmax."""
        logits = self.actor(x)
        greedy = deterministic or self.head == "greedy"
        noisy = logits if greedy else logits + rng.gumbel(size=logits.shape)
        actions: IntArray = noisy.argmax(axis=1)
        return actions

    # -- state as JSON values ----------------------------------------------------------------

    def to_dict(self) -> dict[str, Any]:
        return {
            "algorithm": self.algorithm,
            "params": {
                "n_arms": self.n_arms,
                "exploration": self.exploration,
                "observation": self.observation,
                "hidden_sizes": list(self.hidden_sizes),
                "activation": self.activation,
                "obs_normalization": self.obs_normalization,
                "head": self.head,
            },
            "state": {
                **{key: value.tolist() for key, value in self.actor.arrays("actor").items()},
                **{key: value.tolist() for key, value in self.normalizer.arrays().items()},
            },
        }

    def load_state(self, state: dict[str, Any]) -> None:
        actor = MLP.from_arrays(state, "actor", self.activation)
        if actor.sizes != self.actor.sizes:
            raise ValueError(f"actor layer sizes {actor.sizes}, expected {self.actor.sizes}")
        self.actor = actor
        self.normalizer = ObsNormalizer.restore(self.encoding.size, self.obs_normalization, state)


@dataclass
class GaussianMLPPolicy:
    """``pi(a | s) = N(MLP(normalize(encode(s))), diag(exp(log_std))^2)`` for continuous actions."""

    encoding: ObsEncoding
    action_spec: ActionSpec
    actor: MLP
    log_std: Float32Array
    normalizer: ObsNormalizer

    def act(
        self, obs: Observations, rng: np.random.Generator, deterministic: bool = False
    ) -> FloatArray:
        """Actions for a batch of raw observations (unclipped; the env adapter clips)."""
        return self.sample(self.normalizer(self.encoding.encode(obs)), rng, deterministic)

    def sample(
        self, x: Float32Array, rng: np.random.Generator, deterministic: bool = False
    ) -> FloatArray:
        """Actions ``mean + std * noise`` for network inputs ``x``; the mean if deterministic."""
        mean = self.actor(x).astype(np.float64)
        if deterministic:
            return mean
        noise: FloatArray = rng.standard_normal(mean.shape)
        actions: FloatArray = mean + np.exp(self.log_std.astype(np.float64)) * noise
        return actions


@dataclass
class SquashedMLPPolicy:
    """A bounded continuous action ``low + (tanh(u) + 1) (high - low) / 2``.

    With ``d`` network outputs (DDPG, TD3, notes §9.2.4) ``u = MLP(x)``, a deterministic
    policy; with ``2 d`` (SAC, notes §9.2.5) the outputs are the mean and log-std of a Gaussian
    ``u`` (log-std clipped to ``[-20, 2]``), and the deterministic action is ``tanh`` of the mean.
    """

    encoding: ObsEncoding
    action_spec: ActionSpec
    actor: MLP
    normalizer: ObsNormalizer

    @property
    def stochastic(self) -> bool:
        return self.actor.sizes[-1] == 2 * self.action_spec.n

    def act(
        self, obs: Observations, rng: np.random.Generator, deterministic: bool = False
    ) -> FloatArray:
        """Actions in the environment's bounds for a batch of raw observations."""
        return self.sample(self.normalizer(self.encoding.encode(obs)), rng, deterministic)

    def sample(
        self, x: Float32Array, rng: np.random.Generator, deterministic: bool = False
    ) -> FloatArray:
        return self.scale(self.unit_action(x, rng, deterministic))

    def unit_action(
        self, x: Float32Array, rng: np.random.Generator, deterministic: bool = False
    ) -> FloatArray:
        """``tanh(u)`` in ``[-1, 1]^d``, the action space the learners work in."""
        out = self.actor(x).astype(np.float64)
        d = self.action_spec.n
        u = out[:, :d]
        if self.stochastic and not deterministic:
            log_std = np.clip(out[:, d:], -20.0, 2.0)
            u = u + np.exp(log_std) * rng.standard_normal(u.shape)
        squashed: FloatArray = np.tanh(u)
        return squashed

    def scale(self, unit: FloatArray) -> FloatArray:
        """``[-1, 1]^d`` to the action bounds."""
        low, high = np.asarray(self.action_spec.low), np.asarray(self.action_spec.high)
        scaled: FloatArray = low + (unit + 1.0) * (0.5 * (high - low))
        return scaled


MLPPolicy = CategoricalMLPPolicy | GaussianMLPPolicy | SquashedMLPPolicy


def save_policy(
    path: str | Path,
    *,
    algorithm: str,
    env: str,
    encoding: ObsEncoding,
    action_spec: ActionSpec,
    hidden_sizes: Sequence[int],
    activation: str,
    normalizer: ObsNormalizer,
    arrays: dict[str, NDArray[Any]],
    config: dict[str, Any],
    head: str | None = None,
) -> Path:
    """Write ``policy.json`` and ``weights.npz`` into the directory ``path``; return it.

    ``arrays`` holds the actor's (and critic's) layers as :meth:`MLP.arrays` names them, and
    ``log_std`` for a Gaussian head. ``head`` defaults to ``softmax`` or ``gaussian``.
    """
    head = head or default_head(action_spec)
    allowed = DISCRETE_HEADS if action_spec.discrete else CONTINUOUS_HEADS
    if head not in allowed:
        raise ValueError(f"head must be one of {allowed} for {action_spec.kind} actions")
    from sdm_core import __version__

    path = Path(path)
    path.mkdir(parents=True, exist_ok=True)
    description = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "sdm_version": __version__,
        "algorithm": algorithm,
        "env": env,
        "observation": encoding.to_dict(),
        "action": action_spec.to_dict(),
        "hidden_sizes": list(hidden_sizes),
        "activation": activation,
        "head": head,
        "obs_normalization": normalizer.to_dict(),
        "config": config,
    }
    (path / POLICY_FILE).write_text(json.dumps(description, indent=2) + "\n")
    with (path / WEIGHTS_FILE).open("wb") as file:
        contents: dict[str, Any] = {**arrays, **normalizer.arrays()}
        np.savez(file, **contents)
    return path


def default_head(action_spec: ActionSpec) -> str:
    """The head of a format-1 file (and of the policy-gradient actors)."""
    return "softmax" if action_spec.discrete else "gaussian"


def read_policy_files(path: str | Path) -> tuple[dict[str, Any], dict[str, NDArray[Any]]]:
    """The description and the arrays of a saved policy directory, checked for format."""
    path = Path(path)
    try:
        description = json.loads((path / POLICY_FILE).read_text())
    except FileNotFoundError:
        raise ValueError(f"{path} is not a saved policy: it has no {POLICY_FILE}") from None
    if description.get("format") != FORMAT:
        raise ValueError(f"{path / POLICY_FILE} is not an {FORMAT} file")
    if int(description["format_version"]) > FORMAT_VERSION:
        raise ValueError(
            f"{path} is format version {description['format_version']}; this sdm reads up to "
            f"{FORMAT_VERSION}: upgrade sdm"
        )
    with np.load(path / WEIGHTS_FILE, allow_pickle=False) as archive:
        arrays = {key: archive[key] for key in archive.files}
    return description, arrays


def load_policy(path: str | Path, exploration: float = 0.0) -> MLPPolicy:
    """The policy saved in directory ``path``, in NumPy (no torch needed).

    Example, on a policy ``sdm train`` saved::

        policy = load_policy("runs/ppo-cartpole/seed-0")
        action = policy.act(obs, np.random.default_rng(0), deterministic=True)
    """
    description, arrays = read_policy_files(path)
    encoding = ObsEncoding.from_dict(description["observation"])
    action_spec = ActionSpec.from_dict(description["action"])
    activation = str(description["activation"])
    head = str(description.get("head", default_head(action_spec)))
    if action_spec.discrete:
        policy = CategoricalMLPPolicy(
            n_arms=action_spec.n,
            exploration=exploration,
            observation=encoding.to_dict(),
            hidden_sizes=[int(h) for h in description["hidden_sizes"]],
            activation=activation,
            obs_normalization=description["obs_normalization"],
            head=head,
        )
        policy.load_state(arrays)
        return policy
    normalizer = ObsNormalizer.restore(encoding.size, description["obs_normalization"], arrays)
    if head == "squashed":
        return SquashedMLPPolicy(
            encoding=encoding,
            action_spec=action_spec,
            actor=MLP.from_arrays(arrays, "actor", activation),
            normalizer=normalizer,
        )
    return GaussianMLPPolicy(
        encoding=encoding,
        action_spec=action_spec,
        actor=MLP.from_arrays(arrays, "actor", activation),
        log_std=np.asarray(arrays["log_std"], dtype=np.float32),
        normalizer=normalizer,
    )
