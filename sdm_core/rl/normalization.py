"""Running statistics for two code-level optimizations of notes §4.7.1 (Engstrom et al. 2020, §3):
observation normalization with clipping, and reward scaling.

- :class:`ObsNormalizer`: ``clip((obs - mean) / sqrt(var + eps), -clip, clip)`` with the mean and
  variance of every observation seen so far. It is part of the policy: a saved policy carries
  its statistics, so serving it normalizes as training did.
- :class:`RewardScaler`: rewards divided by the standard deviation of a running discounted
  return ``R_t = gamma R_{t-1} + r_t`` (reset when an episode ends), then clipped: the scale of
  the value targets stays near 1 whatever the reward's units, without shifting the rewards (a
  shift would change which policy is optimal in episodic tasks).

Example:
    >>> import numpy as np
    >>> stats = RunningMeanStd(shape=(1,))
    >>> stats.update(np.array([[1.0], [3.0]]))
    >>> stats.mean.tolist(), stats.var.tolist()
    ([2.0], [1.0])
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sdm_core.learner import BoolArray, FloatArray
from sdm_core.rl.spaces import Float32Array


@dataclass
class RunningMeanStd:
    """Mean and (population) variance of all rows seen, merged batch by batch (Chan et al.)."""

    shape: tuple[int, ...]
    mean: FloatArray = field(init=False)
    var: FloatArray = field(init=False)
    count: float = 0.0

    def __post_init__(self) -> None:
        self.mean = np.zeros(self.shape)
        self.var = np.ones(self.shape)

    def update(self, rows: FloatArray | Float32Array) -> None:
        n = len(rows)
        if n == 0:
            return
        batch_mean, batch_var = rows.mean(axis=0), rows.var(axis=0)
        total = self.count + n
        delta = batch_mean - self.mean
        self.mean = self.mean + delta * n / total
        m2 = self.var * self.count + batch_var * n + delta**2 * self.count * n / total
        self.var = m2 / total
        self.count = total


@dataclass
class ObsNormalizer:
    """Observation normalization and clipping; ``enabled=False`` passes observations through."""

    size: int
    enabled: bool = True
    clip: float = 10.0
    epsilon: float = 1e-8
    stats: RunningMeanStd = field(init=False)

    def __post_init__(self) -> None:
        self.stats = RunningMeanStd(shape=(self.size,))

    def update(self, obs: Float32Array) -> None:
        if self.enabled:
            self.stats.update(obs)

    def __call__(self, obs: Float32Array) -> Float32Array:
        if not self.enabled:
            return obs
        scaled = (obs - self.stats.mean) / np.sqrt(self.stats.var + self.epsilon)
        normalized: Float32Array = np.clip(scaled, -self.clip, self.clip).astype(np.float32)
        return normalized

    def to_dict(self) -> dict[str, Any]:
        """The settings as JSON values; the statistics go to the weights file (see
        :meth:`arrays`)."""
        return {"enabled": self.enabled, "clip": self.clip, "epsilon": self.epsilon}

    def arrays(self) -> dict[str, FloatArray]:
        return {"obs_mean": self.stats.mean, "obs_var": self.stats.var}

    @classmethod
    def from_settings(cls, size: int, settings: dict[str, Any]) -> ObsNormalizer:
        """A normalizer with the settings of :meth:`to_dict` and fresh statistics."""
        return cls(
            size=size,
            enabled=bool(settings["enabled"]),
            clip=float(settings["clip"]),
            epsilon=float(settings["epsilon"]),
        )

    @classmethod
    def restore(cls, size: int, settings: dict[str, Any], arrays: Any) -> ObsNormalizer:
        """A normalizer with the settings of :meth:`to_dict` and the statistics of
        :meth:`arrays`."""
        normalizer = cls.from_settings(size, settings)
        if normalizer.enabled:
            if "obs_mean" not in arrays or "obs_var" not in arrays:
                raise ValueError("observations are normalized but obs_mean/obs_var are missing")
            normalizer.stats.mean = np.asarray(arrays["obs_mean"], dtype=np.float64)
            normalizer.stats.var = np.asarray(arrays["obs_var"], dtype=np.float64)
        return normalizer


@dataclass
class RewardScaler:
    """Reward scaling by the running discounted return's standard deviation, then clipping."""

    n_envs: int
    gamma: float
    enabled: bool = True
    clip: float = 10.0
    epsilon: float = 1e-8
    stats: RunningMeanStd = field(init=False)
    running_return: FloatArray = field(init=False)

    def __post_init__(self) -> None:
        self.stats = RunningMeanStd(shape=())
        self.running_return = np.zeros(self.n_envs)

    def __call__(self, rewards: FloatArray, dones: BoolArray) -> FloatArray:
        """Scaled rewards of one vector step; updates the statistics."""
        if not self.enabled:
            return rewards
        self.running_return = self.running_return * self.gamma + rewards
        self.stats.update(self.running_return)
        self.running_return[dones] = 0.0
        scaled: FloatArray = np.clip(
            rewards / np.sqrt(self.stats.var + self.epsilon), -self.clip, self.clip
        )
        return scaled
