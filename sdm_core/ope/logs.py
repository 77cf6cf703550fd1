"""Logged decisions, the one format every offline estimator reads, streamed in chunks.

A log is a sequence of decisions, each joined with the reward it earned: exactly the JSON lines
that the service exports (``GET /v1/policies/{name}/events``), one object per line::

    {"event_id": "e1", "timestamp": 1765000000.1, "arm": "b", "propensity": 0.9,
     "probabilities": {"a": 0.05, "b": 0.9, "c": 0.05}, "context": [0.2, 1.0, ...],
     "excluded_arms": [], "reward": 1.0, "reward_status": "accepted"}

- ``arm`` is the chosen arm's name and ``propensity`` the probability it was drawn with;
  ``probabilities`` the whole logging distribution (optional: some logs know only the
  propensity). The arms, in order, are those of ``probabilities`` or are given by the caller.
- ``context`` is a vector, one vector per arm, or a flat dict of named features, hashed into
  ``context_dim`` coordinates exactly as the service does (:mod:`sdm_core.features`); absent for
  context-free logs. ``excluded_arms`` lists the arms that were not eligible.
- ``reward`` is the learned reward; events still ``pending`` or cut off by a ``reset`` have none
  and are skipped (and counted).
- Sessions (sequential logs) also have ``session_id``, ``state`` and ``step`` (from 0), and with
  their reward ``next_state`` or ``"done": true``.
- Personalizer decisions (the service's ``/personalizer`` routes) have as ``context`` the request
  itself, ``{"contextFeatures": [...], "actions": [{"id", "features"}, ...]}`` (a multi-slot
  decision also its ``slot`` and a ``slot_id``): actions change from event to event, so their
  arms are *positions* in the list (``"0"``, ``"1"``, ... up to :data:`ACTION_POSITIONS`),
  each with the context row ``x_{t,k}`` of :func:`sdm_core.features.action_contexts`, and
  positions past the event's actions are not eligible.

:func:`read_jsonl` and :func:`read_parquet` yield :class:`LoggedEvents`, a chunk of columns as
NumPy arrays, ``chunk_size`` events at a time, so memory stays flat however long the log.
:func:`write_parquet` writes the columnar form that :func:`read_parquet` reads back (arm indices,
fixed-size lists for contexts and probabilities, the arm names in the file's metadata).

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
from collections.abc import Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field, fields
from pathlib import Path
from typing import IO, Any

import numpy as np
from numpy.typing import NDArray

from sdm_core.features import action_contexts, hash_features

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
StrArray = NDArray[np.str_]

#: Events per chunk unless the caller says otherwise.
CHUNK_SIZE = 100_000
#: What a logged reward's status must be for the reward to be the one that was learned.
LEARNED = ("accepted", "defaulted")
#: ``next_states`` of a step that ended its session.
DONE = -1
#: Positions of a Personalizer log unless the caller says otherwise: Personalizer's 50 actions.
ACTION_POSITIONS = 50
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
        skipped: events of this stretch of the log left out because no reward was learned.
    """

    arm_names: tuple[str, ...]
    event_ids: StrArray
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
    skipped: int = field(default=0, compare=False)

    def __len__(self) -> int:
        return len(self.arms)

    @property
    def n_arms(self) -> int:
        return len(self.arm_names)

    @property
    def is_sequential(self) -> bool:
        return self.session_ids is not None

    def concat(self, other: LoggedEvents) -> LoggedEvents:
        """This chunk followed by ``other`` (same arms and columns)."""
        if other.arm_names != self.arm_names:
            raise LogFormatError(f"arms differ: {self.arm_names} and {other.arm_names}")
        columns: dict[str, Any] = {"arm_names": self.arm_names}
        for f in fields(self):
            if f.name in ("arm_names", "skipped"):
                continue
            mine, theirs = getattr(self, f.name), getattr(other, f.name)
            if (mine is None) != (theirs is None):
                raise LogFormatError(f"column {f.name} is in one chunk and not the other")
            columns[f.name] = None if mine is None else np.concatenate([mine, theirs])
        return LoggedEvents(**columns, skipped=self.skipped + other.skipped)


def concat(chunks: Iterable[LoggedEvents]) -> LoggedEvents:
    """All ``chunks`` as one (for logs that fit in memory)."""
    result: LoggedEvents | None = None
    for chunk in chunks:
        result = chunk if result is None else result.concat(chunk)
    if result is None:
        raise LogFormatError("the log has no events")
    return result


