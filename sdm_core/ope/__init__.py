"""Offline policy evaluation on logged decisions: :func:`evaluate_log` is the one call (what
``sdm evaluate`` and the service's evaluate endpoint run); :mod:`sdm_core.ope.logs` is the log
format. Importing a submodule stays light: the call is imported when first used."""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from sdm_core.ope.evaluate import Evaluation, evaluate_log

__all__ = ["Evaluation", "evaluate_log"]


def __getattr__(name: str) -> Any:
    if name in __all__:
        from sdm_core.ope import evaluate

        return getattr(evaluate, name)
    raise AttributeError(f"module 'sdm_core.ope' has no attribute {name!r}")
