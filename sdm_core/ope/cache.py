"""One parse per log: the log is read once into a columnar cache (Parquet) that every pass of
every candidate reads, with the values that come from outside the log joined to its events.

Parsing a JSON-lines log costs tens of microseconds per event; reading the Parquet form back,
a microsecond or less. So :class:`LogCache` converts a JSON-lines log once (into a temporary
directory it removes when closed) and serves every pass from the Parquet file; a Parquet log is
read as it is; a log already in memory (:class:`~sdm_core.ope.logs.LoggedEvents`) is served in
chunks. :func:`convert_log` writes the Parquet form for good (``sdm log convert``).

Values for every arm of every event that do not come with the decisions, another system's
probabilities or reward predictions (:class:`PerEvent`), are joined to the events as arm
columns while the cache is built, so no pass reads a side file again. :class:`LogView` then
restricts the events to a time range and to one slot.
"""

from __future__ import annotations

import json
import math
import tempfile
from collections import Counter
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from types import TracebackType
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sdm_core.learner import FloatArray
from sdm_core.ope.logs import (
    CHUNK_SIZE,
    NO_SLOT,
    LogFormatError,
    LoggedEvents,
    LogSummary,
    arm_values,
    blocks,
    read_jsonl,
    read_parquet,
    read_summary,
    summarize,
    write_parquet,
)

Progress = Callable[[int], None]


@dataclass(frozen=True)
class PerEvent:
    """A value for every arm of every logged event, from outside the decision records: another
    system's probabilities (a candidate), or reward predictions. Exactly one of:

    Attributes:
        array: ``(n, K)``, one row per event with a learned reward, in log order (as
            :func:`~sdm_core.ope.logs.read_jsonl` yields them); or ``(n, K, S)``, the third axis
            the log's slots in the order of its ``slot_names`` (each event takes its slot's).
        by_event: event id to a mapping by arm name, or a list in the arms' order.
        column: an arm column of the log, read when the log is parsed.
        file: a JSON-lines side file, one ``{"event_id": ..., "<field>": {arm: value} | [...]}``
            per event (one field besides ``event_id``), in the log's order; it may list events
            the log does not keep (those without a reward).
    """

    array: NDArray[Any] | None = None
    by_event: Mapping[str, Any] | None = None
    column: str | None = None
    file: Path | None = None

    def __post_init__(self) -> None:
        given = [v is not None for v in (self.array, self.by_event, self.column, self.file)]
        if sum(given) != 1:
            raise ValueError("give exactly one of array, by_event, column and file")

    @staticmethod
    def of(values: PerEvent | NDArray[Any] | Mapping[str, Any] | Path | str) -> PerEvent:
        """``values`` as a :class:`PerEvent`: an array, a mapping by event id, a path of a side
        file, or ``"column:NAME"``."""
        if isinstance(values, PerEvent):
            return values
        if isinstance(values, np.ndarray):
            return PerEvent(array=values)
        if isinstance(values, Mapping):
            return PerEvent(by_event=values)
        if isinstance(values, str) and values.startswith("column:"):
            return PerEvent(column=values.removeprefix("column:"))
        return PerEvent(file=Path(values))


def join(chunks: Iterable[LoggedEvents], joins: Mapping[str, PerEvent]) -> Iterator[LoggedEvents]:
    """The chunks with each of ``joins`` added as the arm column of its name (log columns are
    already there). A ValueError names the event or row that does not fit."""
    joiners = [_joiner(name, values) for name, values in joins.items() if values.column is None]
    if not joiners:
        yield from chunks
        return
    for chunk in chunks:
        added = {joiner.name: joiner.values(chunk) for joiner in joiners}
        for name, values in added.items():
            bad = ~np.isfinite(values).all(axis=1)
            if bad.any():
                where = chunk.describe(int(np.argmax(bad)))
                raise ValueError(f"{name}: the values for {where} are not all finite numbers")
        yield replace(chunk, arm_columns={**chunk.arm_columns, **added})
    for joiner in joiners:
        joiner.finish()


class _Joiner:
    def __init__(self, name: str) -> None:
        self.name = name

    def values(self, chunk: LoggedEvents) -> FloatArray:
        raise NotImplementedError

    def finish(self) -> None:
        """Check, once the log is read, that the source had no more events than the log."""


def _joiner(name: str, values: PerEvent) -> _Joiner:
    if values.array is not None:
        return _ArrayJoiner(name, values.array)
    if values.by_event is not None:
        return _MappingJoiner(name, values.by_event)
    assert values.file is not None
    return _FileJoiner(name, values.file)


