"""The logged-decision format: JSON lines as the service exports them, Parquet, chunks, errors."""

from __future__ import annotations

import io
import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from sdm_core.features import action_contexts, hash_features
from sdm_core.ope.logs import (
    DONE,
    LogFormatError,
    LoggedEvents,
    blocks,
    concat,
    read_jsonl,
    read_parquet,
    read_summary,
    write_parquet,
)

ARMS = ("a", "b", "c")


def record(i: int, **overrides: Any) -> dict[str, Any]:
    rng = np.random.default_rng(i)
    p = rng.dirichlet(np.ones(3))
    arm = int(rng.integers(3))
    return {
        "event_id": f"e{i}",
        "timestamp": 1765000000.0 + i,
        "arm": ARMS[arm],
        "propensity": float(p[arm]),
        "probabilities": dict(zip(ARMS, p.tolist(), strict=True)),
        "model_version": i,
        "context": rng.normal(size=4).tolist(),
        "excluded_arms": [],
        "reward": float(rng.random()),
        "reward_status": "accepted",
        "late_rewards": 0,
        "duplicate_rewards": 0,
        **overrides,
    }


def jsonl(records: list[dict[str, Any]]) -> io.StringIO:
    return io.StringIO("".join(json.dumps(r) + "\n" for r in records))


def test_service_export_lines_become_columns() -> None:
    records = [record(i) for i in range(10)]
    records[3] = record(3, excluded_arms=["c"], arm="a")
    (chunk,) = read_jsonl(jsonl(records))
    assert chunk.arm_names == ARMS and len(chunk) == 10 and not chunk.is_sequential
    assert chunk.arms.tolist() == [ARMS.index(r["arm"]) for r in records]
    np.testing.assert_array_equal(chunk.propensities, [r["propensity"] for r in records])
    np.testing.assert_array_equal(chunk.rewards, [r["reward"] for r in records])
    assert chunk.contexts is not None and chunk.contexts.shape == (10, 4)
    assert chunk.probabilities is not None and chunk.probabilities.shape == (10, 3)
    assert chunk.eligible[3].tolist() == [True, True, False] and chunk.eligible[0].all()
    assert chunk.event_ids[3] == "e3"


def test_events_without_a_learned_reward_are_skipped_and_counted() -> None:
    records = [record(i) for i in range(6)]
    records[1] = record(1, reward=None, reward_status="pending")
    records[4] = record(4, reward=None, reward_status="reset")
    chunks = list(read_jsonl(jsonl(records), chunk_size=2))
    assert [len(c) for c in chunks] == [2, 2]
    assert sum(c.skipped for c in chunks) == 2
    assert concat(chunks).event_ids.tolist() == ["e0", "e2", "e3", "e5"]


def test_chunks_are_the_log_in_order_whatever_their_size() -> None:
    records = [record(i) for i in range(25)]
    whole = concat(read_jsonl(jsonl(records)))
    for size in (1, 7, 25, 100):
        chunks = list(read_jsonl(jsonl(records), chunk_size=size))
        assert max(len(c) for c in chunks) <= size
        joined = concat(chunks)
        for name in ("arms", "rewards", "propensities", "contexts", "event_ids"):
            np.testing.assert_array_equal(getattr(joined, name), getattr(whole, name))


def test_dict_contexts_are_hashed_as_the_service_hashes_them() -> None:
    visitor: dict[str, float | int | bool | str] = {"age": 31, "country": "fr", "bias": 1}
    (chunk,) = read_jsonl(jsonl([record(0, context=visitor)]), context_dim=32)
    assert chunk.contexts is not None
    np.testing.assert_array_equal(chunk.contexts[0], hash_features(visitor, 32))
    with pytest.raises(LogFormatError, match=r"line 1: .*context_dim"):
        list(read_jsonl(jsonl([record(0, context=visitor)])))