def read_jsonl(
    source: str | Path | IO[str],
    *,
    arm_names: Sequence[str] | None = None,
    context_dim: int | None = None,
    chunk_size: int = CHUNK_SIZE,
    slot: str | None = None,
) -> Iterator[LoggedEvents]:
    """The events of a JSON-lines log (the service's export), ``chunk_size`` at a time.

    ``arm_names`` default to the keys of the first event's ``probabilities`` (positions for
    Personalizer decisions); ``context_dim`` is needed only to hash dict contexts and
    Personalizer features. ``slot``: only the decisions of that slot of multi-slot ranks.
    Raises :class:`LogFormatError` naming the line.
    """
    if isinstance(source, str | Path):
        with Path(source).open(encoding="utf-8") as handle:
            yield from read_jsonl(
                handle,
                arm_names=arm_names,
                context_dim=context_dim,
                chunk_size=chunk_size,
                slot=slot,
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
        records(), arm_names=arm_names, context_dim=context_dim, chunk_size=chunk_size, slot=slot
    )


def from_records(
    records: Iterable[tuple[int, Mapping[str, Any]]],
    *,
    arm_names: Sequence[str] | None = None,
    context_dim: int | None = None,
    chunk_size: int = CHUNK_SIZE,
    where: str = "line",
    slot: str | None = None,
) -> Iterator[LoggedEvents]:
    """Chunks of events from ``(position, record)`` pairs in the JSON-lines format."""
    if chunk_size < 1:
        raise ValueError(f"chunk_size must be at least 1, got {chunk_size}")
    builder: _ChunkBuilder | None = None
    if arm_names is not None:
        builder = _ChunkBuilder(tuple(arm_names), context_dim)
    pending_skips = 0
    for position, record in records:
        if slot is not None and record.get("slot_id") != slot:
            continue
        try:
            if builder is None:
                builder = _ChunkBuilder(_arms_of(record), context_dim)
            if record.get("reward") is None or record.get("reward_status", "accepted") not in (
                LEARNED
            ):
                pending_skips += 1
                continue
            builder.add(record)
        except (KeyError, TypeError, ValueError) as error:
            message = f"missing field {error}" if isinstance(error, KeyError) else str(error)
            raise LogFormatError(f"{where} {position}: {message}") from None
        if len(builder) == chunk_size or builder.floats() >= MAX_CHUNK_FLOATS:
            yield builder.build(pending_skips)
            builder, pending_skips = builder.fresh(), 0
    if builder is not None and len(builder):
        yield builder.build(pending_skips)


def _arms_of(record: Mapping[str, Any]) -> tuple[str, ...]:
    if _actions_of(record) is not None:
        return tuple(str(k) for k in range(ACTION_POSITIONS))
    probabilities = record.get("probabilities")
    if not isinstance(probabilities, Mapping) or not probabilities:
        raise ValueError("no probabilities to name the arms by; give arm_names")
    return tuple(str(arm) for arm in probabilities)


def _actions_of(record: Mapping[str, Any]) -> list[Mapping[str, Any]] | None:
    """The actions of a Personalizer decision, or ``None`` for any other record."""
    context = record.get("context")
    if isinstance(context, Mapping) and "actions" in context:
        return list(context["actions"])
    return None


def positional(
    record: Mapping[str, Any], arm_names: Sequence[str], context_dim: int | None
) -> Mapping[str, Any]:
    """A Personalizer decision as a decision among positions ``arm_names`` (``"0"``, ``"1"``,
    ...): the chosen position, each position's probability, the positions not eligible, and one
    context row per position (zeros past the event's actions). Other records are unchanged."""
    actions = _actions_of(record)
    if actions is None:
        return record
    if context_dim is None:
        raise ValueError("Personalizer features are hashed: give context_dim")
    if arm_names != tuple(str(k) for k in range(len(arm_names))):
        raise ValueError("the arms of a log of Personalizer decisions are positions 0, 1, ...")
    ids = [str(action["id"]) for action in actions]
    if len(ids) > len(arm_names):
        raise ValueError(f"{len(ids)} actions, more than the {len(arm_names)} positions")
    context = record["context"]
    x = np.zeros((len(arm_names), context_dim))
    slot = context.get("slot") or {}
    pairs = [
        (action_id, action.get("features")) for action_id, action in zip(ids, actions, strict=True)
    ]
    x[: len(ids)] = action_contexts(
        context.get("contextFeatures"), pairs, context_dim, slot.get("features")
    )
    position = {action_id: str(k) for k, action_id in enumerate(ids)}
    logged = record.get("probabilities")
    probabilities = None
    if logged is not None:
        probabilities = {arm: 0.0 for arm in arm_names}
        probabilities.update({position[action_id]: p for action_id, p in logged.items()})
    excluded = [position[str(action_id)] for action_id in record.get("excluded_arms") or ()]
    return {
        **record,
        "arm": position[str(record["arm"])],
        "probabilities": probabilities,
        "excluded_arms": excluded + list(arm_names[len(ids) :]),
        "context": x,
    }