class _ArrayJoiner(_Joiner):
    def __init__(self, name: str, array: NDArray[Any]) -> None:
        super().__init__(name)
        self.array = np.asarray(array, dtype=np.float64)
        if self.array.ndim not in (2, 3):
            raise ValueError(
                f"{name}: an array of values must be (events, arms) or (events, arms, slots), "
                f"got shape {self.array.shape}"
            )
        self.offset = 0

    def values(self, chunk: LoggedEvents) -> FloatArray:
        n, K = len(chunk), chunk.n_arms
        rows = self.array[self.offset : self.offset + n]
        self.offset += n
        if rows.shape[1] != K:
            raise ValueError(
                f"{self.name}: the array has {rows.shape[1]} values per event, the log {K} arms"
            )
        if len(rows) < n:
            raise ValueError(
                f"{self.name}: the array has {len(self.array)} rows, fewer than the log's events "
                f"with a reward (one row per such event, in log order)"
            )
        if rows.ndim == 2:
            return rows
        if chunk.slots is None:
            raise ValueError(f"{self.name}: an array with a slot axis needs a log with slots")
        if rows.shape[2] < len(chunk.slot_names):
            raise ValueError(
                f"{self.name}: the array has {rows.shape[2]} slots, the log "
                f"{len(chunk.slot_names)}: {list(chunk.slot_names)}"
            )
        if (chunk.slots == NO_SLOT).any():
            raise ValueError(f"{self.name}: an array with a slot axis needs every event's slot")
        picked: FloatArray = rows[np.arange(n), :, chunk.slots]
        return picked

    def finish(self) -> None:
        if self.offset != len(self.array):
            raise ValueError(
                f"{self.name}: the array has {len(self.array)} rows but the log {self.offset} "
                "events with a reward (one row per such event, in log order)"
            )


class _MappingJoiner(_Joiner):
    def __init__(self, name: str, by_event: Mapping[str, Any]) -> None:
        super().__init__(name)
        self.by_event = by_event

    def values(self, chunk: LoggedEvents) -> FloatArray:
        rows = np.empty((len(chunk), chunk.n_arms))
        for i, event_id in enumerate(chunk.event_ids):
            try:
                given = self.by_event[str(event_id)]
            except KeyError:
                raise ValueError(f"{self.name}: no values for event {str(event_id)!r}") from None
            rows[i] = arm_values(given, chunk.arm_names, f"{self.name} for event {event_id!r}")
        return rows


class _FileJoiner(_Joiner):
    """A side file merged with the log in order: for each logged event the file's next line
    with its id (lines of events the log skipped are passed over)."""

    def __init__(self, name: str, path: Path) -> None:
        super().__init__(name)
        self.path = path
        self.handle = path.open(encoding="utf-8")
        self.lines = enumerate(self.handle, start=1)

    def values(self, chunk: LoggedEvents) -> FloatArray:
        rows = np.empty((len(chunk), chunk.n_arms))
        for i, event_id in enumerate(chunk.event_ids):
            rows[i] = self._find(str(event_id), chunk.arm_names)
        return rows

    def _find(self, event_id: str, arm_names: Sequence[str]) -> list[float]:
        for number, line in self.lines:
            if not line.strip():
                continue
            try:
                record = json.loads(line)
            except json.JSONDecodeError as error:
                raise LogFormatError(f"{self.path} line {number}: not JSON ({error})") from None
            if str(record.get("event_id")) != event_id:
                continue
            fields = [key for key in record if key not in ("event_id", "slot", "slot_id")]
            if len(fields) != 1:
                raise LogFormatError(
                    f"{self.path} line {number}: a side file's line has event_id and one field "
                    f"of values, got {sorted(record)}"
                )
            try:
                return arm_values(record[fields[0]], arm_names, fields[0])
            except ValueError as error:
                raise LogFormatError(f"{self.path} line {number}: {error}") from None
        self.handle.close()
        raise LogFormatError(
            f"{self.path}: no line for event {event_id!r}; a side file lists the log's events in "
            "the log's order"
        )

    def finish(self) -> None:
        self.handle.close()


# -- the cache ---------------------------------------------------------------------------------


def convert_log(
    log: str | Path,
    parquet: str | Path,
    *,
    arm_names: Sequence[str] | None = None,
    context_dim: int | None = None,
    arm_columns: Sequence[str] = (),
    joins: Mapping[str, PerEvent] | None = None,
    chunk_size: int = CHUNK_SIZE,
    progress: Progress | None = None,
) -> LogSummary:
    """Read ``log`` (JSON lines, or Parquet to join more columns to) once and write its Parquet
    form to ``parquet``, with ``joins`` as arm columns; its :class:`LogSummary`."""
    if Path(log).suffix == ".parquet":
        wanted = set(arm_columns) - set(read_summary(log).arm_columns)
        if wanted:
            raise ValueError(
                f"{log} has no arm column {sorted(wanted)[0]!r}: convert the JSON-lines log "
                "with that arm column"
            )
        chunks: Iterable[LoggedEvents] = read_parquet(log, chunk_size=chunk_size)
    else:
        chunks = read_jsonl(
            log,
            arm_names=arm_names,
            context_dim=context_dim,
            chunk_size=chunk_size,
            arm_columns=arm_columns,
        )
    write_parquet(_counted(join(chunks, joins or {}), progress), parquet)
    return read_summary(parquet)


def _counted(chunks: Iterable[LoggedEvents], progress: Progress | None) -> Iterator[LoggedEvents]:
    for chunk in chunks:
        yield chunk
        if progress is not None:
            progress(len(chunk))


