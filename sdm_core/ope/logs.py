"""Logged decisions, the one format every offline estimator reads, streamed in chunks.

A log is a sequence of decisions, each joined with the reward it earned: exactly the JSON lines
that the service exports (``GET /v1/policies/{name}/events``), one object per line::

    {"event_id": "e1", "timestamp": 1765000000.1, "arm": "b", "propensity": 0.9,
     "probabilities": {"a": 0.05, "b": 0.9, "c": 0.05}, "context": [0.2, 1.0, ...],
     "excluded_arms": [], "reward": 1.0, "reward_status": "accepted"}

- ``arm`` is the chosen arm's name and ``propensity`` the probability it was drawn with;
  ``probabilities`` the whole logging distribution (optional: some logs know only the
  propensity). The arms, in order, are those of ``probabilities`` or are given by the caller.
- ``timestamp``: seconds since the epoch (or an ISO 8601 string); optional.
- ``context`` is a vector, one vector per arm (action features: the row ``x_{t,a}`` of each
  arm), or a flat dict of named features, hashed into ``context_dim`` coordinates exactly as
  the service does (:mod:`sdm_core.features`, imported only then); absent for context-free
  logs. ``excluded_arms`` lists the arms that were not eligible.
- ``slot`` (or the service's ``slot_id``): the position or slot the decision filled, for logs
  of pages with several (a string or an integer); each slot's decision is an event of its own.
- ``reward`` is the learned reward; events still ``pending`` or cut off by a ``reset`` have none
  and are skipped (and counted).
- Sessions (sequential logs) also have ``session_id``, ``state`` and ``step`` (from 0), and with
  their reward ``next_state`` or ``"done": true``.
- *Arm columns*: other fields that give a value for every arm, named by the caller (e.g. another
  system's probabilities, ``"their_policy": {"a": 0.2, "b": 0.8}``, or reward predictions): a
  mapping by arm name or a list in the arms' order.
- Personalizer decisions (the service's ``/personalizer`` routes) are read as decisions among
  positions (:mod:`sdm_core.ope.personalizer_log`).

:func:`read_jsonl` and :func:`read_parquet` yield :class:`LoggedEvents`, a chunk of columns as
NumPy arrays, ``chunk_size`` events at a time, so memory stays flat however long the log.
:func:`write_parquet` writes the columnar form that :func:`read_parquet` reads back in a small
fraction of the time (every row's numbers as one fixed-size binary value, read without a copy),
with what the whole log holds (:class:`LogSummary`) in the file's metadata.

>>> import io, json
>>> lines = [json.dumps({"event_id": f"e{i}", "arm": "ab"[i % 2], "propensity": 0.5,
...     "probabilities": {"a": 0.5, "b": 0.5}, "reward": float(i % 2),
...     "reward_status": "accepted"}) for i in range(5)]
>>> chunks = list(read_jsonl(io.StringIO("\\n".join(lines)), chunk_size=2))
>>> [len(chunk) for chunk in chunks], chunks[0].arm_names, chunks[0].arms.tolist()
([2, 2, 1], ('a', 'b'), [0, 1])
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, fields, replace
from datetime import datetime
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from sdm_core.learner import BoolArray, FloatArray, IntArray
from sdm_core.ope.hashing import U64Array, hash_ids
from sdm_core.ope.personalizer_log import ACTION_POSITIONS, actions_of, positional, positions

StrArray = NDArray[np.str_]
#: Event ids: strings, as a NumPy string array or, read from Parquet, an object array.
IdArray = NDArray[Any]

#: Events per chunk unless the caller says otherwise.
CHUNK_SIZE = 100_000
#: What a logged reward's status must be for the reward to be the one that was learned.
LEARNED = ("accepted", "defaulted")
#: ``next_states`` of a step that ended its session.
DONE = -1
#: A chunk holds at most this many context coordinates (256 MB), whatever ``chunk_size`` says.
MAX_CHUNK_FLOATS = 2**25


class LogFormatError(ValueError):
    """A line or row of a log that does not follow the format; the message says where."""


@dataclass(frozen=True)
class LoggedEvents:
    """A chunk of logged decisions as columns (``n`` events, ``K`` arms).

    Attributes:
        arm_names: the arms, in the order of every ``(n, K)`` column.
        event_ids, timestamps: ``(n,)``; timestamps in seconds (NaN where not logged).
        arms: ``(n,)`` the index of the chosen arm.
        propensities: ``(n,)`` the probability the chosen arm was drawn with.
        rewards: ``(n,)`` the reward that was learned.
        eligible: ``(n, K)`` the arms that could be chosen.
        probabilities: ``(n, K)`` the full logging distribution, or ``None`` if not logged.
        contexts: ``(n, d)`` or ``(n, K, d)``, or ``None`` for context-free logs.
        session_ids, steps, states, next_states: ``(n,)`` for sessions (else ``None``);
            ``next_states`` is :data:`DONE` where the step ended its session.
        slots: ``(n,)`` each event's slot, an index into ``slot_names`` (``None``: no slots).
        slot_names: the slots of the log, in the order of their indices.
        arm_columns: named ``(n, K)`` values logged for every arm (another system's
            probabilities, reward predictions).
        event_hashes: ``(n,)`` :func:`~sdm_core.ope.hashing.hash_ids` of the event ids, if
            known (:meth:`hashes` computes them otherwise).
        skipped: events of this stretch of the log left out because no reward was learned.
    """

    arm_names: tuple[str, ...]
    event_ids: IdArray
    timestamps: FloatArray
    arms: IntArray
    propensities: FloatArray
    rewards: FloatArray
    eligible: BoolArray
    probabilities: FloatArray | None = None
    contexts: FloatArray | None = None
    session_ids: StrArray | None = None
    steps: IntArray | None = None
    states: IntArray | None = None
    next_states: IntArray | None = None
    slots: IntArray | None = None
    slot_names: tuple[str, ...] = ()
    arm_columns: Mapping[str, FloatArray] = field(default_factory=dict)
    event_hashes: U64Array | None = None
    skipped: int = field(default=0, compare=False)

    def __len__(self) -> int:
        return len(self.arms)

    @property
    def n_arms(self) -> int:
        return len(self.arm_names)

    @property
    def is_sequential(self) -> bool:
        return self.session_ids is not None

    def hashes(self) -> U64Array:
        """The events' id hashes (what cross-fitting folds are drawn from)."""
        return hash_ids(self.event_ids) if self.event_hashes is None else self.event_hashes

    def describe(self, i: int) -> str:
        """Event ``i`` as a reader finds it in the log: ``event 'e17'``."""
        return f"event {str(self.event_ids[i])!r}"

    def take(self, rows: slice | NDArray[Any]) -> LoggedEvents:
        """The events ``rows`` (a slice: views of the columns; a mask or indices: copies). The
        chunk's ``skipped`` count stays with the chunk, not its parts."""
        columns: dict[str, Any] = {}
        for f in fields(self):
            value = getattr(self, f.name)
            if isinstance(value, np.ndarray):
                value = value[rows]
            elif f.name == "arm_columns":
                value = {name: column[rows] for name, column in value.items()}
            columns[f.name] = value
        columns["skipped"] = 0
        return LoggedEvents(**columns)

    def concat(self, other: LoggedEvents) -> LoggedEvents:
        """This chunk followed by ``other`` (same arms and columns)."""
        if other.arm_names != self.arm_names:
            raise LogFormatError(f"arms differ: {self.arm_names} and {other.arm_names}")
        columns: dict[str, Any] = {"arm_names": self.arm_names}
        for f in fields(self):
            if f.name in ("arm_names", "skipped", "slot_names", "arm_columns", "event_hashes"):
                continue
            mine, theirs = getattr(self, f.name), getattr(other, f.name)
            if (mine is None) != (theirs is None):
                raise LogFormatError(f"column {f.name} is in one chunk and not the other")
            columns[f.name] = None if mine is None else np.concatenate([mine, theirs])
        if set(self.arm_columns) != set(other.arm_columns):
            raise LogFormatError("the chunks have different arm columns")
        columns["arm_columns"] = {
            name: np.concatenate([column, other.arm_columns[name]])
            for name, column in self.arm_columns.items()
        }
        longer = max(self.slot_names, other.slot_names, key=len)
        if longer[: len(self.slot_names)] != self.slot_names:
            raise LogFormatError(f"slots differ: {self.slot_names} and {other.slot_names}")
        return LoggedEvents(**columns, slot_names=longer, skipped=self.skipped + other.skipped)


