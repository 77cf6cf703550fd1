"""``sdm loadtest``: the report's parsing, oracle and check on small inputs, and real runs.

The slow tests run the whole load test (the service, Locust with 50 simulated users, the report)
for 30 seconds on the embedded Redis and on a separate redis-server, and hold the report to what
a reader relies on: every route measured without errors, learning visible against the oracle,
and THE CHECK (no reward lost) passing with every mechanism it checks exercised.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from typer.testing import CliRunner

from loadtests.check import Check, check_policy
from loadtests.locust_stats import read_history, read_stats
from loadtests.oracle import q_policy_values, session_references
from loadtests.report import build_report, write_report
from loadtests.runner import LoadtestOptions, run_loadtest
from loadtests.scenario import BANDITS, SESSIONS
from loadtests.tally import ClientView, PolicyTally, read_tallies, write_tallies
from sdm_core import dp
from sdm_core.cli import app
from sdm_core.envs import LandingPageMDP
from tests.servers import RedisServer

PNG_SIGNATURE = b"\x89PNG\r\n\x1a\n"
STATS_HEADER = (
    "Type,Name,Request Count,Failure Count,Median Response Time,Average Response Time,"
    "Min Response Time,Max Response Time,Average Content Size,Requests/s,Failures/s,"
    "50%,66%,75%,80%,90%,95%,98%,99%,99.9%,99.99%,100%"
)
HISTORY_HEADER = (
    "Timestamp,User Count,Type,Name,Requests/s,Failures/s,50%,66%,75%,80%,90%,95%,98%,99%,"
    "99.9%,99.99%,100%,Total Request Count,Total Failure Count,Total Median Response Time,"
    "Total Average Response Time,Total Min Response Time,Total Max Response Time,"
    "Total Average Content Size"
)


def write_locust_csvs(out: Path) -> None:
    """Locust's three CSV files for two routes, as ``--csv --csv-full-history`` writes them."""
    (out / "locust_stats.csv").write_text(
        STATS_HEADER
        + "\nPOST,decide linucb,100,1,4,5.5,1.0,40.0,200,10.0,0.1,4,5,6,7,9,12,20,30,40,40,40"
        + "\nPOST,rewards linucb,90,2,3,4.0,1.0,30.0,50,9.0,0.0,3,4,5,5,8,10,15,25,30,30,30"
        + "\n,Aggregated,190,3,3,4.8,1.0,40.0,130,19.0,0.1,3,4,5,6,8,11,18,28,40,40,40\n"
    )
    rows = [
        "1000,0,,Aggregated,0.0,0.0,N/A,N/A,N/A,N/A,N/A,N/A,N/A,N/A,N/A,N/A,N/A,0,0,0,0,0,0,0",
        "1001,5,POST,decide linucb,9.0,0.0,4,5,6,7,9,12,20,30,40,40,40,50,0,4,5,1,40,200",
        "1002,5,POST,decide linucb,11.0,0.0,5,5,6,7,9,14,20,30,40,40,40,100,1,4,5,1,40,200",
        "1002,5,,Aggregated,19.0,0.1,3,4,5,6,8,11,18,28,40,40,40,190,1,3,4,1,40,130",
    ]
    (out / "locust_stats_history.csv").write_text(HISTORY_HEADER + "\n" + "\n".join(rows) + "\n")
    (out / "locust_failures.csv").write_text(
        'Method,Name,Error,Occurrences\nPOST,decide linucb,"HTTP 503: busy",1\n'
        'POST,rewards linucb,"CatchResponseError(""no answer: HTTPConnectionClosed('
        '\'connection closed.\')"")",2\n'
    )


def bandit_tally() -> tuple[PolicyTally, dict[str, Any]]:
    """A tally of 4 decisions (accepted, accepted then duplicate, never, late) and the stats a
    correct server reports for them (default reward 0)."""
    tally = PolicyTally(name="lt-linucb", algorithm="linucb", n_arms=2)
    for t, (arm, reward) in enumerate([(0, 1.0), (1, 1.0), (1, 0.0), (0, 1.0)]):
        tally.decided(arm)
        tally.record(t=100.0 - t, chosen=0.2, best=0.5, uniform=0.3, expected=0.25, reward=reward)
    tally.answered(0, 1.0, "accepted")
    tally.answered(1, 1.0, "accepted")
    tally.answered(1, 1.0, "duplicate", repeat=True)
    tally.never += 1  # the third decision
    tally.answered(0, 1.0, "late")
    stats = {
        "decisions": 4,
        "pending": 0,
        "arms": {"a": {"n": 2.0, "reward_sum": 1.0}, "b": {"n": 2.0, "reward_sum": 1.0}},
        "rewards": {"accepted": 2, "duplicate": 1, "late": 1, "unknown": 0, "defaulted": 2},
    }
    return tally, stats


