"""Candidate policies for offline evaluation, and the probabilities they give each logged event.

A :class:`Candidate` is a policy an analyst considers deploying, in one of two kinds:

- **fixed**: a policy with learned state (the live policy's ``to_dict()``, or one trained
  elsewhere), evaluated as it is: ``pi(a | x)`` never changes while the log is read;
- **learning**: a configuration without state (``"linucb:alpha=0.5"``), evaluated as it would
  have done had it started empty at the beginning of the log and learned as it went.

The estimators that weight logged rewards (IPS, SNIPS, DM, DR) ask a *target* for ``pi(. | x_i)``
of every logged event, one chunk of the log at a time: :func:`fixed_target` for a fixed
candidate, :func:`progressive_target` for a learning one. Replay (:mod:`sdm_core.ope.replay`)
takes the :class:`Candidate` itself.

>>> candidate = parse_candidate("linucb:alpha=0.5,label=lin", arm_names=["a", "b"], context_dim=3)
>>> candidate.label, candidate.learning, candidate.policy.n_arms
('lin', True, 2)
"""

from __future__ import annotations

import copy
import dataclasses
import json
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sdm_core.learner import DiscretePolicy, Transition
from sdm_core.ope.logs import DONE, FloatArray, LoggedEvents
from sdm_core.policies import ALGORITHMS, make_policy
from sdm_core.specs import (
    coerce_param,  # the spec's own check of a value against a hyperparameter's type
    format_value,
    hyperparameters,
    parse_policy_spec,
)

#: ``pi(. | x_i)`` of every event of a chunk, shape ``(n, K)``.
Target = Callable[[LoggedEvents], FloatArray]
#: The keys of a candidate given as a mapping (or JSON object).
CANDIDATE_KEYS = ("algorithm", "params", "exploration", "label", "state")
#: Hyperparameters the log fixes (the number of arms, the context's length, the states).
_FROM_LOG = ("n_arms", "context_dim", "n_states")


@dataclass(frozen=True)
class Candidate:
    """A policy to evaluate offline.

    Attributes:
        label: its name in reports (distinct between the candidates of one evaluation).
        policy: the policy; every use takes a fresh copy (:meth:`fresh_policy`), so evaluating
            never changes it.
        learning: ``True`` for a configuration without learned state, which learns from the log
            as it is read; ``False`` for a fixed policy with learned state.
    """

    label: str
    policy: DiscretePolicy
    learning: bool

    def fresh_policy(self) -> DiscretePolicy:
        """An exact, independent copy of :attr:`policy` (learned state included)."""
        return copy.deepcopy(self.policy)


def parse_candidate(
    text_or_mapping: str | Mapping[str, Any],
    *,
    arm_names: Sequence[str],
    context_dim: int | None = None,
    n_states: int | None = None,
) -> Candidate:
    """A candidate from what a user writes, completed with what the log knows.

    Accepted forms:

    - a policy spec (:mod:`sdm_core.specs`), ``"linucb:alpha=0.5,label=lin"``: a
      learning candidate;
    - a mapping, or a JSON object as a string, ``{"algorithm": "linucb", "params": {...},
      "exploration": 0.1, "label": "...", "state": {...}}``: fixed if it has ``"state"`` (as in
      ``to_dict()["state"]``), learning otherwise; a policy's whole ``to_dict()`` is one;
    - the path of a ``.json`` file holding such an object (its label defaults to the file name).

    ``n_arms`` is ``len(arm_names)``; LinUCB's ``context_dim`` and Q-learning's ``n_states`` come
    from the log when the algorithm takes them. Values given by the candidate must agree with
    the log (Q-learning may know more states than the log visits). Raises ``ValueError`` saying
    what is wrong: an unknown algorithm, key or parameter, a bad value, a shape mismatch.

    >>> fixed = parse_candidate({"algorithm": "ucb", "state": {"n": [3, 1], "reward_sum": [2, 0]}},
    ...                         arm_names=["a", "b"])
    >>> fixed.label, fixed.learning, fixed.policy.probabilities().tolist()
    ('ucb (fixed)', False, [0.0, 1.0])
    """
    shape = _LogShape(tuple(arm_names), context_dim, n_states)
    if isinstance(text_or_mapping, Mapping):
        return _from_mapping(text_or_mapping, shape, default_label=None)
    text = text_or_mapping.strip()
    if text.startswith(("{", "[")):
        return _from_mapping(_json_object(text, "candidate"), shape, default_label=None)
    if text.endswith(".json"):
        path = Path(text)
        try:
            content = path.read_text(encoding="utf-8")
        except OSError as error:
            raise ValueError(f"cannot read candidate file {text!r}: {error.strerror}") from None
        return _from_mapping(_json_object(content, f"candidate file {text!r}"), shape, path.stem)
    spec = parse_policy_spec(text)
    try:
        policy = _build(spec.algorithm, dict(spec.params), shape)
    except ValueError as error:
        raise ValueError(f"candidate {spec.label!r}: {error}") from None
    return Candidate(spec.label, policy, learning=True)


