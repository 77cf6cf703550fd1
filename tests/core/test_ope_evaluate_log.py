"""``evaluate_log``, the one call behind ``sdm evaluate`` and the service's evaluate endpoint, on
a log as a new user brings it: another system's policy as a distribution per event (from Python,
a column of the log, a side file), slots, baselines, a time range, a saved trained policy, one
parse per log (and ``sdm log convert``), and errors that name what is wrong."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import tomllib
from datetime import UTC, datetime
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from sdm_core.cli import app
from sdm_core.learner import Transition
from sdm_core.ope import evaluate_log
from sdm_core.ope.cache import PerEvent
from sdm_core.ope.evaluate import CandidateInput, Progress
from sdm_core.ope.logs import read_parquet, read_summary
from sdm_core.ope.targets import FixedDistribution
from sdm_core.policies import make_policy, policy_from_dict
from tests.servers import REPO

ARMS = ["a", "b", "c"]
SLOTS = ["top", "middle", "bottom"]
EVENTS = 1800
T0 = 1_765_000_000.0


def their_policy(x: np.ndarray) -> np.ndarray:
    """Another system's distribution over the arms for a visitor: a softmax of its features."""
    scores = x[:, :3] * np.array([2.0, 1.0, -1.0])
    e = np.exp(scores - scores.max(axis=1, keepdims=True))
    result: np.ndarray = e / e.sum(axis=1, keepdims=True)
    return result


def write_log(path: Path, events: int = EVENTS, pending_every: int = 13) -> dict[str, Any]:
    """A JSON-lines log as the service exports it, logged uniformly at random over 3 arms in 3
    slots, with ``their_policy`` logged beside each decision; every ``pending_every``-th
    decision has no reward yet. Returns what a test needs: the rewarded events' distributions,
    ids, slots, timestamps and rewards."""
    rng = np.random.default_rng(0)
    x = rng.normal(size=(events, 4))
    theirs = their_policy(x)
    kept: dict[str, list[Any]] = {"pi": [], "ids": [], "slots": [], "t": [], "r": [], "a": []}
    lines = []
    for i in range(events):
        arm = int(rng.integers(3))
        slot = SLOTS[i % 3]
        mean = 0.2 + 0.2 * arm * (x[i, 0] > 0) + 0.1 * SLOTS.index(slot)
        pending = i % pending_every == 5
        reward = None if pending else float(rng.random() < mean)
        record = {
            "event_id": f"e{i}",
            "timestamp": T0 + 60.0 * i,
            "arm": ARMS[arm],
            "propensity": 1 / 3,
            "probabilities": dict.fromkeys(ARMS, 1 / 3),
            "context": x[i].tolist(),
            "excluded_arms": [],
            "slot": slot,
            "reward": reward,
            "reward_status": "pending" if pending else "accepted",
            "their_policy": dict(zip(ARMS, theirs[i].tolist(), strict=True)),
        }
        lines.append(json.dumps(record))
        if not pending:
            for key, value in zip(
                kept, (theirs[i], f"e{i}", slot, T0 + 60.0 * i, reward, arm), strict=True
            ):
                kept[key].append(value)
    path.write_text("\n".join(lines) + "\n")
    return {**kept, "pi": np.array(kept["pi"])}


