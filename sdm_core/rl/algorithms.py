"""RL algorithms by name, resolved lazily: naming one imports nothing; using one imports its
module (torch for the neural ones, from ``sdm[deep]``). Every module has a ``Config`` dataclass
and ``train(env, config, steps, seed, progress)``; :func:`make_config` builds a config from
``key=value`` strings, checking names and values.

>>> sorted(ALGORITHMS)
['a2c', 'ddpg', 'dqn', 'npg', 'ppo', 'reinforce', 'sac', 'td3', 'trpo']
>>> parse_value("hidden_sizes", tuple[int, ...], "64,64")
(64, 64)
"""

from __future__ import annotations

import dataclasses
import importlib
import types
import typing
from typing import Any

#: Algorithm name -> the module that implements it (notes section in its docstring).
ALGORITHMS: dict[str, str] = {
    "reinforce": "sdm_core.deep.reinforce",
    "a2c": "sdm_core.deep.a2c",
    "npg": "sdm_core.deep.npg",
    "trpo": "sdm_core.deep.trpo",
    "ppo": "sdm_core.deep.ppo",
    "dqn": "sdm_core.deep.dqn",
    "ddpg": "sdm_core.deep.ddpg",
    "td3": "sdm_core.deep.td3",
    "sac": "sdm_core.deep.sac",
}


def load(name: str) -> types.ModuleType:
    """The module of algorithm ``name``; ValueError for an unknown name, ImportError naming the
    extra to install when torch is missing."""
    if name not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {name!r}; choose one of {', '.join(ALGORITHMS)}")
    try:
        return importlib.import_module(ALGORITHMS[name])
    except ModuleNotFoundError as error:
        if error.name == "torch":
            raise ImportError(
                f"{name} needs torch: pip install 'sdm[deep]' (torch==2.13.0)"
            ) from None
        raise


TRUE, FALSE = ("true", "1", "yes", "on"), ("false", "0", "no", "off")


def parse_value(name: str, kind: Any, text: str) -> Any:
    """``text`` as a value of the annotation ``kind`` (bool, int, float, str, tuples of ints,
    ``X | None``); ValueError naming the parameter otherwise."""
    args = typing.get_args(kind)
    if type(None) in args:
        if text.lower() == "none":
            return None
        (kind,) = [a for a in args if a is not type(None)]
    try:
        if kind is bool:
            if text.lower() not in TRUE + FALSE:
                raise ValueError(text)
            return text.lower() in TRUE
        if kind is int:
            return int(text)
        if kind is float:
            return float(text)
        if kind is str:
            return text
        if typing.get_origin(kind) is tuple:
            return tuple(int(part) for part in text.replace("x", ",").split(",") if part)
    except ValueError:
        raise ValueError(f"bad value for {name}: {text!r} is not {_describe(kind)}") from None
    raise ValueError(f"parameter {name} of type {kind} cannot be set from text")


def _describe(kind: Any) -> str:
    if typing.get_origin(kind) is tuple:
        return "a list of layer sizes like 64,64"
    names = {bool: "a boolean (true/false)", int: "an integer", float: "a number"}
    return names.get(kind, str(kind))


def make_config(name: str, params: dict[str, str]) -> Any:
    """Algorithm ``name``'s ``Config`` with ``params`` (text values) over its defaults."""
    config_class = load(name).Config
    hints = typing.get_type_hints(config_class)
    known = [f.name for f in dataclasses.fields(config_class)]
    unknown = sorted(set(params) - set(known))
    if unknown:
        raise ValueError(
            f"unknown parameter(s) {', '.join(unknown)} for {name}; expected one of "
            f"{', '.join(known)}"
        )
    values = {key: parse_value(key, hints[key], text) for key, text in params.items()}
    return config_class(**values)
