"""What a network sees and does: observations as flat float vectors, actions as a discrete index
or a bounded vector, both described by plain JSON values so that a saved policy carries them.

- ``Discrete(n)`` observations (state ids, as the landing-page MDP's) become one-hot vectors of
  length ``n``; ``Box`` observations are flattened to ``float32``.
- a goal env's ``Dict`` observation (``observation``, ``achieved_goal``, ``desired_goal``, notes
  §11) becomes the three concatenated in that order (:attr:`ObsEncoding.goal_slices` says where
  the goals sit, for hindsight relabelling);
- ``Discrete(n)`` actions are indices (a categorical head); ``Box`` actions are vectors (a
  diagonal-Gaussian head), clipped to the bounds only when sent to the environment.

Example:
    >>> from gymnasium import spaces
    >>> encoding = ObsEncoding.of(spaces.Discrete(3))
    >>> encoding.encode(np.array([2, 0])).tolist()
    [[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]
    >>> ObsEncoding.from_dict(encoding.to_dict()) == encoding
    True
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from gymnasium import spaces
from numpy.typing import ArrayLike, NDArray

Float32Array = NDArray[np.float32]
#: Raw observations: arrays, or a goal env's dict of arrays.
Observations = ArrayLike | Mapping[str, ArrayLike]
#: The keys of a goal env's observation dict, in the order they are concatenated.
GOAL_KEYS = ("observation", "achieved_goal", "desired_goal")


@dataclass(frozen=True)
class ObsEncoding:
    """How raw observations become the network's ``(n, size)`` float32 input.

    ``kind`` is ``"one_hot"`` (``n_states`` ids), ``"box"`` (``shape``, flattened) or ``"goal"``
    (``shape`` is ``(observation size, goal size)``).
    """

    kind: str
    size: int
    shape: tuple[int, ...] = ()

    @classmethod
    def of(cls, space: spaces.Space[Any]) -> ObsEncoding:
        if isinstance(space, spaces.Discrete):
            return cls(kind="one_hot", size=int(space.n))
        if isinstance(space, spaces.Box):
            return cls(kind="box", size=int(np.prod(space.shape)), shape=tuple(space.shape))
        if isinstance(space, spaces.Dict) and set(space.spaces) == set(GOAL_KEYS):
            obs_size, goal_size = (int(np.prod(space[key].shape or ())) for key in GOAL_KEYS[:2])
            return cls(kind="goal", size=obs_size + 2 * goal_size, shape=(obs_size, goal_size))
        raise ValueError(
            "observations must be Discrete, Box or a goal env's Dict for these networks, got "
            f"{type(space).__name__}"
        )

    @property
    def goal_slices(self) -> tuple[slice, slice]:
        """Where ``achieved_goal`` and ``desired_goal`` sit in an encoded goal observation."""
        if self.kind != "goal":
            raise ValueError(f"a {self.kind!r} observation has no goals")
        obs_size, goal_size = self.shape
        return (
            slice(obs_size, obs_size + goal_size),
            slice(obs_size + goal_size, obs_size + 2 * goal_size),
        )

    def encode(self, obs: Observations, check: bool = True) -> Float32Array:
        """A batch of raw observations as ``(n, size)`` float32 rows; ``check=False`` skips the
        validation (observations straight from an environment, in the rollout's hot path)."""
        if self.kind == "goal":
            return self._encode_goal(obs, check)
        array = np.asarray(obs)
        if self.kind == "one_hot":
            ids = array.reshape(-1)
            if check and (
                not np.issubdtype(ids.dtype, np.integer)
                or (ids.size and (ids.min() < 0 or ids.max() >= self.size))
            ):
                raise ValueError(f"observations must be state ids in [0, {self.size})")
            encoded = np.zeros((len(ids), self.size), dtype=np.float32)
            encoded[np.arange(len(ids)), ids] = 1.0
            return encoded
        rows = np.array(array, dtype=np.float32).reshape(-1, self.size)  # a copy: vector envs
        # may hand out their own buffer, which their next step overwrites
        if check and rows.size and not np.isfinite(rows).all():
            raise ValueError("observations must contain only finite numbers")
        return rows

    def _encode_goal(self, obs: Any, check: bool) -> Float32Array:
        if not isinstance(obs, Mapping):  # already flat rows (e.g. from a replay buffer)
            return ObsEncoding("box", self.size, (self.size,)).encode(obs, check)
        obs_size, goal_size = self.shape
        parts = [
            np.asarray(obs[key], dtype=np.float32).reshape(-1, size)
            for key, size in zip(GOAL_KEYS, (obs_size, goal_size, goal_size), strict=True)
        ]
        rows = np.concatenate(parts, axis=1)
        if check and rows.size and not np.isfinite(rows).all():
            raise ValueError("observations must contain only finite numbers")
        return rows

    def encode_one(self, obs: Observations) -> Float32Array:
        """One raw observation as a ``(1, size)`` row, checking its shape."""
        if self.kind == "goal":
            return self.encode(obs)
        array = np.asarray(obs)
        expected = () if self.kind == "one_hot" else self.shape
        if array.shape != expected:
            raise ValueError(f"an observation must have shape {expected}, got {array.shape}")
        return self.encode(array)

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "size": self.size, "shape": list(self.shape)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ObsEncoding:
        return cls(kind=str(data["kind"]), size=int(data["size"]), shape=tuple(data["shape"]))


@dataclass(frozen=True)
class ActionSpec:
    """``"discrete"`` with ``n`` actions, or ``"box"`` with per-dimension ``low`` and ``high``."""

    kind: str
    n: int
    low: tuple[float, ...] = ()
    high: tuple[float, ...] = ()

    @classmethod
    def of(cls, space: spaces.Space[Any]) -> ActionSpec:
        if isinstance(space, spaces.Discrete):
            return cls(kind="discrete", n=int(space.n))
        if isinstance(space, spaces.Box) and len(space.shape) == 1:
            return cls(
                kind="box",
                n=int(space.shape[0]),
                low=tuple(float(x) for x in space.low),
                high=tuple(float(x) for x in space.high),
            )
        raise ValueError(f"actions must be Discrete or a 1-d Box for these policies, got {space!r}")

    @property
    def discrete(self) -> bool:
        return self.kind == "discrete"

    def to_env(self, actions: NDArray[Any]) -> NDArray[Any]:
        """Actions as the environment takes them: continuous ones clipped to the bounds."""
        if self.discrete:
            return actions
        clipped: NDArray[Any] = np.clip(actions, self.low, self.high)
        return clipped

    def to_dict(self) -> dict[str, Any]:
        return {"kind": self.kind, "n": self.n, "low": list(self.low), "high": list(self.high)}

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> ActionSpec:
        return cls(
            kind=str(data["kind"]),
            n=int(data["n"]),
            low=tuple(float(x) for x in data["low"]),
            high=tuple(float(x) for x in data["high"]),
        )