class _ChunkBuilder:
    """Columns of one chunk, appended record by record."""

    def __init__(self, arm_names: tuple[str, ...], context_dim: int | None) -> None:
        if len(set(arm_names)) != len(arm_names) or not arm_names:
            raise ValueError(f"arm names must be distinct and not empty, got {arm_names}")
        self.arm_names, self.context_dim = arm_names, context_dim
        self.index = {arm: k for k, arm in enumerate(arm_names)}
        self.first_layout: dict[str, object] | None = None
        self.columns: dict[str, list[Any]] = {
            name: []
            for name in (
                "event_ids",
                "timestamps",
                "arms",
                "propensities",
                "rewards",
                "eligible",
                "probabilities",
                "contexts",
                "session_ids",
                "steps",
                "states",
                "next_states",
            )
        }

    def fresh(self) -> _ChunkBuilder:
        """An empty builder for the next chunk, holding the log to the same layout."""
        builder = _ChunkBuilder(self.arm_names, self.context_dim)
        builder.first_layout = self.first_layout
        return builder

    def __len__(self) -> int:
        return len(self.columns["arms"])

    def floats(self) -> int:
        """Context coordinates held so far (per-arm contexts make events large)."""
        contexts = self.columns["contexts"]
        return 0 if not contexts or contexts[0] is None else len(contexts) * contexts[0].size

    def add(self, record: Mapping[str, Any]) -> None:
        record = positional(record, self.arm_names, self.context_dim)
        arm = self.arm_index(record["arm"])
        propensity = float(record["propensity"])
        if not 0.0 < propensity <= 1.0:
            raise ValueError(f"propensity must be in (0, 1], got {propensity}")
        eligible = np.ones(len(self.arm_names), dtype=bool)
        for excluded in record.get("excluded_arms") or ():
            eligible[self.arm_index(excluded)] = False
        c = self.columns
        c["event_ids"].append(str(record.get("event_id", len(self))))
        c["timestamps"].append(float(record.get("timestamp", np.nan)))
        c["arms"].append(arm)
        c["propensities"].append(propensity)
        c["rewards"].append(_finite(record["reward"], "reward"))
        c["eligible"].append(eligible)
        probabilities = self.probabilities(record.get("probabilities"))
        context = self.context(record.get("context"))
        self.check_like_the_first(
            probabilities=None if probabilities is None else probabilities.shape,
            context=None if context is None else context.shape,
            session_id="session_id" in record,
        )
        c["probabilities"].append(probabilities)
        c["contexts"].append(context)
        if "session_id" in record:
            c["session_ids"].append(str(record["session_id"]))
            c["steps"].append(int(record["step"]))
            c["states"].append(int(record["state"]))
            done = bool(record.get("done", False))
            c["next_states"].append(DONE if done else int(record["next_state"]))

    def check_like_the_first(self, **layout: object) -> None:
        """Every event of a log has the columns, and the shapes, of its first event."""
        if self.first_layout is None:
            self.first_layout = layout
            return
        for name, value in layout.items():
            first = self.first_layout[name]
            if value != first:
                if value is None or first is None or isinstance(value, bool):
                    raise ValueError(f"{name} is logged for some events and not others")
                raise ValueError(f"{name} has shape {value}, but {first} in earlier events")

    def arm_index(self, arm: object) -> int:
        try:
            return self.index[str(arm)]
        except KeyError:
            raise ValueError(f"unknown arm {arm!r}; the arms are {list(self.arm_names)}") from None

    def probabilities(self, probabilities: object) -> FloatArray | None:
        if probabilities is None:
            return None
        if not isinstance(probabilities, Mapping) or set(probabilities) != set(self.arm_names):
            raise ValueError(f"probabilities must give every arm of {list(self.arm_names)}")
        return np.array([_finite(probabilities[arm], "probability") for arm in self.arm_names])

    def context(self, context: object) -> FloatArray | None:
        if context is None:
            return None
        if isinstance(context, Mapping):
            if self.context_dim is None:
                raise ValueError("dict contexts are hashed: give context_dim")
            return hash_features(context, self.context_dim)
        x = np.asarray(context, dtype=np.float64)
        if not np.isfinite(x).all():
            raise ValueError("context must contain only finite numbers")
        return x

    def build(self, skipped: int) -> LoggedEvents:
        c = self.columns
        n = len(self)
        sessions = c["session_ids"]
        return LoggedEvents(
            arm_names=self.arm_names,
            event_ids=np.array(c["event_ids"], dtype=np.str_),
            timestamps=np.array(c["timestamps"], dtype=np.float64),
            arms=np.array(c["arms"], dtype=np.int64),
            propensities=np.array(c["propensities"], dtype=np.float64),
            rewards=np.array(c["rewards"], dtype=np.float64),
            eligible=np.array(c["eligible"], dtype=bool).reshape(n, len(self.arm_names)),
            probabilities=_stack_or_none(c["probabilities"]),
            contexts=_stack_or_none(c["contexts"]),
            session_ids=np.array(sessions, dtype=np.str_) if sessions else None,
            steps=np.array(c["steps"], dtype=np.int64) if sessions else None,
            states=np.array(c["states"], dtype=np.int64) if sessions else None,
            next_states=np.array(c["next_states"], dtype=np.int64) if sessions else None,
            skipped=skipped,
        )