def concat(chunks: Iterable[LoggedEvents]) -> LoggedEvents:
    """All ``chunks`` as one (for logs that fit in memory)."""
    result: LoggedEvents | None = None
    for chunk in chunks:
        result = chunk if result is None else result.concat(chunk)
    if result is None:
        raise LogFormatError("the log has no events")
    return result


def blocks(chunk: LoggedEvents, size: int) -> Iterator[LoggedEvents]:
    """``chunk`` in pieces of at most ``size`` events (views), its ``skipped`` count on the
    first."""
    if len(chunk) <= size:
        yield chunk
        return
    for start in range(0, len(chunk), size):
        piece = chunk.take(slice(start, start + size))
        yield replace(piece, skipped=chunk.skipped) if start == 0 else piece


# -- what a whole log holds --------------------------------------------------------------------


@dataclass(frozen=True)
class LogSummary:
    """What a whole log holds, known without reading it again (Parquet keeps it in its metadata).

    Attributes:
        arm_names: the arms.
        context_shape: ``(d,)``, ``(K, d)`` or ``None`` (no contexts).
        events: decisions with a learned reward; ``skipped``: those without.
        sequential: whether the events are session steps.
        n_states: for sessions, one more than the largest state logged (else ``None``).
        slot_names, slot_counts: each slot and its number of events.
        arm_columns: the names of the arm columns.
        first_timestamp, last_timestamp: the range of the timestamps (NaN if none are logged).
    """

    arm_names: tuple[str, ...]
    context_shape: tuple[int, ...] | None
    events: int
    skipped: int
    sequential: bool
    n_states: int | None
    slot_names: tuple[str, ...]
    slot_counts: tuple[int, ...]
    arm_columns: tuple[str, ...]
    first_timestamp: float
    last_timestamp: float

    def to_json(self) -> str:
        return json.dumps({f.name: getattr(self, f.name) for f in fields(self)}, allow_nan=True)

    @staticmethod
    def from_json(text: str | bytes) -> LogSummary:
        data = json.loads(text)
        for name in ("arm_names", "slot_names", "slot_counts", "arm_columns"):
            data[name] = tuple(data[name])
        if data["context_shape"] is not None:
            data["context_shape"] = tuple(data["context_shape"])
        return LogSummary(**data)


