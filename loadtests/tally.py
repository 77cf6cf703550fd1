"""What the simulated users sent, what the server answered, and what the oracle saw.

One :class:`PolicyTally` per policy per Locust process. From it alone the learned statistics the
server must end with can be predicted exactly: every decision the server answered is learned once
(``n`` of its arm grows by one), with the reward the client sent if that reward was ``accepted``
and with the policy's default reward otherwise (never sent, or ``late``). A reward request that
failed in transport leaves its decision *unsettled*: either outcome is possible, and the check
allows for exactly that much.

The oracle's view: per bandit decision the expected reward of the chosen arm, of the best arm
and of a uniform choice, and the expected reward under the probabilities the server drew from;
per session its return and its regret by the performance-difference lemma,
``sum_t V*(s_t) - Q*(s_t, a_t)``, whose expectation is ``V*(s_0) - V^pi(s_0)``.
"""

from __future__ import annotations

import json
import os
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

#: What the server can answer to a reward, plus what the client saw when it did not answer.
ANSWERS = ("accepted", "duplicate", "late", "not_found", "error")
#: The time series kept per decision (bandits) and per session (qlearning).
BANDIT_SERIES = ("t", "chosen", "best", "uniform", "expected", "reward")
SESSION_SERIES = ("t", "return", "steps", "regret", "done", "sample")
#: The failure name of an attempt that got no HTTP answer at all: the connection closed or
#: reset before any byte came back, or nothing came within the client's timeout.
NO_ANSWER = "no answer"
#: How sessions end as the clients saw them (``open``: stopped after a failed request).
SESSION_OUTCOMES = ("started", "done", "abandoned", "late", "open")


def _zeros(names: tuple[str, ...]) -> dict[str, int]:
    return dict.fromkeys(names, 0)