def _finite(value: object, name: str) -> float:
    number = float(value)  # type: ignore[arg-type]
    if not np.isfinite(number):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    return number


def _stack_or_none(values: list[FloatArray | None]) -> FloatArray | None:
    """The rows stacked (all of one shape: see ``check_like_the_first``), or ``None``."""
    if not values or values[0] is None:
        return None
    return np.stack(values)  # type: ignore[arg-type]


# -- Parquet -----------------------------------------------------------------------------------

ARM_NAMES_KEY = b"sdm.arm_names"
CONTEXT_SHAPE_KEY = b"sdm.context_shape"


def write_parquet(chunks: Iterable[LoggedEvents], path: str | Path) -> int:
    """Write ``chunks`` to one Parquet file (columns as in :class:`LoggedEvents`, the arm names
    and context shape in its metadata); returns the number of events written."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    writer: pq.ParquetWriter | None = None
    written = 0
    try:
        for chunk in chunks:
            table = _to_table(chunk, pa)
            if writer is None:
                writer = pq.ParquetWriter(str(path), table.schema)
            writer.write_table(table)
            written += len(chunk)
    finally:
        if writer is not None:
            writer.close()
    if writer is None:
        raise LogFormatError("the log has no events")
    return written


def _to_table(chunk: LoggedEvents, pa: Any) -> Any:
    columns: dict[str, Any] = {}
    for f in fields(chunk):
        value = getattr(chunk, f.name)
        if f.name in ("arm_names", "skipped") or value is None:
            continue
        if value.ndim == 1:
            columns[f.name] = pa.array(value)
        else:  # a row per event, flattened to a fixed-size list
            flat = value.reshape(len(chunk), -1)
            columns[f.name] = pa.FixedSizeListArray.from_arrays(
                pa.array(flat.ravel()), flat.shape[1]
            )
    metadata = {ARM_NAMES_KEY: json.dumps(chunk.arm_names).encode()}
    if chunk.contexts is not None:
        metadata[CONTEXT_SHAPE_KEY] = json.dumps(chunk.contexts.shape[1:]).encode()
    return pa.table(columns).replace_schema_metadata(metadata)


def read_parquet(path: str | Path, *, chunk_size: int = CHUNK_SIZE) -> Iterator[LoggedEvents]:
    """The events of a Parquet log written by :func:`write_parquet`, ``chunk_size`` at a time."""
    import pyarrow as pa
    import pyarrow.parquet as pq

    file = pq.ParquetFile(str(path))
    metadata = file.schema_arrow.metadata or {}
    if ARM_NAMES_KEY not in metadata:
        raise LogFormatError(f"{path}: not an sdm log (no {ARM_NAMES_KEY.decode()} metadata)")
    arm_names = tuple(json.loads(metadata[ARM_NAMES_KEY]))
    context_shape = tuple(json.loads(metadata.get(CONTEXT_SHAPE_KEY, b"[]")))
    for batch in file.iter_batches(batch_size=chunk_size):
        n = batch.num_rows
        columns: dict[str, Any] = {}
        for name in batch.schema.names:
            column = batch.column(name)
            if pa.types.is_fixed_size_list(column.type):
                values = column.flatten().to_numpy(zero_copy_only=False)
                shape = (n, *context_shape) if name == "contexts" else (n, -1)
                columns[name] = values.reshape(shape)
            else:
                columns[name] = column.to_numpy(zero_copy_only=False)
        columns["event_ids"] = columns["event_ids"].astype(np.str_)
        if columns.get("session_ids") is not None:
            columns["session_ids"] = columns["session_ids"].astype(np.str_)
        columns["eligible"] = columns["eligible"].astype(bool)
        yield LoggedEvents(arm_names=arm_names, **columns)