class Summarizer:
    """A :class:`LogSummary` accumulated chunk by chunk."""

    def __init__(self) -> None:
        self.first: LoggedEvents | None = None
        self.events = self.skipped = 0
        self.largest_state = -1
        self.slot_counts: dict[int, int] = {}
        self.slot_names: tuple[str, ...] = ()
        self.first_timestamp, self.last_timestamp = math.inf, -math.inf

    def add(self, chunk: LoggedEvents) -> None:
        if self.first is None:
            self.first = chunk
        self.events += len(chunk)
        self.skipped += chunk.skipped
        if not len(chunk):
            return
        if chunk.states is not None and chunk.next_states is not None:
            self.largest_state = max(
                self.largest_state, int(chunk.states.max()), int(chunk.next_states.max())
            )
        if chunk.slots is not None:
            self.slot_names = max(self.slot_names, chunk.slot_names, key=len)
            slotted = chunk.slots[chunk.slots != NO_SLOT]
            for slot, count in zip(*np.unique(slotted, return_counts=True), strict=True):
                self.slot_counts[int(slot)] = self.slot_counts.get(int(slot), 0) + int(count)
        t = chunk.timestamps[np.isfinite(chunk.timestamps)]
        if t.size:
            self.first_timestamp = min(self.first_timestamp, float(t.min()))
            self.last_timestamp = max(self.last_timestamp, float(t.max()))

    def summary(self) -> LogSummary:
        first = self.first
        if first is None:
            raise LogFormatError("the log has no events")
        found = self.first_timestamp <= self.last_timestamp
        return LogSummary(
            arm_names=first.arm_names,
            context_shape=None if first.contexts is None else tuple(first.contexts.shape[1:]),
            events=self.events,
            skipped=self.skipped,
            sequential=first.is_sequential,
            n_states=self.largest_state + 1 if first.is_sequential else None,
            slot_names=self.slot_names,
            slot_counts=tuple(self.slot_counts.get(k, 0) for k in range(len(self.slot_names))),
            arm_columns=tuple(first.arm_columns),
            first_timestamp=self.first_timestamp if found else math.nan,
            last_timestamp=self.last_timestamp if found else math.nan,
        )


