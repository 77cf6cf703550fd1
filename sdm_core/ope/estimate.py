"""What every offline estimator returns: the estimate, its intervals, and how far to trust it."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any


@dataclass(frozen=True)
class Estimate:
    """One estimator's estimate of a target policy's value (mean reward per decision, or mean
    return per session for sequential estimators).

    Attributes:
        estimator: its name (``ips``, ``snips``, ``dm``, ``dr``, ``replay``, ``pdis``, ...).
        value: the estimate.
        normal_ci: the 95% interval from the estimator's asymptotic normal distribution.
        bootstrap_ci: the 95% percentile bootstrap interval, ``None`` if not computed.
        n: the number of events (sessions, for sequential estimators) it used.
        effective_sample_size: ``(sum w)^2 / sum w^2`` of the importance weights (Kong 1992);
            ``n`` for estimators without weights.
        diagnostics: figures that show whether the log supports the estimate, e.g.
            ``matched`` events, ``min_propensity``, ``max_weight``, ``mean_weight``.
        warnings: plain sentences for a reader, e.g. when the target takes actions the logging
            policy never took (the estimate is then biased).
    """

    estimator: str
    value: float
    normal_ci: tuple[float, float]
    bootstrap_ci: tuple[float, float] | None
    n: int
    effective_sample_size: float
    diagnostics: dict[str, float] = field(default_factory=dict)
    warnings: tuple[str, ...] = ()

    def covers(self, truth: float, *, bootstrap: bool = False) -> bool:
        """Whether the interval contains ``truth``."""
        interval = self.bootstrap_ci if bootstrap else self.normal_ci
        if interval is None:
            raise ValueError(f"{self.estimator} has no bootstrap interval")
        return interval[0] <= truth <= interval[1]

    def to_dict(self) -> dict[str, Any]:
        """As plain JSON values (NaN and infinities as ``None``)."""
        safe: dict[str, Any] = json_safe(asdict(self))
        return safe


def json_safe(value: Any) -> Any:
    """``value`` with NaN and infinities as ``None`` (JSON has neither), tuples as lists."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {key: json_safe(item) for key, item in value.items()}
    if isinstance(value, list | tuple):
        return [json_safe(item) for item in value]
    return value
