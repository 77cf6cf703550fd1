"""Candidate policies for offline evaluation, and the probabilities they give each logged event.

A candidate is a policy an analyst considers deploying, in one of three kinds:

- :class:`Candidate` **fixed**: an sdm policy with learned state (the live policy's
  ``to_dict()``, a policy saved as a JSON file of its ``to_dict()``, or a
  :class:`~sdm_core.learner.DiscretePolicy` object), evaluated as it is: ``pi(a | x)`` never
  changes while the log is read;
- :class:`Candidate` **learning**: a configuration without state (``"linucb:alpha=0.5"``),
  evaluated as it would have done had it started empty at the beginning of the log and learned
  as it went;
- :class:`FixedDistribution`: another system's policy, given as its distribution over the arms
  for every logged event (:class:`~sdm_core.ope.cache.PerEvent`: an array from Python, a
  column of the log or a side file from the command line, a mapping by event id from the
  service).

Baselines are fixed candidates too: :func:`uniform_baseline` and :func:`arm_baseline`.

The estimators that weight logged rewards ask a *target* for ``pi(. | x_i)`` of every logged
event, one chunk of the log at a time, and replay asks which events the candidate matches:
:func:`start` gives a :class:`Run` that answers both, once per pass, for every kind.

>>> candidate = parse_candidate("linucb:alpha=0.5,label=lin", arm_names=["a", "b"], context_dim=3)
>>> candidate.label, candidate.learning, candidate.policy.n_arms
('lin', True, 2)
>>> candidate_from("column:their_policy", arm_names=["a", "b"]).label
'their_policy'
"""

from __future__ import annotations

import copy
import dataclasses
import json
import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, ClassVar

import numpy as np
from numpy.typing import NDArray

from sdm_core.learner import (
    BoolArray,
    DiscretePolicy,
    FloatArray,
    Transition,
    sample_indices,
    uniform,
)
from sdm_core.ope.cache import PerEvent
from sdm_core.ope.logs import DONE, LoggedEvents
from sdm_core.policies import ALGORITHMS, make_policy
from sdm_core.specs import (
    coerce_param,  # the spec's own check of a value against a hyperparameter's type
    format_value,
    hyperparameters,
    parse_policy_spec,
)

#: ``pi(. | x_i)`` of every event of a chunk, shape ``(n, K)``.
Target = Callable[[LoggedEvents], FloatArray]
#: The keys of a candidate policy given as a mapping (or JSON object).
CANDIDATE_KEYS = ("algorithm", "params", "exploration", "label", "state")
#: The keys of a fixed distribution given as a mapping (or JSON object).
DISTRIBUTION_KEYS = ("label", "probabilities")
#: Hyperparameters the log fixes: the number of arms, the context's length, the states, and
#: the horizon of algorithms that take one (the log's number of events).
_FROM_LOG = ("n_arms", "context_dim", "n_states", "horizon")