def summarize(chunks: Iterable[LoggedEvents]) -> LogSummary:
    """The :class:`LogSummary` of a log, from one pass over its chunks."""
    summarizer = Summarizer()
    for chunk in chunks:
        summarizer.add(chunk)
    return summarizer.summary()


# -- JSON lines --------------------------------------------------------------------------------


def read_jsonl(
    source: str | Path | IO[str],
    *,
    arm_names: Sequence[str] | None = None,
    context_dim: int | None = None,
    chunk_size: int = CHUNK_SIZE,
    slot: str | None = None,
    arm_columns: Sequence[str] = (),
) -> Iterator[LoggedEvents]:
    """The events of a JSON-lines log (the service's export), ``chunk_size`` at a time.

    ``arm_names`` default to the keys of the first event's ``probabilities`` (positions for
    Personalizer decisions); ``context_dim`` is needed only to hash dict contexts and
    Personalizer features. ``slot``: only the decisions of that slot. ``arm_columns``: fields
    to read as arm columns. Raises :class:`LogFormatError` naming the line.
    """
    if isinstance(source, str | Path):
        with Path(source).open(encoding="utf-8") as handle:
            yield from read_jsonl(
                handle,
                arm_names=arm_names,
                context_dim=context_dim,
                chunk_size=chunk_size,
                slot=slot,
                arm_columns=arm_columns,
            )
        return

    def records() -> Iterator[tuple[int, dict[str, Any]]]:
        for number, line in enumerate(source, start=1):
            if line.strip():
                try:
                    yield number, json.loads(line)
                except json.JSONDecodeError as error:
                    raise LogFormatError(f"line {number}: not JSON ({error})") from None

    yield from from_records(
        records(),
        arm_names=arm_names,
        context_dim=context_dim,
        chunk_size=chunk_size,
        slot=slot,
        arm_columns=arm_columns,
    )


def from_records(
    records: Iterable[tuple[int, Mapping[str, Any]]],
    *,
    arm_names: Sequence[str] | None = None,
    context_dim: int | None = None,
    chunk_size: int = CHUNK_SIZE,
    where: str = "line",
    slot: str | None = None,
    arm_columns: Sequence[str] = (),
) -> Iterator[LoggedEvents]:
    """Chunks of events from ``(position, record)`` pairs in the JSON-lines format."""
    if chunk_size < 1:
        raise ValueError(f"chunk_size must be at least 1, got {chunk_size}")
    layout = _Layout(context_dim, tuple(arm_columns), where)
    builder: _ChunkBuilder | None = None
    if arm_names is not None:
        builder = _ChunkBuilder(tuple(arm_names), layout)
    pending_skips = 0
    for position, record in records:
        if slot is not None and slot_of(record) != slot:
            continue
        try:
            if builder is None:
                builder = _ChunkBuilder(_arms_of(record), layout)
            if record.get("reward") is None or record.get("reward_status", "accepted") not in (
                LEARNED
            ):
                pending_skips += 1
                continue
            builder.add(record, position)
        except (KeyError, TypeError, ValueError) as error:
            message = f"missing field {error}" if isinstance(error, KeyError) else str(error)
            raise LogFormatError(f"{where} {position}: {message}") from None
        if len(builder) == chunk_size or builder.floats() >= MAX_CHUNK_FLOATS:
            yield builder.build(pending_skips)
            builder, pending_skips = builder.fresh(), 0
    if builder is not None and (len(builder) or pending_skips):
        yield builder.build(pending_skips)