class LogCache:
    """A log read once: every pass reads its Parquet cache (or its chunks in memory).

    Use as a context manager (or :meth:`close` it): a temporary cache is removed at the end.
    """

    def __init__(
        self,
        chunks: Callable[[], Iterator[LoggedEvents]],
        summary: LogSummary,
        directory: tempfile.TemporaryDirectory[str] | None = None,
    ) -> None:
        self._chunks, self.summary, self._directory = chunks, summary, directory

    @staticmethod
    def open(
        log: str | Path | LoggedEvents,
        *,
        arm_names: Sequence[str] | None = None,
        context_dim: int | None = None,
        arm_columns: Sequence[str] = (),
        joins: Mapping[str, PerEvent] | None = None,
        chunk_size: int = CHUNK_SIZE,
        progress: Progress | None = None,
    ) -> LogCache:
        """The cache of ``log``: a JSON-lines path is converted once, a Parquet path read as it
        is (or converted once more, with ``joins``), events in memory served in chunks."""
        joins = {name: v for name, v in (joins or {}).items() if v.column is None}
        if isinstance(log, LoggedEvents):
            missing = set(arm_columns) - set(log.arm_columns)
            if missing:
                raise ValueError(f"the log has no arm column {sorted(missing)[0]!r}")
            held = list(join(blocks(log, chunk_size), joins))
            return LogCache(lambda: iter(held), summarize(held))
        path = Path(log)
        if not path.is_file():
            raise ValueError(f"no log file {str(path)!r}")
        if path.suffix == ".parquet" and not joins:
            summary = read_summary(path)
            missing = set(arm_columns) - set(summary.arm_columns)
            if missing:
                raise ValueError(
                    f"{path} has no arm column {sorted(missing)[0]!r}: convert the JSON-lines "
                    "log with that arm column"
                )
            return LogCache(lambda: read_parquet(path, chunk_size=chunk_size), summary)
        directory = tempfile.TemporaryDirectory(prefix="sdm-log-")
        cached = Path(directory.name) / "events.parquet"
        try:
            summary = convert_log(
                path,
                cached,
                arm_names=arm_names,
                context_dim=context_dim,
                arm_columns=arm_columns,
                joins=joins,
                chunk_size=chunk_size,
                progress=progress,
            )
        except BaseException:
            directory.cleanup()
            raise
        return LogCache(lambda: read_parquet(cached, chunk_size=chunk_size), summary, directory)

    def chunks(self) -> Iterator[LoggedEvents]:
        return self._chunks()

    def close(self) -> None:
        if self._directory is not None:
            self._directory.cleanup()

    def __enter__(self) -> LogCache:
        return self

    def __exit__(
        self,
        kind: type[BaseException] | None,
        error: BaseException | None,
        traceback: TracebackType | None,
    ) -> None:
        self.close()


@dataclass(frozen=True)
class LogView:
    """The events of a cached log an evaluation reads: those of a time range (``since``
    included, ``until`` excluded, in seconds since the epoch) and of one ``slot``, if given."""

    cache: LogCache
    since: float | None = None
    until: float | None = None
    slot: str | None = None

    def __post_init__(self) -> None:
        summary = self.cache.summary
        if (self.since is not None or self.until is not None) and math.isnan(
            summary.first_timestamp
        ):
            raise ValueError("the log has no timestamps: since and until need them")
        if self.since is not None and self.until is not None and not self.since < self.until:
            raise ValueError(f"since ({self.since}) must come before until ({self.until})")
        if self.slot is not None and self.slot not in summary.slot_names:
            raise ValueError(
                f"slot {self.slot!r} is not in the log; its slots: {list(summary.slot_names)}"
            )

    @property
    def restricted(self) -> bool:
        return self.since is not None or self.until is not None or self.slot is not None

    def chunks(self) -> Iterator[LoggedEvents]:
        for chunk in self.cache.chunks():
            if not self.restricted:
                yield chunk
                continue
            keep = np.ones(len(chunk), dtype=bool)
            if self.since is not None:
                keep &= chunk.timestamps >= self.since
            if self.until is not None:
                keep &= chunk.timestamps < self.until
            if self.slot is not None:
                assert chunk.slots is not None
                keep &= chunk.slots == chunk.slot_names.index(self.slot)
            yield chunk.take(keep)

    def counts(self) -> tuple[int, Counter[str]]:
        """The events of the view, and of each slot (a pass over the log if restricted)."""
        summary = self.cache.summary
        if not self.restricted:
            by_slot = Counter(dict(zip(summary.slot_names, summary.slot_counts, strict=True)))
            return summary.events, by_slot
        events, by_slot = 0, Counter[str]()
        for chunk in self.chunks():
            events += len(chunk)
            if chunk.slots is not None and len(chunk):
                slotted = chunk.slots[chunk.slots != NO_SLOT]
                for slot, count in zip(*np.unique(slotted, return_counts=True), strict=True):
                    by_slot[chunk.slot_names[int(slot)]] += int(count)
        return events, by_slot
