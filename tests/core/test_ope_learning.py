"""Candidates that learn from the log as it is replayed: at every size of log (the block of
progressive validation adapts to the log; a short log is scored one event at a time), with the
report saying how much of the log each learned from."""

from __future__ import annotations

import numpy as np
import pytest

from sdm_core.envs import make_env
from sdm_core.ope import evaluate_log
from sdm_core.ope.logs import LoggedEvents, concat
from sdm_core.ope.targets import (
    LEARNING_BLOCKS,
    Progressive,
    learning_block,
    parse_candidate,
)
from sdm_core.policies import ALGORITHMS
from tests.core.test_ope_replay import env_log

#: Every algorithm that learns one-shot decisions (the ones that learn sessions are evaluated on
#: logs of sessions by the sequential estimators, which take fixed policies).
BANDITS = [name for name, cls in ALGORITHMS.items() if cls.observes != "state"]


def short_log(events: int = 500, seed: int = 3) -> LoggedEvents:
    """A uniformly random log of ``events`` visitors of ``contextual-linear`` (4 pages)."""
    env = make_env("contextual-linear", seed=2, n_pages=4)
    return concat(env_log(env, events, seed=seed, masks=False, chunk_size=200))


def test_the_block_adapts_to_the_log() -> None:
    """Up to a thousand events every event is scored after learning all the earlier ones; past
    that at most a thousandth of the log is unlearned when an event is scored."""
    assert [learning_block(n) for n in (1, 100, 536, 1000)] == [1, 1, 1, 1]
    assert learning_block(1001) == 2 and learning_block(10**6) == 1000
    for n in (1001, 54_321, 10**6):
        assert learning_block(n) <= max(1, n / LEARNING_BLOCKS + 1)


@pytest.mark.parametrize("algorithm", BANDITS)
def test_a_learning_candidates_probabilities_change_over_a_log(algorithm: str) -> None:
    """Every algorithm's candidate, learning from 500 events, ends with probabilities other than
    its untrained ones, and the report says so: it fails for a candidate stuck at its start
    (as every candidate was on logs shorter than progressive validation's old block of 1000)."""
    log = short_log()
    assert log.contexts is not None
    candidate = parse_candidate(
        algorithm, arm_names=log.arm_names, context_dim=log.contexts.shape[1], n_events=len(log)
    )
    progressive = Progressive(candidate.policy, block=learning_block(len(log)))
    rows = progressive(log)
    untrained = candidate.fresh_policy().batch_probabilities(log.contexts, log.eligible)
    assert np.abs(rows[-100:] - untrained[-100:]).max() > 0.05, algorithm
    assert progressive.changed and progressive.learned == len(log)
    report = evaluate_log(log, [candidate], bootstrap=0).candidates[0]
    assert report.learning and report.learned is not None
    assert report.learned.events == 500 and report.learned.block == 1
    assert report.learned.changed is True
    assert report.learned.replay_events == report.estimates["replay"].n > 0
    assert all(
        "never changed" not in warning for e in report.estimates.values() for warning in e.warnings
    )


def test_learning_candidates_with_different_settings_get_different_estimates() -> None:
    """On a 500-event log (the service's evaluate endpoint accepts logs from 100 events), the
    candidates of the issue's example, two LinUCBs with different settings, epsilon-greedy, UCB
    and an untrained policy, all got the same IPS and DR: each now has its own, by every
    estimator."""
    log = short_log()
    specs = [
        "linucb:alpha=0.1,label=linucb-0.1",
        "linucb:alpha=3.0,label=linucb-3",
        "epsilon_greedy:epsilon=0.1",
        "epsilon_greedy:epsilon=0.5",
        "ucb",
    ]
    untrained = parse_candidate("linucb:alpha=0.1", arm_names=log.arm_names, context_dim=13)
    fixed = {**untrained.policy.to_dict(), "label": "untrained"}
    reports = evaluate_log(log, [*specs, fixed], bootstrap=0).candidates
    assert len(reports) == 6
    for estimator in ("ips", "snips", "dm", "dr", "replay"):
        values = [report.estimates[estimator].value for report in reports]
        assert len({round(v, 9) for v in values}) == 6, (estimator, values)


def test_a_candidate_that_cannot_change_is_warned_about() -> None:
    """Epsilon-greedy with epsilon 1 learns its means but always explores: its probabilities
    are its untrained ones throughout, which the report says."""
    log = short_log()
    spec = "epsilon_greedy:epsilon=1.0"
    report = evaluate_log(log, [spec], ["ips", "dr"], bootstrap=0).candidates[0]
    assert report.learned is not None and report.learned.changed is False
    for estimate in report.estimates.values():
        assert any("never changed while it learned from 500 events" in w for w in estimate.warnings)


def test_a_long_log_is_learned_in_blocks_and_reported() -> None:
    """3,000 events: blocks of 3, every event learned, scored knowing all but the events of its
    own block."""
    log = short_log(3000, seed=4)
    report = evaluate_log(log, ["linucb:alpha=0.5"], ["ips", "replay"], bootstrap=0).candidates[0]
    assert report.learned is not None
    assert (report.learned.events, report.learned.block) == (3000, 3)
    assert report.learned.replay_events == report.estimates["replay"].n
    assert report.to_dict()["learned"] == {
        "events": 3000,
        "block": 3,
        "changed": True,
        "replay_events": report.estimates["replay"].n,
    }
