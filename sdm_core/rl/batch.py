"""One format for experience: a batch of transitions, checked on construction, saved as npz.

A :class:`Transitions` holds ``n`` steps as plain arrays (the d3rlpy/imitation layout): what the
agent saw, did and got, what it saw next, and whether the episode ended there (``terminated``:
no value after it) or was cut by a time limit (``truncated``: the value of ``next_obs`` still
counts). A trajectory is a run of consecutive rows of one episode; :meth:`Transitions.episodes`
splits a batch into them. Files are ``.npz`` archives of those arrays read with
``allow_pickle=False``, so loading one can never run code.

Example:
    >>> import numpy as np
    >>> batch = Transitions(
    ...     obs=np.zeros((3, 2)), actions=np.array([0, 1, 1]), rewards=np.array([1.0, 0.0, 2.0]),
    ...     next_obs=np.ones((3, 2)), terminated=np.array([False, True, False]),
    ...     truncated=np.array([False, False, True]))
    >>> [len(episode) for episode in batch.episodes()]
    [2, 1]
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, fields
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from sdm_core.learner import BoolArray, FloatArray

#: The version written into every saved batch; a loader accepts this one and older.
FORMAT_VERSION = 1


@dataclass(frozen=True)
class Transitions:
    """``n`` steps of experience; every array has ``n`` rows.

    Parameters:
        obs: ``(n, *obs_shape)`` observations the actions were taken in.
        actions: ``(n,)`` discrete actions or ``(n, action_dim)`` continuous ones.
        rewards: ``(n,)`` rewards.
        next_obs: ``(n, *obs_shape)`` observations after each step (the final observation when
            the episode ended there).
        terminated: ``(n,)`` the episode ended in a terminal state.
        truncated: ``(n,)`` a time limit cut the episode. Both flags may be set (a terminal
            state reached on the limit's last step, as Gymnasium allows): terminal wins.
    """

    obs: NDArray[Any]
    actions: NDArray[Any]
    rewards: FloatArray
    next_obs: NDArray[Any]
    terminated: BoolArray
    truncated: BoolArray

    def __init__(
        self,
        obs: ArrayLike,
        actions: ArrayLike,
        rewards: ArrayLike,
        next_obs: ArrayLike,
        terminated: ArrayLike,
        truncated: ArrayLike,
    ) -> None:
        arrays = {
            "obs": np.asarray(obs),
            "actions": np.asarray(actions),
            "rewards": np.asarray(rewards, dtype=np.float64),
            "next_obs": np.asarray(next_obs),
            "terminated": np.asarray(terminated, dtype=bool),
            "truncated": np.asarray(truncated, dtype=bool),
        }
        n = len(arrays["rewards"]) if arrays["rewards"].ndim == 1 else -1
        for name, array in arrays.items():
            if array.ndim == 0 or len(array) != n:
                raise ValueError(
                    f"{name} must have one row per step ({n} rows, as rewards), got {array.shape}"
                )
        for name in ("rewards", "terminated", "truncated"):
            if arrays[name].ndim != 1:
                raise ValueError(f"{name} must have shape (n,), got {arrays[name].shape}")
        if arrays["actions"].ndim > 2:
            raise ValueError(
                f"actions must be (n,) or (n, action_dim), got {arrays['actions'].shape}"
            )
        if arrays["obs"].shape != arrays["next_obs"].shape:
            raise ValueError(
                f"obs and next_obs must have the same shape, got {arrays['obs'].shape} "
                f"and {arrays['next_obs'].shape}"
            )
        if not np.isfinite(arrays["rewards"]).all():
            raise ValueError("rewards must contain only finite numbers")
        for name, array in arrays.items():
            object.__setattr__(self, name, array)

    def __len__(self) -> int:
        return len(self.rewards)

    @property
    def dones(self) -> BoolArray:
        """Where an episode ends (terminal or truncated)."""
        done: BoolArray = self.terminated | self.truncated
        return done

    def episodes(self) -> Iterator[Transitions]:
        """The trajectories of the batch, in order: runs of rows ending at each done (the last
        run may be unfinished)."""
        start = 0
        for end in [*(np.flatnonzero(self.dones) + 1).tolist(), len(self)]:
            if end > start:
                yield self[start:end]
            start = end

    @classmethod
    def concatenate(cls, batches: list[Transitions]) -> Transitions:
        """The rows of ``batches`` one after the other (e.g. whole episodes into one batch)."""
        return cls(
            **{f.name: np.concatenate([getattr(b, f.name) for b in batches]) for f in fields(cls)}
        )

    def __getitem__(self, rows: slice) -> Transitions:
        return Transitions(**{f.name: getattr(self, f.name)[rows] for f in fields(self)})

    def save(self, path: str | Path) -> Path:
        """Write the arrays to an ``.npz`` file (no pickle) and return its path."""
        path = Path(path)
        with path.open("wb") as file:
            np.savez(
                file,
                format_version=np.array(FORMAT_VERSION),
                **{f.name: getattr(self, f.name) for f in fields(self)},
            )
        return path

    @classmethod
    def load(cls, path: str | Path) -> Transitions:
        """Read a batch written by :meth:`save` (or any npz with those six arrays)."""
        with np.load(path, allow_pickle=False) as archive:
            version = int(archive["format_version"]) if "format_version" in archive else 1
            if version > FORMAT_VERSION:
                raise ValueError(
                    f"{path} is batch format {version}; this sdm reads up to {FORMAT_VERSION}"
                )
            missing = [f.name for f in fields(cls) if f.name not in archive]
            if missing:
                raise ValueError(f"{path} lacks the array(s) {missing}")
            return cls(**{f.name: archive[f.name] for f in fields(cls)})