#: The slot index of an event that filled no slot, in a log where others did.
NO_SLOT = -1


def slot_of(record: Mapping[str, Any]) -> str | None:
    """The slot a record's decision filled (``slot``, or the service's ``slot_id``), if any."""
    slot = record.get("slot")
    if slot is None or isinstance(slot, Mapping):  # the service logs a slot's features there
        slot = record.get("slot_id")
    return None if slot is None else str(slot)


def _arms_of(record: Mapping[str, Any]) -> tuple[str, ...]:
    if actions_of(record) is not None:
        return positions(ACTION_POSITIONS)
    probabilities = record.get("probabilities")
    if not isinstance(probabilities, Mapping) or not probabilities:
        raise ValueError("no probabilities to name the arms by; give arm_names")
    return tuple(str(arm) for arm in probabilities)


@dataclass
class _Layout:
    """What every chunk of one log shares: how to read it, the slots met so far, and the
    columns and shapes of its first event (every event must have the same)."""

    context_dim: int | None
    arm_columns: tuple[str, ...]
    where: str
    slots: dict[str, int] = field(default_factory=dict)
    first: dict[str, object] | None = None
    #: Whether a chunk was built before any event named a slot (it has no slot column).
    built_without_slots: bool = False

    def check_like_the_first(self, **layout: object) -> None:
        if self.first is None:
            self.first = layout
            return
        for name, value in layout.items():
            first = self.first[name]
            if value != first:
                if value is None or first is None or isinstance(value, bool):
                    raise ValueError(f"{name} is logged for some events and not others")
                raise ValueError(f"{name} has shape {value}, but {first} in earlier events")

    def slot_index(self, slot: str) -> int:
        return self.slots.setdefault(slot, len(self.slots))