@dataclass(frozen=True)
class _LogShape:
    arm_names: tuple[str, ...]
    context_dim: int | None
    n_states: int | None


def _json_object(text: str, what: str) -> Mapping[str, Any]:
    try:
        data = json.loads(text)
    except json.JSONDecodeError as error:
        raise ValueError(f"{what} is not valid JSON: {error}") from None
    if not isinstance(data, Mapping):
        raise ValueError(f"{what} must be a JSON object, got {type(data).__name__}")
    return data


def _from_mapping(
    data: Mapping[str, Any], shape: _LogShape, default_label: str | None
) -> Candidate:
    unknown = sorted(str(key) for key in data if key not in CANDIDATE_KEYS)
    if unknown:
        raise ValueError(f"candidate has unknown keys {unknown}; its keys: {list(CANDIDATE_KEYS)}")
    algorithm = data.get("algorithm")
    if not isinstance(algorithm, str) or algorithm not in ALGORITHMS:
        raise ValueError(f"unknown algorithm {algorithm!r}; choose one of {', '.join(ALGORITHMS)}")
    params = data.get("params", {})
    if not isinstance(params, Mapping):
        raise ValueError(f"candidate params must be an object, got {params!r}")
    params = dict(params)
    if "exploration" in data:
        if "exploration" in params and params["exploration"] != data["exploration"]:
            raise ValueError("exploration is given twice, in params and beside them, differently")
        params["exploration"] = data["exploration"]
    written = {key: value for key, value in params.items() if key not in _FROM_LOG}
    state = data.get("state")
    learning = state is None
    label = data.get("label") or default_label or _default_label(algorithm, written, learning)
    if not isinstance(label, str):
        raise ValueError(f"candidate label must be a string, got {label!r}")
    try:
        policy = _build(algorithm, params, shape)
        if state is not None:
            _load_state(policy, state)
    except ValueError as error:
        raise ValueError(f"candidate {label!r}: {error}") from None
    return Candidate(label, policy, learning)


def _default_label(algorithm: str, params: Mapping[str, Any], learning: bool) -> str:
    items = ",".join(f"{key}={format_value(value)}" for key, value in params.items())
    text = f"{algorithm}:{items}" if items else algorithm
    return text if learning else f"{text} (fixed)"


def _build(algorithm: str, params: dict[str, Any], shape: _LogShape) -> DiscretePolicy:
    """``make_policy`` with the values checked and completed from the log."""
    hints = hyperparameters(algorithm)
    for key, value in params.items():
        if key not in hints:
            names = ", ".join(name for name in hints if name not in _FROM_LOG)
            raise ValueError(f"{algorithm} has no parameter {key!r}; its parameters: {names}")
        params[key] = coerce_param(key, value, hints[key])
    n_arms = len(shape.arm_names)
    if params.setdefault("n_arms", n_arms) != n_arms:
        raise ValueError(
            f"it has {params['n_arms']} arms but the log has {n_arms}: {list(shape.arm_names)}"
        )
    if "context_dim" in hints:
        if shape.context_dim is None:
            raise ValueError(f"{algorithm} needs a context, but the log's events have none")
        if params.setdefault("context_dim", shape.context_dim) != shape.context_dim:
            raise ValueError(
                f"its context_dim is {params['context_dim']} but the log's contexts have "
                f"{shape.context_dim} coordinates"
            )
    if "n_states" in hints:
        if "n_states" not in params:
            if shape.n_states is None:
                raise ValueError(f"{algorithm} needs n_states, and the log does not give them")
            params["n_states"] = shape.n_states
        elif shape.n_states is not None and params["n_states"] < shape.n_states:
            raise ValueError(
                f"it knows {params['n_states']} states but the log visits {shape.n_states}"
            )
    return make_policy(algorithm, **params)