def test_session_steps_carry_their_transition() -> None:
    steps = [
        record(0, session_id="s1", state=3, step=0, next_state=7, context=None),
        record(1, session_id="s1", state=7, step=1, done=True, context=None),
    ]
    for step in steps:
        del step["context"]
    (chunk,) = read_jsonl(jsonl(steps))
    assert chunk.is_sequential and chunk.contexts is None
    assert chunk.session_ids is not None and chunk.session_ids.tolist() == ["s1", "s1"]
    assert chunk.states is not None and chunk.states.tolist() == [3, 7]
    assert chunk.steps is not None and chunk.steps.tolist() == [0, 1]
    assert chunk.next_states is not None and chunk.next_states.tolist() == [7, DONE]


def test_arm_names_can_be_given_when_probabilities_are_not_logged() -> None:
    records = [record(i) for i in range(3)]
    for r in records:
        del r["probabilities"]
    with pytest.raises(LogFormatError, match="arm_names"):
        list(read_jsonl(jsonl(records)))
    (chunk,) = read_jsonl(jsonl(records), arm_names=ARMS)
    assert chunk.probabilities is None and chunk.arm_names == ARMS


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        ({"arm": "z"}, "unknown arm 'z'"),
        ({"propensity": 0.0}, "propensity"),
        ({"reward": "lots"}, "could not convert"),
        ({"reward": float("inf")}, "reward must be a finite"),
        ({"probabilities": {"a": 1.0}}, "probabilities must give every arm"),
        ({"context": [1.0, float("nan")]}, "finite"),
        ({"context": [1.0, "x", 0.0, 0.0]}, "context must contain only numbers"),
        ({"probabilities": {"a": 0.5, "b": 0.5, "z": 0.0}}, "probabilities must give every arm"),
        ({"timestamp": "yesterday"}, "timestamp 'yesterday' is neither seconds nor ISO 8601"),
        ({"excluded_arms": ["q"]}, "unknown arm 'q'"),
    ],
)
def test_bad_lines_are_refused_naming_the_line(overrides: dict[str, Any], message: str) -> None:
    records = [record(0), record(1, **overrides)]
    with pytest.raises(LogFormatError, match=rf"line 2: .*{message}"):
        list(read_jsonl(jsonl(records)))


def test_a_line_that_is_not_json_is_named() -> None:
    with pytest.raises(LogFormatError, match="line 2: not JSON"):
        list(read_jsonl(io.StringIO(json.dumps(record(0)) + "\n{oops\n")))


def test_contexts_of_several_shapes_are_refused() -> None:
    records = [record(0), record(1, context=[1.0, 2.0])]
    with pytest.raises(LogFormatError, match=r"line 2: context has shape \(2,\), but \(4,\)"):
        list(read_jsonl(jsonl(records)))


def test_parquet_round_trip_in_chunks(tmp_path: Path) -> None:
    records = [record(i, context=np.ones((3, 2)).tolist()) for i in range(50)]
    records[5] = record(5, context=np.ones((3, 2)).tolist(), excluded_arms=["b"], arm="a")
    original = concat(read_jsonl(jsonl(records), chunk_size=16))
    path = tmp_path / "log.parquet"
    assert write_parquet(read_jsonl(jsonl(records), chunk_size=16), path) == 50
    chunks = list(read_parquet(path, chunk_size=20))
    assert [len(c) for c in chunks] == [20, 20, 10]
    back = concat(chunks)
    assert back.arm_names == ARMS
    for name in ("arms", "propensities", "rewards", "eligible", "probabilities", "contexts"):
        np.testing.assert_array_equal(getattr(back, name), getattr(original, name))
    assert back.contexts is not None and back.contexts.shape == (50, 3, 2)
    assert back.event_ids.tolist() == original.event_ids.tolist()