def failed(checks: list[Check]) -> set[str]:
    return {check.quantity for check in checks if not check.ok}


def test_the_check_passes_on_equal_counts_and_names_each_mismatch() -> None:
    tally, stats = bandit_tally()
    assert failed(check_policy("linucb", tally, stats)) == set()

    stats["rewards"]["accepted"] = 3  # one reward learned that no client saw accepted
    stats["arms"]["a"]["n"] = 3.0
    assert failed(check_policy("linucb", tally, stats)) == {
        "rewards accepted",
        "learned n = decisions",
        "learned n[a]",
    }
    _, stats = bandit_tally()
    stats["arms"]["b"]["reward_sum"] = 2.0  # the duplicate learned twice
    stats["pending"] = 1
    assert failed(check_policy("linucb", tally, stats)) == {
        "learned reward_sum[b]",
        "pending at the end",
    }


def test_a_reward_lost_in_transport_widens_the_range_by_exactly_one() -> None:
    tally, stats = bandit_tally()
    tally.decided(1)
    tally.answered(1, 1.0, "error", failed=1)  # the server may or may not have learned it
    stats["decisions"] = 5
    stats["arms"]["b"]["n"] = 3.0
    for learned in (False, True):
        stats["rewards"]["accepted"] = 3 if learned else 2
        stats["rewards"]["defaulted"] = 2 if learned else 3
        stats["arms"]["b"]["reward_sum"] = 2.0 if learned else 1.0
        assert failed(check_policy("linucb", tally, stats)) == set()
    stats["rewards"]["accepted"] = 4
    assert "rewards accepted" in failed(check_policy("linucb", tally, stats))


def test_session_counts_are_checked() -> None:
    tally = PolicyTally(name="lt-q", algorithm="qlearning", n_arms=1)
    for _ in range(3):
        tally.decided(0)
    tally.sessions.update(started=2, done=1, abandoned=1)
    tally.answered(0, 5.0, "accepted")
    tally.answered(0, 0.0, "accepted")
    stats: dict[str, Any] = {
        "decisions": 3,
        "pending": 0,
        "arms": {"offer": {"n": 3.0, "reward_sum": 5.0}},
        "rewards": {"accepted": 2, "duplicate": 0, "late": 0, "unknown": 0, "defaulted": 1},
        "sessions": {"started": 2, "done": 1, "abandoned": 1},
    }
    assert failed(check_policy(SESSIONS, tally, stats)) == set()
    stats["sessions"]["done"] = 2
    assert failed(check_policy(SESSIONS, tally, stats)) == {"sessions done"}


def test_tallies_of_several_processes_merge_and_sort_by_time(tmp_path: Path) -> None:
    first, _ = bandit_tally()
    second, _ = bandit_tally()
    write_tallies(tmp_path / "tally-1.json", {"linucb": first})
    write_tallies(tmp_path / "tally-2.json", {"linucb": second}, killed=1)
    view = read_tallies(sorted(tmp_path.glob("tally-*.json")))
    merged = view.policies["linucb"]
    assert (view.processes, view.killed) == (2, 1)
    assert merged.decisions == 8 and merged.answers["accepted"] == 4
    assert merged.arm_decisions == [4, 4] and merged.arm_reward_sum == [2.0, 2.0]
    assert merged.series["t"] == sorted(merged.series["t"]) and len(merged.series["t"]) == 8