def _load_state(policy: DiscretePolicy, state: object) -> None:
    if not isinstance(state, Mapping):
        raise ValueError(f"state must be an object, as in to_dict()['state'], got {state!r}")
    expected = set(policy.to_dict()["state"])
    missing, extra = sorted(expected - set(state)), sorted(set(state) - expected)
    if missing or extra:
        raise ValueError(
            f"the state of {policy.algorithm} has the fields {sorted(expected)}; "
            f"missing: {missing or 'none'}, unknown: {extra or 'none'}"
        )
    try:
        policy.load_state(dict(state))
    except (TypeError, ValueError) as error:  # a wrong shape or a value that is not a number
        raise ValueError(f"bad state: {error}") from None
    fields = (f.name for f in dataclasses.fields(policy) if not f.init)
    for name in fields:
        value = getattr(policy, name)
        if isinstance(value, np.ndarray) and not np.isfinite(value).all():
            raise ValueError(f"state field {name!r} must contain only finite numbers")


# -- targets -----------------------------------------------------------------------------------


def policy_inputs(policy: DiscretePolicy, chunk: LoggedEvents) -> NDArray[Any] | None:
    """What ``policy`` reads of each event of ``chunk``: the state ids ``(n,)`` for Q-learning,
    else the contexts (``(n, d)``, ``(n, K, d)`` or ``None``)."""
    if chunk.n_arms != policy.n_arms:
        raise ValueError(
            f"the log has {chunk.n_arms} arms {list(chunk.arm_names)}, the candidate "
            f"{policy.n_arms}"
        )
    if policy.observes == "state":
        if chunk.states is None:
            raise ValueError("a qlearning candidate reads each step's state: the log has none")
        return chunk.states
    return chunk.contexts


def fixed_target(policy: DiscretePolicy) -> Target:
    """``pi(. | x_i)`` of a fixed ``policy`` for every event of a chunk (its state only read).

    >>> from sdm_core.ope.logs import read_jsonl
    >>> import io, json
    >>> line = {"arm": "a", "propensity": 0.5, "probabilities": {"a": 0.5, "b": 0.5},
    ...         "reward": 1.0, "excluded_arms": ["b"]}
    >>> chunk = next(read_jsonl(io.StringIO(json.dumps(line))))
    >>> fixed_target(make_policy("ucb", n_arms=2))(chunk).tolist()
    [[1.0, 0.0]]
    """

    def target(chunk: LoggedEvents) -> FloatArray:
        return policy.batch_probabilities(policy_inputs(policy, chunk), chunk.eligible)

    return target


def progressive_target(policy: DiscretePolicy, block: int = 1000) -> Target:
    """``pi(. | x_i)`` of ``policy`` trained on every earlier logged event (progressive
    validation): what estimators weigh to evaluate "the candidate trained on this log as it
    went".

    Each chunk is read in blocks of ``block`` events: the block's probabilities come from the
    policy as it is, then the policy learns the block's logged ``(x, a, r)`` (Q-learning: the
    step ``(s, a, r, s')``, ending where the session ended). So event ``i``'s probabilities
    reflect every event before its block; ``block=1`` is exact progressive validation, larger
    blocks are faster. The policy learns from every logged event, whichever arm the logging
    policy chose (replay, by contrast, learns only from the events where the candidate agrees
    with the log).

    A copy of ``policy`` learns; ``policy`` itself is unchanged. The target holds the learned
    state, so call it exactly once per chunk, in log order, and build a new one for each pass
    over the log.
    """
    if block < 1:
        raise ValueError(f"block must be at least 1, got {block}")
    learner = copy.deepcopy(policy)

    def target(chunk: LoggedEvents) -> FloatArray:
        inputs = policy_inputs(learner, chunk)
        rows = np.empty((len(chunk), learner.n_arms))
        for start in range(0, len(chunk), block):
            stop = min(start + block, len(chunk))
            x = None if inputs is None else inputs[start:stop]
            rows[start:stop] = learner.batch_probabilities(x, chunk.eligible[start:stop])
            for i in range(start, stop):
                learn(learner, chunk, inputs, i)
        return rows

    return target


def learn(policy: DiscretePolicy, chunk: LoggedEvents, inputs: NDArray[Any] | None, i: int) -> None:
    """``policy`` learns logged event ``i`` of ``chunk`` (``inputs`` from :func:`policy_inputs`):
    a session step with the state it led to (or its end), a bandit round alone."""
    obs = None if inputs is None else inputs[i]
    arm, reward = int(chunk.arms[i]), float(chunk.rewards[i])
    if chunk.next_states is None:
        policy.learn(Transition(obs, arm, reward))
        return
    next_state = int(chunk.next_states[i])
    policy.learn(Transition(obs, arm, reward, next_state, terminated=next_state == DONE))