def test_parquet_round_trip_of_sessions(tmp_path: Path) -> None:
    steps = [
        {**record(i), "session_id": f"s{i // 2}", "state": i, "step": i % 2}
        | ({"done": True} if i % 2 else {"next_state": i + 1})
        for i in range(6)
    ]
    original = concat(read_jsonl(jsonl(steps)))
    path = tmp_path / "sessions.parquet"
    write_parquet([original], path)
    back = concat(read_parquet(path))
    assert back.session_ids is not None
    assert back.session_ids.tolist() == ["s0", "s0", "s1", "s1", "s2", "s2"]
    for name in ("session_ids", "steps", "states", "next_states"):
        assert np.array_equal(getattr(back, name), getattr(original, name))


def test_a_parquet_file_not_written_by_sdm_is_refused(tmp_path: Path) -> None:
    import pyarrow as pa
    import pyarrow.parquet as pq

    path = tmp_path / "other.parquet"
    pq.write_table(pa.table({"x": [1, 2]}), path)
    with pytest.raises(LogFormatError, match="not an sdm log"):
        list(read_parquet(path))


def test_concat_refuses_chunks_of_other_arms() -> None:
    (first,) = read_jsonl(jsonl([record(0)]))
    other = LoggedEvents(**{**first.__dict__, "arm_names": ("x", "y", "z")})
    with pytest.raises(LogFormatError, match="arms differ"):
        first.concat(other)
    with pytest.raises(LogFormatError, match="no events"):
        concat([])


def test_a_column_logged_for_only_some_events_is_refused() -> None:
    records = [record(0), record(1)]
    del records[1]["probabilities"]
    with pytest.raises(LogFormatError, match="line 2: probabilities is logged for some"):
        list(read_jsonl(jsonl(records)))


def personalizer_record(i: int, slot: dict[str, Any] | None = None) -> dict[str, Any]:
    """A decision as the Personalizer routes log it: the request as context, actions by id."""
    actions = [
        {"id": name, "features": [{"topic": name, "len": k}]} for k, name in enumerate("xyz")
    ]
    chosen = "xyz"[i % 2]
    line: dict[str, Any] = {
        "event_id": f"p{i}",
        "arm": chosen,
        "propensity": 0.9 if chosen == "x" else 0.1,
        "probabilities": {"x": 0.9, "y": 0.1, "z": 0.0}
        if chosen == "x"
        else {"x": 0.1, "y": 0.9, "z": 0.0},
        "context": {
            "contextFeatures": [{"user": {"tier": "gold", "visits": i}}],
            "actions": actions,
        },
        "excluded_arms": ["z"],
        "reward": float(i % 3 == 0),
        "reward_status": "accepted",
    }
    if slot is not None:
        line["context"]["slot"] = slot
        line["slot_id"] = slot["id"]
    return line


def test_personalizer_decisions_are_read_as_positions_with_their_action_contexts() -> None:
    """Actions change from event to event, so a Personalizer log's arms are positions in the
    request's list, with the very rows x_{t,k} the loop learned from; positions past the
    event's actions, and excluded actions, are not eligible."""
    lines = [personalizer_record(i) for i in range(4)]
    (chunk,) = read_jsonl(jsonl(lines), context_dim=32)
    assert chunk.arm_names == tuple(str(k) for k in range(50))
    assert chunk.arms.tolist() == [0, 1, 0, 1]
    assert chunk.eligible[0, :3].tolist() == [True, True, False] and not chunk.eligible[0, 3:].any()
    assert chunk.probabilities is not None and chunk.probabilities[1, :3].tolist() == [
        0.1,
        0.9,
        0.0,
    ]
    assert chunk.contexts is not None and chunk.contexts.shape == (4, 50, 32)
    context = lines[1]["context"]
    pairs = [(a["id"], a["features"]) for a in context["actions"]]
    expected = action_contexts(context["contextFeatures"], pairs, 32)
    np.testing.assert_array_equal(chunk.contexts[1, :3], expected)
    assert not chunk.contexts[1, 3:].any()