class _ChunkBuilder:
    """Columns of one chunk, appended record by record; numbers are checked in bulk when the
    chunk is built, and a bad one is reported with the position of its record."""

    def __init__(self, arm_names: tuple[str, ...], layout: _Layout) -> None:
        if len(set(arm_names)) != len(arm_names) or not arm_names:
            raise ValueError(f"arm names must be distinct and not empty, got {arm_names}")
        self.arm_names, self.layout = arm_names, layout
        self.index = {arm: k for k, arm in enumerate(arm_names)}
        self.positions: list[int] = []
        self.columns: dict[str, list[Any]] = {
            name: []
            for name in (
                "event_ids",
                "timestamps",
                "arms",
                "propensities",
                "rewards",
                "excluded",
                "probabilities",
                "contexts",
                "session_ids",
                "steps",
                "states",
                "next_states",
                "slots",
                *(f"column:{name}" for name in layout.arm_columns),
            )
        }

    def fresh(self) -> _ChunkBuilder:
        """An empty builder for the next chunk of the same log."""
        return _ChunkBuilder(self.arm_names, self.layout)

    def __len__(self) -> int:
        return len(self.positions)

    def floats(self) -> int:
        """Context coordinates held so far (per-arm contexts make events large)."""
        contexts, first = self.columns["contexts"], self.layout.first
        if not contexts or contexts[0] is None or first is None:
            return 0
        shape = first["context"]
        assert isinstance(shape, tuple)
        return len(contexts) * math.prod(shape)

    def add(self, record: Mapping[str, Any], position: int) -> None:
        layout = self.layout
        record = positional(record, self.arm_names, layout.context_dim, layout.arm_columns)
        c = self.columns
        arm = self.arm_index(record["arm"])
        propensity = float(record["propensity"])
        if not 0.0 < propensity <= 1.0:
            raise ValueError(f"propensity must be in (0, 1], got {propensity}")
        excluded = [self.arm_index(name) for name in record.get("excluded_arms") or ()]
        reward = float(record["reward"])
        if not math.isfinite(reward):
            raise ValueError(f"reward must be a finite number, got {record['reward']!r}")
        probabilities = self.per_arm(record.get("probabilities"), "probabilities")
        context, shape = self.context(record.get("context"))
        slot = slot_of(record)
        columns = [self.per_arm(record.get(name), name) for name in layout.arm_columns]
        for name, values in zip(layout.arm_columns, columns, strict=True):
            if values is None:
                raise ValueError(f"no arm column {name!r}")
        layout.check_like_the_first(
            probabilities=probabilities is not None,
            context=shape,
            session_id="session_id" in record,
        )
        c["event_ids"].append(str(record.get("event_id", position)))
        c["timestamps"].append(_timestamp(record.get("timestamp")))
        c["arms"].append(arm)
        c["propensities"].append(propensity)
        c["rewards"].append(reward)
        c["excluded"].append(excluded)
        c["probabilities"].append(probabilities)
        c["contexts"].append(context)
        for name, values in zip(layout.arm_columns, columns, strict=True):
            c[f"column:{name}"].append(values)
        # A log may mix decisions of no slot (a Personalizer rank) with slots' (a multi-slot
        # rank): those of no slot are -1, counted overall and in no slot's figures.
        c["slots"].append(NO_SLOT if slot is None else layout.slot_index(slot))
        if "session_id" in record:
            c["session_ids"].append(str(record["session_id"]))
            c["steps"].append(int(record["step"]))
            c["states"].append(int(record["state"]))
            done = bool(record.get("done", False))
            c["next_states"].append(DONE if done else int(record["next_state"]))
        self.positions.append(position)

    def arm_index(self, arm: object) -> int:
        try:
            return self.index[str(arm)]
        except KeyError:
            raise ValueError(f"unknown arm {arm!r}; the arms are {list(self.arm_names)}") from None

    def per_arm(self, values: object, name: str) -> list[float] | None:
        return None if values is None else arm_values(values, self.arm_names, name)

    def context(self, context: object) -> tuple[Any, tuple[int, ...] | None]:
        """The context as the chunk will stack it, and its shape. A list of numbers stays a
        list, checked with the chunk (:meth:`finite`); one whose length differs from the first
        event's is checked now, so that a number that is not finite is reported as such."""
        if context is None:
            return None, None
        if isinstance(context, Mapping):
            if self.layout.context_dim is None:
                raise ValueError("dict contexts are hashed: give context_dim")
            from sdm_core.features import hash_features  # River, only for logs that need it

            x = hash_features(context, self.layout.context_dim)
            return x, x.shape
        first = self.layout.first
        if isinstance(context, list) and (not context or not isinstance(context[0], list)):
            shape = (len(context),)
            if first is None or first["context"] == shape:
                return context, shape
        x = np.asarray(context, dtype=np.float64)
        if not np.isfinite(x).all():
            raise ValueError("context must contain only finite numbers")
        return x, x.shape

    def build(self, skipped: int) -> LoggedEvents:
        c = self.columns
        n, K = len(self), len(self.arm_names)
        eligible = np.ones((n, K), dtype=bool)
        for i, excluded in enumerate(c["excluded"]):
            if excluded:
                eligible[i, excluded] = False
        sessions = c["session_ids"]
        arm_columns = {
            name: self.finite(c[f"column:{name}"], name, (n, K)) for name in self.layout.arm_columns
        }
        probabilities = contexts = None
        if n and c["probabilities"][0] is not None:
            probabilities = self.finite(c["probabilities"], "probability", (n, K))
        if n and c["contexts"][0] is not None:
            shape = self.layout.first["context"] if self.layout.first else ()
            assert isinstance(shape, tuple)
            contexts = self.finite(c["contexts"], "context", (n, *shape))
        return LoggedEvents(
            arm_names=self.arm_names,
            event_ids=np.array(c["event_ids"], dtype=np.str_),
            timestamps=np.array(c["timestamps"], dtype=np.float64),
            arms=np.array(c["arms"], dtype=np.int64),
            propensities=np.array(c["propensities"], dtype=np.float64),
            rewards=np.array(c["rewards"], dtype=np.float64),
            eligible=eligible,
            probabilities=probabilities,
            contexts=contexts,
            session_ids=np.array(sessions, dtype=np.str_) if sessions else None,
            steps=np.array(c["steps"], dtype=np.int64) if sessions else None,
            states=np.array(c["states"], dtype=np.int64) if sessions else None,
            next_states=np.array(c["next_states"], dtype=np.int64) if sessions else None,
            slots=self.slot_column(),
            slot_names=tuple(self.layout.slots),
            arm_columns=arm_columns,
            skipped=skipped,
        )

    def slot_column(self) -> IntArray | None:
        """Each event's slot (``NO_SLOT`` for none), or ``None`` while the log names no slot."""
        layout = self.layout
        if not layout.slots:
            layout.built_without_slots |= len(self) > 0
            return None
        if layout.built_without_slots:
            raise ValueError(
                "slot is logged for some events and not others, and none of the first chunk's "
                "events has one: put the events with a slot first, or give each a slot"
            )
        return np.array(self.columns["slots"], dtype=np.int64)

    def finite(self, rows: list[Any], name: str, shape: tuple[int, ...]) -> FloatArray:
        """``rows`` as one array of ``shape``, or a ValueError naming the first row with a
        number that is not finite."""
        try:
            values = np.array(rows, dtype=np.float64).reshape(shape)
        except (TypeError, ValueError):  # some row holds what is not a number
            for i, row in enumerate(rows):
                try:
                    np.asarray(row, dtype=np.float64)
                except (TypeError, ValueError):
                    raise LogFormatError(
                        f"{self.layout.where} {self.positions[i]}: {name} must contain only numbers"
                    ) from None
            raise
        bad = ~np.isfinite(values.reshape(len(values), -1)).all(axis=1)
        if bad.any():
            i = int(np.argmax(bad))
            raise LogFormatError(
                f"{self.layout.where} {self.positions[i]}: {name} must contain only finite numbers"
            )
        return values