@dataclass(frozen=True)
class Candidate:
    """An sdm policy to evaluate offline.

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


@dataclass(frozen=True, init=False)
class FixedDistribution:
    """Another system's policy: its probability of every arm for every logged event.

    ``values``: a :class:`~sdm_core.ope.cache.PerEvent`, or what it is made of (an array
    ``(n, K)`` or ``(n, K, slots)`` in log order, a mapping by event id, a path of a side file).
    """

    label: str
    values: PerEvent

    def __init__(self, label: str, values: PerEvent | NDArray[Any] | Mapping[str, Any] | Path):
        object.__setattr__(self, "label", label)
        object.__setattr__(self, "values", PerEvent.of(values))

    learning: ClassVar[bool] = False

    @property
    def column(self) -> str:
        """The arm column of the log (or of its cache) that holds the distributions."""
        return self.values.column or f"target:{self.label}"


@dataclass(frozen=True)
class Baseline:
    """A simple fixed policy to compare against: uniform over the eligible arms, or always one
    arm (uniform over the eligible arms where it is not eligible)."""

    label: str
    arm: int | None

    learning: ClassVar[bool] = False

    def probabilities(self, chunk: LoggedEvents) -> FloatArray:
        return self.rows(chunk.eligible)

    def rows(self, eligible: BoolArray) -> FloatArray:
        """Its probabilities for events with these ``(n, K)`` eligible arms."""
        rows = uniform(eligible, eligible.shape[1])
        assert isinstance(rows, np.ndarray)
        if self.arm is None:
            return rows
        always = np.zeros_like(rows)
        always[:, self.arm] = 1.0
        return np.where(eligible[:, self.arm, None], always, rows)


AnyCandidate = Candidate | FixedDistribution | Baseline


def uniform_baseline() -> Baseline:
    return Baseline("uniform random", None)


def arm_baseline(arm: str, arm_names: Sequence[str]) -> Baseline:
    """Always ``arm`` (a ValueError naming the option if the log has no such arm)."""
    if arm not in arm_names:
        raise ValueError(f"baseline arm {arm!r} is not an arm of the log: {list(arm_names)}")
    return Baseline(f"always {arm}", list(arm_names).index(arm))


# -- parsing -----------------------------------------------------------------------------------


def parse_distribution(given: object) -> FixedDistribution | None:
    """``given`` as a :class:`FixedDistribution` if it is one of its forms: the object itself;
    ``"column:NAME"`` or ``"file:PATH"`` (optionally followed by ``,label=...``); a mapping
    ``{"label": ..., "probabilities": {event_id: {arm: p} | [p, ...]} | [[p, ...], ...]}``.
    ``None`` for any other candidate."""
    if isinstance(given, FixedDistribution):
        return given
    if isinstance(given, str) and given.strip().startswith(("column:", "file:")):
        text, _, label = given.strip().partition(",label=")
        kind, _, where = text.partition(":")
        if not where.strip():
            raise ValueError(f"candidate {given!r}: name the {kind} after '{kind}:'")
        if kind == "column":
            return FixedDistribution(label or where, PerEvent(column=where.strip()))
        path = Path(where.strip())
        if not path.is_file():
            raise ValueError(f"candidate {given!r}: no side file {str(path)!r}")
        return FixedDistribution(label or path.stem, PerEvent(file=path))
    if isinstance(given, Mapping) and "probabilities" in given:
        unknown = sorted(str(key) for key in given if key not in DISTRIBUTION_KEYS)
        if unknown:
            raise ValueError(
                f"a fixed distribution has unknown keys {unknown}; its keys: "
                f"{list(DISTRIBUTION_KEYS)}"
            )
        label = given.get("label", "fixed distribution")
        if not isinstance(label, str):
            raise ValueError(f"candidate label must be a string, got {label!r}")
        probabilities = given["probabilities"]
        if isinstance(probabilities, Mapping):
            return FixedDistribution(label, PerEvent(by_event=probabilities))
        return FixedDistribution(label, PerEvent(array=np.asarray(probabilities, dtype=float)))
    if isinstance(given, np.ndarray):
        return FixedDistribution("fixed distribution", given)
    return None


def candidate_from(
    given: str | Mapping[str, Any] | DiscretePolicy | AnyCandidate | NDArray[Any],
    *,
    arm_names: Sequence[str],
    context_dim: int | None = None,
    n_states: int | None = None,
    n_events: int | None = None,
) -> AnyCandidate:
    """Any candidate: a fixed distribution (:func:`parse_distribution`), a :class:`Candidate`,
    :class:`FixedDistribution` or :class:`Baseline` as it is, else a policy
    (:func:`parse_candidate`)."""
    if isinstance(given, Candidate | Baseline):
        return given
    distribution = parse_distribution(given)
    if distribution is not None:
        return distribution
    assert not isinstance(given, np.ndarray | FixedDistribution)
    return parse_candidate(
        given, arm_names=arm_names, context_dim=context_dim, n_states=n_states, n_events=n_events
    )


def parse_candidate(
    given: str | Mapping[str, Any] | DiscretePolicy,
    *,
    arm_names: Sequence[str],
    context_dim: int | None = None,
    n_states: int | None = None,
    n_events: int | None = None,
) -> Candidate:
    """A candidate policy from what a user writes, completed with what the log knows.

    Accepted forms:

    - a policy spec (:mod:`sdm_core.specs`), ``"linucb:alpha=0.5,label=lin"``: a learning
      candidate;
    - a mapping, or a JSON object as a string, ``{"algorithm": "linucb", "params": {...},
      "exploration": 0.1, "label": "...", "state": {...}}``: fixed if it has ``"state"`` (as in
      ``to_dict()["state"]``), learning otherwise; a policy's whole ``to_dict()`` is one;
    - the path of a ``.json`` file holding such an object, a saved trained policy (its label
      defaults to the file name);
    - a :class:`~sdm_core.learner.DiscretePolicy`: fixed, evaluated as it is.

    ``n_arms`` is ``len(arm_names)``; LinUCB's ``context_dim``, Q-learning's ``n_states`` and
    a horizon come from the log when the algorithm takes them. Values given by the candidate must
    agree with the log (Q-learning may know more states than the log visits). Raises
    ``ValueError`` saying what is wrong: an unknown algorithm, key or parameter, a bad value, a
    shape mismatch.

    >>> fixed = parse_candidate({"algorithm": "ucb", "state": {"n": [3, 1], "reward_sum": [2, 0]}},
    ...                         arm_names=["a", "b"])
    >>> fixed.label, fixed.learning, fixed.policy.probabilities().tolist()
    ('ucb (fixed)', False, [0.0, 1.0])
    """
    shape = _LogShape(tuple(arm_names), context_dim, n_states, n_events)
    if isinstance(given, DiscretePolicy):
        return _from_mapping(given.to_dict(), shape, default_label=None)
    if isinstance(given, Mapping):
        return _from_mapping(given, shape, default_label=None)
    text = given.strip()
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
    n_events: int | None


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
        raise ValueError(
            f"candidate has unknown keys {unknown}; its keys: {list(CANDIDATE_KEYS)} (or "
            f"{list(DISTRIBUTION_KEYS)} for a fixed distribution)"
        )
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
    if "horizon" in hints and params.get("horizon") is None and shape.n_events is not None:
        params["horizon"] = shape.n_events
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
    """What ``policy`` reads of each event of ``chunk``, by what it declares it observes: the
    state ids ``(n,)``, the contexts (``(n, d)`` or ``(n, K, d)``), or nothing."""
    if chunk.n_arms != policy.n_arms:
        raise ValueError(
            f"the log has {chunk.n_arms} arms {list(chunk.arm_names)}, the candidate "
            f"{policy.n_arms}"
        )
    if policy.observes == "state":
        if chunk.states is None:
            raise ValueError(
                f"a {policy.algorithm} candidate reads each step's state: the log has none"
            )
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


class Progressive:
    """``pi(. | x_i)`` of a policy trained on every earlier logged event (progressive
    validation): what estimators weigh to evaluate "the candidate trained on this log as it
    went".

    Each chunk is read in blocks of ``block`` events: the block's probabilities come from the
    policy as it is, then the policy learns the block's logged ``(x, a, r)`` (Q-learning: the
    step ``(s, a, r, s')``, ending where the session ended). So event ``i``'s probabilities
    reflect every event before its block; ``block=1`` is exact progressive validation, larger
    blocks are faster (:func:`learning_block` picks one for a log's length). The policy learns
    from every logged event, whichever arm the logging policy chose (replay, by contrast, learns
    only from the events where the candidate agrees with the log).

    A copy of the policy learns; the one given is unchanged. Call it exactly once per chunk, in
    log order, and make a new one for each pass over the log. :attr:`learned` counts the events
    learned; :attr:`changed` tells whether the probabilities ever differed from the untrained
    policy's (checked on the first event of every block).
    """

    def __init__(self, policy: DiscretePolicy, block: int = 1) -> None:
        if block < 1:
            raise ValueError(f"block must be at least 1, got {block}")
        self.learner = copy.deepcopy(policy)
        self.untrained = copy.deepcopy(policy)
        self.block = block
        self.learned = 0
        self.changed = False

    def __call__(self, chunk: LoggedEvents) -> FloatArray:
        learner = self.learner
        inputs = policy_inputs(learner, chunk)
        rows = np.empty((len(chunk), learner.n_arms))
        for start in range(0, len(chunk), self.block):
            stop = min(start + self.block, len(chunk))
            x = None if inputs is None else inputs[start:stop]
            rows[start:stop] = learner.batch_probabilities(x, chunk.eligible[start:stop])
            if not self.changed:
                first = self.untrained.batch_probabilities(
                    None if x is None else x[:1], chunk.eligible[start : start + 1]
                )
                self.changed = not np.allclose(first[0], rows[start], rtol=0.0, atol=1e-12)
            for i in range(start, stop):
                learn(learner, chunk, inputs, i)
        self.learned += len(chunk)
        return rows


def progressive_target(policy: DiscretePolicy, block: int = 1) -> Progressive:
    """The :class:`Progressive` target of ``policy``, learning in blocks of ``block`` events."""
    return Progressive(policy, block)


#: Learning candidates score at most this many blocks of a log (fewer for short logs).
LEARNING_BLOCKS = 1000


def learning_block(n_events: int) -> int:
    """The block of :class:`Progressive` for a log of ``n_events``: 1 (exact, every event
    scored after learning all the earlier ones) up to :data:`LEARNING_BLOCKS` events, then
    ``ceil(n_events / LEARNING_BLOCKS)``, so a candidate has learned from all but at most a
    thousandth of the log before any event is scored."""
    return max(1, math.ceil(n_events / LEARNING_BLOCKS))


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


def learning_matches(policy: DiscretePolicy, chunk: LoggedEvents, u: FloatArray) -> BoolArray:
    """Which events of ``chunk`` a learning candidate matches in replay (Li et al. 2011,
    Algorithm 1), drawing its arm for event ``i`` with ``u[i]``; it learns each matched event
    before the next decision."""
    inputs = policy_inputs(policy, chunk)
    n = len(chunk)
    hits = np.zeros(n, dtype=bool)
    # The policy changes only at a match, so it scores a window of events, replays them up to
    # the first match, learns it and goes on from the next event: the same decisions as one
    # event at a time, in fewer NumPy calls.
    window = 2 * policy.n_arms
    start = 0
    while start < n:
        stop = min(n, start + window)
        x = None if inputs is None else inputs[start:stop]
        p = policy.batch_probabilities(x, chunk.eligible[start:stop])
        agree = np.flatnonzero(sample_indices(p, u[start:stop]) == chunk.arms[start:stop])
        if agree.size:
            first = start + int(agree[0])
            hits[first] = True
            learn(policy, chunk, inputs, first)
            start = first + 1
        else:
            start = stop
    return hits


# -- one pass's view of a candidate ------------------------------------------------------------


@dataclass
class Learned:
    """How much of the log a learning candidate learned from, as a report says it.

    Attributes:
        events: events it learned from as it was scored for the weighting estimators (all of
            them, by progressive validation); ``None`` if those did not run.
        block: each event was scored having learned every event before its block of this many.
        changed: whether its probabilities ever differed from the untrained policy's.
        replay_events: matched events it learned from in replay (``None`` if replay did not run).
    """

    events: int | None
    block: int
    changed: bool | None
    replay_events: int | None

    def to_dict(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


class Run:
    """A candidate during one pass: its probabilities for every chunk, in order, and the events
    it matches in replay."""

    def __init__(self, candidate: AnyCandidate, *, block: int, weighted: bool, replay: bool):
        self.candidate = candidate
        self.progressive: Progressive | None = None
        self.replayer: DiscretePolicy | None = None
        self.fixed: Target | None = None
        self.replay_events = 0
        self.block = block
        if isinstance(candidate, Candidate) and candidate.learning:
            if weighted:
                self.progressive = Progressive(candidate.policy, block)
            if replay:
                self.replayer = candidate.fresh_policy()
        elif isinstance(candidate, Candidate):
            self.fixed = fixed_target(candidate.fresh_policy())

    @property
    def label(self) -> str:
        return self.candidate.label

    @property
    def learning(self) -> bool:
        return self.candidate.learning

    def probabilities(self, chunk: LoggedEvents) -> FloatArray | None:
        """``pi(. | x_i)`` for the chunk (``None`` when no estimator needs them)."""
        candidate = self.candidate
        if isinstance(candidate, Baseline):
            return candidate.probabilities(chunk)
        if isinstance(candidate, FixedDistribution):
            try:
                return chunk.arm_columns[candidate.column]
            except KeyError:
                raise ValueError(
                    f"candidate {candidate.label!r}: the log has no arm column {candidate.column!r}"
                ) from None
        if self.progressive is not None:
            return self.progressive(chunk)
        if self.fixed is not None:
            return self.fixed(chunk)
        return None

    def matches(self, chunk: LoggedEvents, pi: FloatArray | None, u: FloatArray) -> BoolArray:
        """Which events of the chunk replay keeps: the candidate's draw with ``u[i]`` is the
        logged arm (a learning candidate learns each one kept)."""
        if self.replayer is not None:
            hits = learning_matches(self.replayer, chunk, u)
            self.replay_events += int(hits.sum())
            return hits
        assert pi is not None
        matched: BoolArray = sample_indices(pi, u) == chunk.arms
        return matched

    def learned(self) -> Learned | None:
        if not self.learning:
            return None
        progressive = self.progressive
        return Learned(
            events=None if progressive is None else progressive.learned,
            block=self.block,
            changed=None if progressive is None else progressive.changed,
            replay_events=None if self.replayer is None else self.replay_events,
        )
