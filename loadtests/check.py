"""The load test's check, no reward lost: for every policy the server's counts equal what the
clients sent and were told (see :mod:`loadtests.report`), each figure with its allowed range."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from loadtests.tally import PolicyTally


@dataclass(frozen=True)
class Check:
    """One quantity: the range the clients' tallies allow and what the server reports."""

    policy: str
    quantity: str
    low: float
    high: float
    server: float

    @property
    def ok(self) -> bool:
        slack = 1e-9 * max(1.0, abs(self.low), abs(self.high))
        return self.low - slack <= self.server <= self.high + slack

    @property
    def expected(self) -> str:
        return (
            short(self.low) if self.low == self.high else f"{short(self.low)} to {short(self.high)}"
        )


def short(value: float) -> str:
    """A bound as the report prints it: whole numbers without a decimal point."""
    return f"{value:.6g}" if value != int(value) else str(int(value))


def check_policy(key: str, tally: PolicyTally, stats: dict[str, Any]) -> list[Check]:
    """Every quantity of the check for one policy (see the module docstring)."""
    rewards = stats["rewards"]
    arms = list(stats["arms"])
    a = tally.answers
    unsettled = tally.unsettled  # first rewards that failed in transport
    repeat_errors = tally.unsettled_repeats
    learned = sum(stats["arms"][arm]["n"] for arm in arms)
    checks = [
        Check(
            key,
            "decisions",
            tally.decisions,
            tally.decisions + tally.decide_errors,
            stats["decisions"],
        ),
        Check(
            key, "rewards accepted", a["accepted"], a["accepted"] + unsettled, rewards["accepted"]
        ),
        Check(
            key,
            "rewards duplicate",
            a["duplicate"],
            a["duplicate"] + unsettled + repeat_errors,
            rewards["duplicate"],
        ),
        Check(
            key, "rewards late", a["late"], a["late"] + unsettled + repeat_errors, rewards["late"]
        ),
        Check(key, "rewards unknown (404)", a["not_found"], a["not_found"], rewards["unknown"]),
        Check(
            key,
            "defaulted = decisions - accepted",
            tally.decisions - a["accepted"] - unsettled,
            tally.decisions + tally.decide_errors - a["accepted"],
            rewards["defaulted"],
        ),
        Check(
            key,
            "learned n = accepted + defaulted",
            learned,
            learned,
            rewards["accepted"] + rewards["defaulted"],
        ),
        Check(key, "learned n = decisions", stats["decisions"], stats["decisions"], learned),
        Check(key, "pending at the end", 0, 0, stats["pending"]),
        Check(key, "second rewards not duplicate", 0, 0, tally.bad_repeats),
    ]
    for k, arm in enumerate(arms):
        n, total = tally.arm_decisions[k], tally.arm_reward_sum[k]
        checks.append(
            Check(key, f"learned n[{arm}]", n, n + tally.decide_errors, stats["arms"][arm]["n"])
        )
        checks.append(
            Check(
                key,
                f"learned reward_sum[{arm}]",
                total - tally.unsettled_reward,
                total + tally.unsettled_reward,
                stats["arms"][arm]["reward_sum"],
            )
        )
    sessions = stats.get("sessions")
    if sessions is not None:
        c = tally.sessions
        ended_by_server = c["abandoned"] + c["late"]
        checks += [
            Check(
                key,
                "sessions started",
                c["started"],
                c["started"] + tally.decide_errors,
                sessions["started"],
            ),
            Check(key, "sessions done", c["done"], c["done"] + c["open"], sessions["done"]),
            Check(
                key,
                "sessions abandoned",
                ended_by_server,
                ended_by_server + c["open"],
                sessions["abandoned"],
            ),
        ]
    return checks