def arm_values(values: object, arm_names: Sequence[str], name: str) -> list[float]:
    """A value for every arm, from a mapping by arm name or a list in the arms' order; a
    ValueError naming ``name`` otherwise."""
    if isinstance(values, Mapping):
        if len(values) == len(arm_names):
            try:
                return [float(values[arm]) for arm in arm_names]
            except KeyError:
                pass
        raise ValueError(f"{name} must give every arm of {list(arm_names)}")
    if isinstance(values, list | tuple) and len(values) == len(arm_names):
        return [float(value) for value in values]
    raise ValueError(
        f"{name} must give every arm of {list(arm_names)}: a mapping by arm name or a list of "
        f"{len(arm_names)} numbers"
    )


def _timestamp(value: object) -> float:
    if value is None:
        return math.nan
    if isinstance(value, str):
        try:
            return datetime.fromisoformat(value).timestamp()
        except ValueError:
            raise ValueError(f"timestamp {value!r} is neither seconds nor ISO 8601") from None
    return float(value)  # type: ignore[arg-type]


# -- Parquet -----------------------------------------------------------------------------------

FORMAT_KEY = b"sdm.format"
ARM_NAMES_KEY = b"sdm.arm_names"
SHAPES_KEY = b"sdm.shapes"
SUMMARY_KEY = b"sdm.summary"
#: Rows of numbers stored as one fixed-size binary value each: name -> its NumPy dtype.
_ROW_COLUMNS = {"eligible": np.bool_, "probabilities": np.float64, "contexts": np.float64}
_ARM_COLUMN_PREFIX = "arm_column:"