@pytest.fixture(scope="module")
def logged(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    path = tmp_path_factory.mktemp("log") / "events.jsonl"
    return path, write_log(path)


def side_file(path: Path, kept: dict[str, Any], every_event: list[str] | None = None) -> Path:
    """Their distributions as a side file, one line per event id (``every_event``: also for
    ids the log skips, with a made-up distribution)."""
    rows = dict(zip(kept["ids"], kept["pi"].tolist(), strict=True))
    lines = []
    for event_id in every_event or kept["ids"]:
        values = rows.get(event_id, [1.0, 0.0, 0.0])
        lines.append(json.dumps({"event_id": event_id, "probabilities": values}))
    path.write_text("\n".join(lines) + "\n")
    return path


def run_cli(*args: str) -> Any:
    result = CliRunner().invoke(app, [*args, "--no-progress"])
    assert result.exit_code == 0, result.output
    return result


ESTIMATORS = ["ips", "snips", "dm", "dr", "sndr", "switch_dr", "dr_os", "clipped_ips", "replay"]


def test_a_fixed_distribution_gives_the_same_figures_every_way_it_is_given(
    logged: tuple[Path, dict[str, Any]], tmp_path: Path
) -> None:
    """Another system's policy, given as its distribution for every event: from Python (an
    array over the rewarded events in order, or a mapping by event id), as a column of the log,
    as a side file (which may list events the log skips), and from ``sdm evaluate`` with the
    column or the side file: the same figures, to the last bit."""
    path, kept = logged
    ids = [f"e{i}" for i in range(EVENTS)]
    side = side_file(tmp_path / "theirs.jsonl", kept, every_event=ids)
    forms: dict[str, Any] = {
        "array": FixedDistribution("theirs", kept["pi"]),
        "mapping": FixedDistribution(
            "theirs", dict(zip(kept["ids"], kept["pi"].tolist(), strict=True))
        ),
        "column": "column:their_policy,label=theirs",
        "side file": f"file:{side},label=theirs",
    }
    documents = {}
    for form, candidate in forms.items():
        evaluation = evaluate_log(path, [candidate], ESTIMATORS, bootstrap=100, seed=4)
        documents[form] = evaluation.to_dict()["candidates"]
    for option in ("column:their_policy,label=theirs", f"file:{side},label=theirs"):
        out = tmp_path / "cli.json"
        run_cli(
            "evaluate", "--log", str(path), "--candidate", option, "--json", str(out),
            "--estimators", ",".join(ESTIMATORS), "--bootstrap", "100", "--seed", "4",
        )  # fmt: skip
        documents[f"sdm evaluate {option.partition(':')[0]}"] = json.loads(out.read_text())[
            "candidates"
        ]
    first = documents["array"]
    for form, document in documents.items():
        assert document == first, form
    (report,) = first
    assert report["label"] == "theirs" and not report["learning"]
    assert report["estimates"]["ips"]["n"] == len(kept["ids"])
    # IPS is its formula on the rewarded events: uniform logging over 3 arms
    pi_a = kept["pi"][np.arange(len(kept["ids"])), kept["a"]]
    assert report["estimates"]["ips"]["value"] == pytest.approx(
        np.mean(3 * pi_a * np.array(kept["r"])), rel=1e-12
    )


def test_a_log_with_slots_gives_overall_and_per_slot_figures(
    logged: tuple[Path, dict[str, Any]], tmp_path: Path
) -> None:
    """Slots are a field of the log (kept by its Parquet form): the figures of the whole log and
    of each slot, each slot's the same as evaluating that slot alone; a distribution per slot,
    (events, arms, slots) from Python, takes each event's slot's."""
    path, kept = logged
    per_slot = np.zeros((len(kept["ids"]), 3, 3))
    for k, slot in enumerate(SLOTS):  # the last slot gets the arm-reversed distribution
        per_slot[:, :, k] = kept["pi"][:, ::-1] if slot == "bottom" else kept["pi"]
    candidates: list[CandidateInput] = [FixedDistribution("per slot", per_slot), "ucb"]
    evaluation = evaluate_log(path, candidates, ["ips", "dr", "replay"], bootstrap=50)
    document = evaluation.to_dict()
    assert set(document["slots"]) == set(SLOTS)
    counts = {slot: kept["slots"].count(slot) for slot in SLOTS}
    assert document["log"]["slots"] == counts
    assert document["events"] == sum(counts.values())
    parquet = tmp_path / "events.parquet"
    run_cli("log", "convert", str(path), str(parquet))
    for slot in SLOTS:
        figures = document["slots"][slot]
        assert figures["events"] == counts[slot]
        alone = evaluate_log(parquet, candidates, ["ips", "dr", "replay"], bootstrap=50, slot=slot)
        assert alone.to_dict()["candidates"] == figures["candidates"], slot
        assert alone.to_dict()["baselines"] == figures["baselines"], slot
        rows = np.array(kept["slots"]) == slot
        pi = kept["pi"][:, ::-1] if slot == "bottom" else kept["pi"]
        pi_a = pi[np.arange(len(rows)), kept["a"]][rows]
        by_label = {c["label"]: c for c in figures["candidates"]}
        ips = by_label["per slot"]["estimates"]["ips"]["value"]
        assert ips == pytest.approx(np.mean(3 * pi_a * np.array(kept["r"])[rows]), rel=1e-12)


def test_decisions_of_no_slot_count_overall_and_in_no_slots_figures(tmp_path: Path) -> None:
    """A Personalizer loop serving both rank (no slot) and multi-slot rank logs both kinds in
    one log, the slot's name in ``slot_id`` when ``slot`` holds its features: the slotted
    decisions come first here; those of no slot count in the overall figures only."""
    path = tmp_path / "mixed.jsonl"
    kept = write_log(path)
    lines = path.read_text().splitlines()
    mixed = []
    for i, line in enumerate(lines):
        record = json.loads(line)
        slot = record.pop("slot")
        if i < len(lines) // 2:  # the first half: multi-slot rank ("top" has features)
            top = {"slot": {"features": [{"size": "L"}]}, "slot_id": slot}
            record |= top if slot == "top" else {"slot": slot}
        mixed.append(json.dumps(record))
    path.write_text("\n".join(mixed) + "\n")
    rewarded_ids = set(kept["ids"])
    half = {f"e{i}" for i in range(len(lines) // 2)}
    expected = {
        slot: sum(
            1 for e, s in zip(kept["ids"], kept["slots"], strict=True) if s == slot and e in half
        )
        for slot in SLOTS
    }
    document = evaluate_log(path, ["ucb"], ["ips"], bootstrap=0).to_dict()
    assert document["log"]["slots"] == expected
    assert document["events"] == len(rewarded_ids)  # every rewarded decision, slot or not
    assert {slot: document["slots"][slot]["events"] for slot in SLOTS} == expected


def test_every_report_has_the_logging_policy_and_baselines(
    logged: tuple[Path, dict[str, Any]],
) -> None:
    """The logging policy's observed value is the mean reward; the uniform-random baseline on a
    uniformly random log has every weight 1 (its IPS is the mean reward too); the always-b
    baseline's IPS is 3 times the rewards of the events that showed b, over all events."""
    path, kept = logged
    evaluation = evaluate_log(path, ["ucb"], ["ips", "dr"], baseline_arm="b", bootstrap=20)
    figures = evaluation.figures
    r, a = np.array(kept["r"]), np.array(kept["a"])
    assert figures.logging_policy.value == pytest.approx(r.mean(), rel=1e-12)
    low, high = figures.logging_policy.normal_ci
    assert low < r.mean() < high and figures.logging_policy.n == len(r)
    uniform, always_b = figures.baselines
    assert (uniform.label, always_b.label) == ("uniform random", "always b")
    assert uniform.estimates["ips"].value == pytest.approx(r.mean(), rel=1e-12)
    assert always_b.estimates["ips"].value == pytest.approx(np.mean(3 * (a == 1) * r), rel=1e-12)
    document = evaluation.to_dict()
    assert [b["label"] for b in document["baselines"]] == ["uniform random", "always b"]
    assert document["logging_policy"]["estimator"] == "observed"


def test_a_report_can_be_restricted_to_a_time_range(
    logged: tuple[Path, dict[str, Any]], tmp_path: Path
) -> None:
    """``since``/``until`` keep the events of that range: the figures are those of a log of
    just those events, from Python and from ``sdm evaluate`` (ISO dates, UTC)."""
    path, kept = logged
    since, until = T0 + 60.0 * 300, T0 + 60.0 * 1200
    evaluation = evaluate_log(path, ["linucb", "ucb"], since=since, until=until, bootstrap=30)
    inside = [since <= t < until for t in kept["t"]]
    assert evaluation.figures.events == sum(inside)
    lines = path.read_text().splitlines()
    cut = tmp_path / "range.jsonl"
    cut.write_text("\n".join(lines[300:1200]) + "\n")
    alone = evaluate_log(cut, ["linucb", "ucb"], bootstrap=30)
    assert evaluation.to_dict()["candidates"] == alone.to_dict()["candidates"]
    assert evaluation.to_dict()["logging_policy"] == alone.to_dict()["logging_policy"]
    out = tmp_path / "range.json"
    run_cli(
        "evaluate", "--log", str(path), "-c", "linucb", "-c", "ucb", "--bootstrap", "30",
        "--since", "2025-12-06T10:46:40", "--until", str(until), "--json", str(out),
    )  # fmt: skip
    assert since == datetime(2025, 12, 6, 10, 46, 40, tzinfo=UTC).timestamp()
    assert json.loads(out.read_text())["candidates"] == alone.to_dict()["candidates"]


def test_a_saved_trained_policy_is_a_candidate(
    logged: tuple[Path, dict[str, Any]], tmp_path: Path
) -> None:
    """A policy trained elsewhere and saved as the JSON of its ``to_dict()`` (what
    ``policy_from_dict`` loads) gives the figures of the policy itself."""
    path, _ = logged
    policy = make_policy("linucb", n_arms=3, context_dim=4, alpha=0.3, exploration=0.1)
    rng = np.random.default_rng(8)
    for _ in range(300):
        x = rng.normal(size=4)
        arm = int(rng.integers(3))
        policy.learn(Transition(x, arm, float(rng.random() < 0.2 + 0.2 * arm * (x[0] > 0))))
    saved = tmp_path / "trained.json"
    saved.write_text(json.dumps(policy.to_dict()))
    loaded = policy_from_dict(json.loads(saved.read_text()))
    by_file = evaluate_log(path, [str(saved)], bootstrap=20).candidates[0]
    by_object = evaluate_log(path, [loaded], bootstrap=20).candidates[0]
    assert by_file.label == "trained" and not by_file.learning
    assert {k: e.to_dict() for k, e in by_file.estimates.items()} == {
        k: e.to_dict() for k, e in by_object.estimates.items()
    }


class Stages(Progress):
    def __init__(self) -> None:
        self.stages: list[tuple[str, int | None, int]] = []

    def stage(self, description: str, events: int | None) -> None:
        self.stages.append((description, events, 0))

    def advance(self, events: int) -> None:
        description, total, done = self.stages[-1]
        self.stages[-1] = (description, total, done + events)


def test_a_log_is_parsed_once_and_every_pass_reads_its_cache(
    logged: tuple[Path, dict[str, Any]],
) -> None:
    """Two candidates with IPS, SNIPS, DR and replay on a JSON-lines log: the log is read once
    (into its Parquet cache), then two passes read the cache, every candidate in the same pass:
    one fits the reward model, one estimates; then the same two for each slot's events."""
    path, kept = logged
    stages = Stages()
    evaluate_log(path, ["linucb", "ucb"], ["ips", "snips", "dr", "replay"], progress=stages)
    n = len(kept["ids"])
    passes = [
        "fitting the reward model (ridge, per_arm)",
        "estimating 3 policies",  # the uniform baseline and the two candidates
    ]
    expected: list[tuple[str, int | None, int]] = [("reading the log", None, n)]
    by_slot = sorted((-kept["slots"].count(slot), slot) for slot in SLOTS)  # most frequent first
    for events in [n, *(-count for count, _ in by_slot)]:
        expected += [(description, events, events) for description in passes]
    assert stages.stages == expected


def test_reading_a_log_imports_river_only_to_hash(tmp_path: Path) -> None:
    """River (2 s to import) is needed only to hash dict contexts or Personalizer features."""
    plain = tmp_path / "plain.jsonl"
    write_log(plain, events=30)
    hashed = tmp_path / "hashed.jsonl"
    record = json.loads(plain.read_text().splitlines()[0])
    hashed.write_text(json.dumps({**record, "context": {"country": "fr", "age": 31}}) + "\n")
    script = f"""
import sys
import sdm_core.ope.logs as logs
from sdm_core.ope import cache
list(logs.read_jsonl({str(plain)!r}))
assert "river" not in sys.modules, "read a plain log"
list(logs.read_jsonl({str(hashed)!r}, context_dim=8))
assert "river" in sys.modules, "hashed"
"""
    subprocess.run([sys.executable, "-c", script], check=True)


def test_sdm_log_convert_writes_the_parquet_form_every_pass_reads(
    logged: tuple[Path, dict[str, Any]], tmp_path: Path
) -> None:
    path, kept = logged
    side = side_file(tmp_path / "theirs.jsonl", kept)
    parquet = tmp_path / "events.parquet"
    result = run_cli(
        "log", "convert", str(path), str(parquet), "--arm-column", "their_policy",
        "--join", f"joined={side}",
    )  # fmt: skip
    skipped = EVENTS - len(kept["ids"])
    assert f"{len(kept['ids']):,} events ({skipped:,} without a learned reward" in result.output
    summary = read_summary(parquet)
    assert summary.slot_names == tuple(SLOTS) and set(summary.arm_columns) == {
        "their_policy",
        "joined",
    }
    (chunk,) = read_parquet(parquet, chunk_size=10_000)
    np.testing.assert_array_equal(chunk.arm_columns["joined"], kept["pi"])
    np.testing.assert_allclose(chunk.arm_columns["their_policy"], kept["pi"], rtol=1e-15)
    from_json = evaluate_log(path, ["column:their_policy", "linucb"], bootstrap=20)
    from_parquet = evaluate_log(parquet, ["column:their_policy", "linucb"], bootstrap=20)
    assert from_json.to_dict() == from_parquet.to_dict()
    # the side file joined at conversion is the column logged with the decisions
    joined = evaluate_log(parquet, ["column:joined,label=theirs"], bootstrap=20)
    logged_column = evaluate_log(parquet, ["column:their_policy,label=theirs"], bootstrap=20)
    assert joined.to_dict()["candidates"] == logged_column.to_dict()["candidates"]


def test_sdm_log_convert_is_a_command_of_the_installed_sdm() -> None:
    """``log`` is one of the package's ``sdm.commands`` entry points (what an installed ``sdm``
    lists), a group whose subcommand is ``convert``."""
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    assert project["entry-points"]["sdm.commands"]["log"] == "sdm_core.ope.cli:log_app"
    listed = CliRunner().invoke(app, ["--help"])
    assert listed.exit_code == 0 and "log" in listed.output
    result = CliRunner().invoke(app, ["log", "convert", "--help"])
    assert result.exit_code == 0 and "--arm-column" in result.output


@pytest.mark.parametrize(
    ("arguments", "message"),
    [
        (["--estimators", "ips,switch_dr:lambda=big"], "lambda must be a number or auto"),
        (["--estimators", "ips,pdis"], r"\['pdis'\] apply to logs of sessions"),
        (["--baseline-arm", "z"], "baseline arm 'z' is not an arm of the log"),
        (["--since", "yesterday"], "--since 'yesterday' is neither seconds"),
        (["--slot", "left"], "slot 'left' is not in the log; its slots"),
        (["--reward-model", "forest"], "--reward-model must be one of ridge, logistic"),
        (["--candidate", "column:nope"], "no arm column 'nope'"),
        (["--candidate", "file:/no/such.jsonl"], "no side file '/no/such.jsonl'"),
        (["--candidate", "ucb", "--candidate", "ucb"], "labels must be distinct"),
        (["--since", "2030-01-01"], "no decision with a learned reward in the events asked for"),
    ],
)
def test_bad_options_get_a_message_naming_them(
    logged: tuple[Path, dict[str, Any]], arguments: list[str], message: str
) -> None:
    path, _ = logged
    given = ["--candidate", "ucb"] if "--candidate" not in arguments else []
    result = CliRunner().invoke(
        app, ["evaluate", "--log", str(path), *given, *arguments, "--no-progress"]
    )
    assert result.exit_code == 2, result.output
    assert re.search(message, result.output), result.output


def test_values_from_outside_the_log_must_fit_it(
    logged: tuple[Path, dict[str, Any]], tmp_path: Path
) -> None:
    path, kept = logged
    with pytest.raises(ValueError, match=r"target:short: the array has 10 rows, fewer than"):
        evaluate_log(path, [FixedDistribution("short", kept["pi"][:10])])
    longer = np.vstack([kept["pi"], kept["pi"][:5]])
    rows = len(kept["ids"])
    with pytest.raises(ValueError, match=rf"has {rows + 5} rows but the log {rows} events"):
        evaluate_log(path, [FixedDistribution("long", longer)])
    with pytest.raises(ValueError, match=r"target:gaps: no values for event 'e0'"):
        evaluate_log(path, [FixedDistribution("gaps", {"e1": [1.0, 0.0, 0.0]})])
    reversed_side = tmp_path / "reversed.jsonl"
    lines = side_file(tmp_path / "side.jsonl", kept).read_text().splitlines()
    reversed_side.write_text("\n".join(lines[::-1]) + "\n")
    with pytest.raises(ValueError, match=r"no line for event 'e1'.*in the log's order"):
        evaluate_log(path, [f"file:{reversed_side}"])
    bad = np.array(kept["pi"])
    bad[7] = [0.5, 0.6, 0.0]
    event = kept["ids"][7]  # the 8th event with a reward
    with pytest.raises(ValueError, match=f"sum to 1 over the arms; for event '{event}'"):
        evaluate_log(path, [FixedDistribution("bad", bad)], ["ips"])
    with pytest.raises(ValueError, match="exactly one of"):
        PerEvent(column="x", file=tmp_path)