def test_one_slot_of_a_multislot_log_can_be_read_alone() -> None:
    hero: dict[str, Any] = {"id": "hero", "features": [{"size": "L"}]}
    side: dict[str, Any] = {"id": "side", "features": [{"size": "S"}]}
    lines = [personalizer_record(i, hero if i % 2 else side) for i in range(6)]
    (chunk,) = read_jsonl(jsonl(lines), context_dim=16, slot="hero")
    assert chunk.event_ids.tolist() == ["p1", "p3", "p5"]
    assert chunk.contexts is not None
    pairs = [(a["id"], a["features"]) for a in lines[1]["context"]["actions"]]
    slotted = action_contexts(lines[1]["context"]["contextFeatures"], pairs, 16, hero["features"])
    np.testing.assert_array_equal(chunk.contexts[0, :3], slotted)


def test_personalizer_logs_need_the_context_dim_and_positions_as_arms() -> None:
    with pytest.raises(LogFormatError, match="context_dim"):
        list(read_jsonl(jsonl([personalizer_record(0)])))
    with pytest.raises(LogFormatError, match="positions"):
        list(read_jsonl(jsonl([personalizer_record(0)]), arm_names=["x", "y", "z"], context_dim=8))


def test_slots_and_arm_columns_are_columns_of_the_log_and_of_its_parquet_form(
    tmp_path: Path,
) -> None:
    """A decision's slot (``slot``, or the service's ``slot_id``) and the arm columns asked for
    (a mapping by arm or a list in the arms' order) are read as columns, kept by the Parquet
    form with the log's summary; ISO timestamps are seconds."""
    records = [
        record(
            i,
            **({"slot": ["top", "side"][i % 2]} if i % 3 else {"slot_id": "side"}),
            theirs={"a": 0.2, "b": 0.3, "c": 0.5} if i % 2 else [0.6, 0.3, 0.1],
        )
        for i in range(12)
    ]
    records[4]["timestamp"] = "2025-12-06T10:46:40+00:00"
    (chunk,) = read_jsonl(jsonl(records), arm_columns=["theirs"])
    assert chunk.slot_names == ("side", "top")  # in the order they were met
    expected = ["side" if i % 3 == 0 or i % 2 else "top" for i in range(12)]
    assert chunk.slots is not None
    assert [chunk.slot_names[k] for k in chunk.slots] == expected
    assert chunk.arm_columns["theirs"][1].tolist() == [0.2, 0.3, 0.5]
    assert chunk.arm_columns["theirs"][0].tolist() == [0.6, 0.3, 0.1]
    assert chunk.timestamps[4] == 1_765_018_000.0
    path = tmp_path / "slots.parquet"
    write_parquet(read_jsonl(jsonl(records), arm_columns=["theirs"], chunk_size=5), path)
    back = concat(read_parquet(path, chunk_size=4))
    assert back.slot_names == chunk.slot_names
    np.testing.assert_array_equal(back.slots, chunk.slots)
    np.testing.assert_array_equal(back.arm_columns["theirs"], chunk.arm_columns["theirs"])
    summary = read_summary(path)
    assert summary.slot_names == ("side", "top") and summary.slot_counts == (8, 4)
    assert summary.events == 12 and summary.arm_columns == ("theirs",)
    assert summary.first_timestamp == 1765000000.0 and summary.last_timestamp == 1765018000.0
    with pytest.raises(LogFormatError, match="line 1: no arm column 'missing'"):
        list(read_jsonl(jsonl(records), arm_columns=["missing"]))


def test_a_chunk_in_blocks_keeps_its_skipped_count_once() -> None:
    records = [record(i) for i in range(10)]
    records[3] = record(3, reward=None, reward_status="pending")
    (chunk,) = read_jsonl(jsonl(records))
    pieces = list(blocks(chunk, 4))
    assert [len(p) for p in pieces] == [4, 4, 1] and [p.skipped for p in pieces] == [1, 0, 0]
    assert concat(pieces).event_ids.tolist() == chunk.event_ids.tolist()