@dataclass
class PolicyTally:
    """The client side of one policy: counts, the learned statistics to expect, time series."""

    name: str
    algorithm: str
    n_arms: int
    default_reward: float = 0.0
    decisions: int = 0
    decide_errors: int = 0
    #: Answers to every reward sent (first and deliberate second ones), by status.
    answers: dict[str, int] = field(default_factory=lambda: _zeros(ANSWERS))
    #: Answers to the deliberate second rewards only (all should be ``duplicate``).
    repeats: dict[str, int] = field(default_factory=lambda: _zeros(ANSWERS))
    #: Second rewards that were not ``duplicate`` although the first was ``accepted``.
    bad_repeats: int = 0
    #: Decisions deliberately left without a reward.
    never: int = 0
    #: Requests that got a 503 or no answer and were sent again (same event id).
    retries: int = 0
    #: Attempts that got no HTTP answer at all (see :data:`NO_ANSWER`), and requests that got
    #: none on any attempt.
    no_answer: int = 0
    unanswered: int = 0
    #: Attempts of rewards that failed without an answer (each may have been applied), and the
    #: most they can change the reward sum; the same for the second rewards.
    unsettled: int = 0
    unsettled_reward: float = 0.0
    unsettled_repeats: int = 0
    arm_decisions: list[int] = field(default_factory=list)
    arm_reward_sum: list[float] = field(default_factory=list)
    sessions: dict[str, int] = field(default_factory=lambda: _zeros(SESSION_OUTCOMES))
    series: dict[str, list[float]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        if not self.arm_decisions:
            self.arm_decisions = [0] * self.n_arms
            self.arm_reward_sum = [0.0] * self.n_arms
        names = SESSION_SERIES if self.algorithm == "qlearning" else BANDIT_SERIES
        for name in names:
            self.series.setdefault(name, [])

    def decided(self, arm: int) -> None:
        """The server answered a decision: it will learn one reward for ``arm``, by default
        the default reward."""
        self.decisions += 1
        self.arm_decisions[arm] += 1
        self.arm_reward_sum[arm] += self.default_reward

    def answered(
        self, arm: int, reward: float, status: str, repeat: bool = False, failed: int = 0
    ) -> None:
        """The answer to a reward of ``arm``'s decision (``status`` one of :data:`ANSWERS`)
        after ``failed`` attempts without an answer, each of which may have been applied."""
        self.answers[status] += 1
        if repeat:
            self.repeats[status] += 1
        if status == "accepted":
            self.arm_reward_sum[arm] += reward - self.default_reward
        if failed and repeat:
            self.unsettled_repeats += failed
        elif failed:
            self.unsettled += failed
            self.unsettled_reward += abs(reward - self.default_reward)

    def record(self, **values: float) -> None:
        """One point of the oracle's time series (the keys of this policy's series)."""
        for name, column in self.series.items():
            column.append(float(values[name]))

    def merge(self, other: PolicyTally) -> None:
        """Add another process's tally of the same policy to this one."""
        if (other.name, other.n_arms) != (self.name, self.n_arms):
            raise ValueError(f"cannot merge the tally of {other.name} into {self.name}")
        self.decisions += other.decisions
        self.decide_errors += other.decide_errors
        self.never += other.never
        self.bad_repeats += other.bad_repeats
        self.retries += other.retries
        self.no_answer += other.no_answer
        self.unanswered += other.unanswered
        self.unsettled += other.unsettled
        self.unsettled_repeats += other.unsettled_repeats
        self.unsettled_reward += other.unsettled_reward
        for mine, theirs in (
            (self.answers, other.answers),
            (self.repeats, other.repeats),
            (self.sessions, other.sessions),
        ):
            for key, count in theirs.items():
                mine[key] = mine.get(key, 0) + count
        for k in range(self.n_arms):
            self.arm_decisions[k] += other.arm_decisions[k]
            self.arm_reward_sum[k] += other.arm_reward_sum[k]
        for name, column in other.series.items():
            self.series.setdefault(name, []).extend(column)

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> PolicyTally:
        return cls(**data)


def write_tallies(path: Path, tallies: dict[str, PolicyTally], killed: int = 0) -> None:
    """Write one process's tallies (by algorithm) as JSON, atomically; ``killed`` counts the
    visitors still in flight when the process gave up waiting for them."""
    document = {
        "pid": os.getpid(),
        "written_at": time.time(),
        "killed": killed,
        "policies": {key: tally.to_dict() for key, tally in tallies.items()},
    }
    path.parent.mkdir(parents=True, exist_ok=True)
    partial = path.with_name(path.name + ".partial")
    partial.write_text(json.dumps(document))
    partial.replace(path)


@dataclass
class ClientView:
    """The tallies of every Locust process, merged per policy (by algorithm)."""

    policies: dict[str, PolicyTally]
    processes: int
    killed: int


def read_tallies(paths: list[Path]) -> ClientView:
    """The tallies of ``paths`` merged per policy, each time series sorted by time."""
    merged: dict[str, PolicyTally] = {}
    killed = 0
    for path in paths:
        document = json.loads(path.read_text())
        killed += int(document.get("killed", 0))
        for key, data in document["policies"].items():
            tally = PolicyTally.from_dict(data)
            if key in merged:
                merged[key].merge(tally)
            else:
                merged[key] = tally
    for tally in merged.values():
        order = sorted(range(len(tally.series["t"])), key=tally.series["t"].__getitem__)
        tally.series = {name: [column[i] for i in order] for name, column in tally.series.items()}
    return ClientView(merged, len(paths), killed)


def tally_path_for(base: Path, pid: int, single_process: bool) -> Path:
    """Where a process writes: ``base`` itself, or ``base`` with the pid for one of many."""
    return base if single_process else base.with_name(f"{base.stem}-{pid}{base.suffix}")


def tally_files(base: Path) -> list[Path]:
    """Every tally file written for ``base`` (one per Locust process)."""
    return sorted(p for p in base.parent.glob(f"{base.stem}*{base.suffix}") if p.is_file())