def test_read_stats_and_history(tmp_path: Path) -> None:
    write_locust_csvs(tmp_path)
    routes, total = read_stats(tmp_path / "locust_stats.csv")
    assert [route.name for route in routes] == ["decide linucb", "rewards linucb"]
    decide = routes[0]
    assert (decide.requests, decide.failures, decide.p50_ms, decide.p95_ms, decide.p99_ms) == (
        100,
        1,
        4.0,
        12.0,
        30.0,
    )
    assert total is not None and total.requests == 190 and total.error_rate == 3 / 190
    history = read_history(tmp_path / "locust_stats_history.csv")
    assert history["decide linucb"].p95_ms == [12.0, 14.0]
    assert history["Aggregated"].p50_ms == [None, 3.0]  # N/A before the first request


def test_learned_q_values_against_the_exact_references() -> None:
    references = session_references()
    assert round(references["optimum"], 3) == 11.331 and round(references["myopic"], 3) == 7.771
    model = LandingPageMDP().model()
    before = np.zeros_like(model.R)  # every Q is 0: ties split evenly, the uniform policy
    greedy, behaviour = q_policy_values(before, exploration=0.2)
    assert greedy == pytest.approx(references["uniform"]) == pytest.approx(behaviour)
    V = dp.value_iteration(model.P, model.R, gamma=1.0).V
    greedy, behaviour = q_policy_values(dp.q_values(model.P, model.R, V, 1.0), exploration=0.2)
    assert greedy == pytest.approx(references["optimum"], abs=1e-6)
    assert references["uniform"] < behaviour < greedy


def test_the_report_of_a_synthetic_run_has_its_tables_and_plots(tmp_path: Path) -> None:
    write_locust_csvs(tmp_path)
    tally, stats = bandit_tally()
    clients = ClientView({"linucb": tally}, processes=1, killed=0)
    run = {
        "started_at": "now",
        "target": "a test",
        "users": 5,
        "spawn_rate": 5,
        "duration": 2.0,
        "locust_processes": 1,
        "cpus": 2,
        "policies": {"linucb": "lt-linucb"},
        "reward_wait": 5.0,
    }
    cpu = {"window_seconds": 2.0, "requests": 190, "components": {}, "busiest": None}
    report = build_report(run, tmp_path, clients, {"linucb": stats}, cpu, [], {})
    assert report["passed"] and all(check["ok"] for check in report["check"])
    files = write_report(report, clients, tmp_path)
    for path in files:
        assert path.exists() and path.stat().st_size > 0
        if path.suffix == ".png":
            assert path.read_bytes()[:8] == PNG_SIGNATURE
    text = (tmp_path / "report.md").read_text()
    # Attempts without an answer are their own column, apart from the HTTP errors.
    assert "# sdm load test: PASS" in text and "| decide linucb | 100 | 0 | 1 |" in text
    assert "| rewards linucb | 90 | 2 | 0 |" in text and "| **total** | 190 | 2 | 1 |" in text
    assert (report["total"]["no_answer"], report["total"]["errors"]) == (2, 1)
    assert "HTTP 503: busy" in text and "2 arms equal" in text
    assert json.loads((tmp_path / "report.json").read_text())["learning"]["linucb"][
        "cumulative_regret"
    ] == pytest.approx(4 * 0.3)

    tally.unanswered = 1  # a request that none of its attempts got an answer for
    report = build_report(run, tmp_path, clients, {"linucb": stats}, cpu, [], {})
    assert not report["passed"]
    assert report["problems"] == ["1 requests got no answer on any attempt"]
    tally.unanswered = 0

    stats["rewards"]["duplicate"] = 2
    report = build_report(run, tmp_path, clients, {"linucb": stats}, cpu, [], {})
    assert not report["passed"]
    assert "**1 / 2 FAIL**" in write_report(report, clients, tmp_path)[0].read_text()


def test_bad_options_exit_2_naming_the_option(tmp_path: Path) -> None:
    for args, option in (
        (["--users", "0"], "--users"),
        (["--host", "localhost:8000"], "--host"),
        (["--host", "http://127.0.0.1:1", "--workers", "2"], "--workers"),
    ):
        result = CliRunner().invoke(app, ["loadtest", *args, "--out", str(tmp_path)])
        assert result.exit_code == 2, result.output
        assert option in result.output


# -- real runs ----------------------------------------------------------------------------------

ROUTES = {f"{route} {key}" for route in ("decide", "rewards") for key in (*BANDITS, SESSIONS)}