def write_parquet(chunks: Iterable[LoggedEvents], path: str | Path) -> int:
    """Write ``chunks`` to one Parquet file (the columns of :class:`LoggedEvents`, the arm names,
    row shapes and :class:`LogSummary` in its metadata); returns the number of events written."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    writer: pq.ParquetWriter | None = None
    summarizer = Summarizer()
    try:
        for chunk in chunks:
            summarizer.add(chunk)
            table = _to_table(chunk, pa)
            if writer is None:
                writer = pq.ParquetWriter(str(path), table.schema, use_dictionary=False)
            writer.write_table(table)
        if writer is not None:
            writer.add_key_value_metadata({SUMMARY_KEY: summarizer.summary().to_json()})
    finally:
        if writer is not None:
            writer.close()
    if writer is None:
        raise LogFormatError("the log has no events")
    return summarizer.events


def _to_table(chunk: LoggedEvents, pa: Any) -> Any:
    columns: dict[str, Any] = {}
    shapes: dict[str, list[int]] = {}
    rows = {name: getattr(chunk, name) for name in _ROW_COLUMNS}
    rows |= {_ARM_COLUMN_PREFIX + name: values for name, values in chunk.arm_columns.items()}
    for f in fields(chunk):
        value = getattr(chunk, f.name)
        if isinstance(value, np.ndarray) and f.name not in rows:
            columns[f.name] = pa.array(value)
    columns["event_hashes"] = pa.array(chunk.hashes())
    for name, value in rows.items():
        if value is None:
            continue
        flat = np.ascontiguousarray(value).reshape(len(chunk), -1)
        width = flat.shape[1] * flat.itemsize
        columns[name] = pa.FixedSizeBinaryArray.from_buffers(
            pa.binary(width), len(chunk), [None, pa.py_buffer(flat.tobytes())]
        )
        shapes[name] = list(value.shape[1:])
    metadata = {
        FORMAT_KEY: b"2",
        ARM_NAMES_KEY: json.dumps(chunk.arm_names).encode(),
        SHAPES_KEY: json.dumps(shapes).encode(),
    }
    return pa.table(columns).replace_schema_metadata(metadata)


def read_summary(path: str | Path) -> LogSummary:
    """The :class:`LogSummary` of a Parquet log, from its metadata."""
    import pyarrow.parquet as pq

    metadata = pq.ParquetFile(str(path)).metadata.metadata or {}
    if SUMMARY_KEY not in metadata:
        raise LogFormatError(f"{path}: not an sdm log, or written by an older sdm (no summary)")
    return LogSummary.from_json(metadata[SUMMARY_KEY])


def read_parquet(path: str | Path, *, chunk_size: int = CHUNK_SIZE) -> Iterator[LoggedEvents]:
    """The events of a Parquet log written by :func:`write_parquet`, ``chunk_size`` at a time
    (event ids as an object array: making NumPy strings of them would cost more than reading
    every other column)."""
    import pyarrow.parquet as pq

    file = pq.ParquetFile(str(path), memory_map=True)
    metadata = file.schema_arrow.metadata or {}
    if ARM_NAMES_KEY not in metadata:
        raise LogFormatError(f"{path}: not an sdm log (no {ARM_NAMES_KEY.decode()} metadata)")
    if metadata.get(FORMAT_KEY) != b"2":
        raise LogFormatError(
            f"{path}: written by an older sdm; convert its JSON-lines log again (sdm log convert)"
        )
    arm_names = tuple(json.loads(metadata[ARM_NAMES_KEY]))
    shapes = json.loads(metadata[SHAPES_KEY])
    summary = LogSummary.from_json((file.metadata.metadata or {})[SUMMARY_KEY])
    for batch in file.iter_batches(batch_size=chunk_size):
        n = batch.num_rows
        columns: dict[str, Any] = {}
        arm_columns: dict[str, FloatArray] = {}
        for name in batch.schema.names:
            column = batch.column(name)
            shape = (n, *shapes.get(name, [len(arm_names)]))
            if name in _ROW_COLUMNS or name.startswith(_ARM_COLUMN_PREFIX):
                dtype = np.dtype(_ROW_COLUMNS.get(name, np.float64))
                count = int(np.prod(shape))
                width = column.type.byte_width
                values = np.frombuffer(
                    column.buffers()[1], dtype=dtype, count=count, offset=column.offset * width
                ).reshape(shape)
            else:
                values = column.to_numpy(zero_copy_only=False)
            if name.startswith(_ARM_COLUMN_PREFIX):
                arm_columns[name.removeprefix(_ARM_COLUMN_PREFIX)] = values
            else:
                columns[name] = values
        if columns.get("session_ids") is not None:
            columns["session_ids"] = columns["session_ids"].astype(np.str_)
        columns["eligible"] = columns["eligible"].astype(bool, copy=False)
        yield LoggedEvents(
            arm_names=arm_names,
            **columns,
            slot_names=summary.slot_names if "slots" in columns else (),
            arm_columns=arm_columns,
        )