def assert_sound_report(out: Path, report: dict[str, Any]) -> None:
    for name in (
        "report.md",
        "report.json",
        "report.html",
        "latency.png",
        "regret.png",
        "returns.png",
    ):
        assert (out / name).stat().st_size > 0, name
    for name in ("latency.png", "regret.png", "returns.png"):
        assert (out / name).read_bytes()[:8] == PNG_SIGNATURE
    assert json.loads((out / "report.json").read_text())["passed"] is report["passed"]

    # THE CHECK passes, and every mechanism it checks happened.
    assert report["problems"] == []
    assert [c for c in report["check"] if not c["ok"]] == []
    assert report["passed"] and "# sdm load test: PASS" in (out / "report.md").read_text()
    for key in (*BANDITS, SESSIONS):
        server = report["server"][key]
        assert server["pending"] == 0
        assert server["rewards"]["accepted"] > 100
        assert server["rewards"]["duplicate"] > 0 and server["rewards"]["defaulted"] > 0
    assert report["server"][SESSIONS]["sessions"]["abandoned"] > 0

    # Every route measured. Errors: none, or a few 503s (Redis slower than the service's
    # timeout on a busy machine) that the users retried with success, as the API allows.
    assert report["failed_for_good"] == 0
    # No request left without any HTTP answer: the service's keep-alive outlasts the users'
    # idle connections, and no worker stalls near the users' 10 s timeout.
    assert report["no_answer"] == 0, report["failures"]
    assert report["total"]["error_rate"] <= 0.005, report["failures"]
    assert report["retried"] == report["total"]["failures"]
    assert all("HTTP 503" in failure["error"] for failure in report["failures"])
    assert {route["name"] for route in report["routes"]} == ROUTES
    for route in report["routes"]:
        assert route["requests"] > 100 and route["requests_per_second"] > 1.0
        assert 0 < route["p50_ms"] <= route["p95_ms"] <= route["p99_ms"]
    for component in ("locust", "api", "redis"):
        cpu = report["cpu"]["components"][component]
        assert cpu["cpu_seconds"] > 0 and cpu["cpu_seconds_per_1000_requests"] > 0

    # Learning against the oracle: LinUCB ends above what any context-free policy can earn,
    # Q-learning above the policy it started from (uniform).
    linucb, refs = report["learning"]["linucb"], report["bandit_references"]
    assert linucb["decisions"] > 500
    assert linucb["mean_reward"] > linucb["uniform_reward"] + 0.03
    assert linucb["mean_reward_last"] > refs["best_single_page"]
    assert linucb["regret_per_decision_last"] < linucb["regret_per_decision_first"]
    for key in BANDITS:
        figures = report["learning"][key]
        assert 0 < figures["cumulative_regret"] < figures["decisions"]
        assert figures["mean_reward"] <= figures["oracle_reward"]
    sessions = report["learning"][SESSIONS]
    assert sessions["sampled_sessions"] > 300
    assert sessions["mean_return"] > sessions["uniform_return"]
    assert sessions["greedy_value"] > sessions["uniform_return"] + 1.0
    assert sessions["greedy_value"] <= sessions["optimum_return"] + 1e-9


@pytest.mark.slow
def test_loadtest_on_the_embedded_redis(tmp_path: Path) -> None:
    lines: list[str] = []
    options = LoadtestOptions(users=50, spawn_rate=25, duration=30, out=tmp_path)
    result = run_loadtest(options, echo=lines.append)
    assert_sound_report(tmp_path, result.report)
    assert result.passed and any("req/s" in line for line in lines)  # progress was shown
    assert lines[-2] == "THE CHECK (no reward lost): PASS"


@pytest.mark.slow
def test_loadtest_command_on_a_separate_redis(tmp_path: Path, redis_server: RedisServer) -> None:
    args = ["loadtest", "--users", "50", "--spawn-rate", "25", "--duration", "30"]
    args += ["--redis-url", redis_server.url, "--out", str(tmp_path)]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "THE CHECK (no reward lost): PASS" in result.output
    report = json.loads((tmp_path / "report.json").read_text())
    assert report["run"]["target"] == f"sdm serve (1 worker(s)) on Redis at {redis_server.url}"
    assert_sound_report(tmp_path, report)
