"""Offline evaluation speed: IPS, SNIPS and DR on 1,000,000 logged events against plain NumPy.

docs/design.md's bar: IPS/SNIPS/DR within 2x of a plain NumPy expression of the same formula, and
bootstrap confidence intervals in seconds (Open Bandit Pipeline resamples n of n events per
replicate, 10,000 replicates by default). The log is synthetic: K=10 arms, d=20 context
features, uniform logging, a stochastic (softmax) target whose probabilities are precomputed, in
chunks of 100,000 events as :func:`sdm_core.ope.logs.read_parquet` yields them.

Each row times :func:`sdm_core.ope.bandit.estimate_bandit` (point estimate and normal 95%
interval, ``bootstrap=0``, validation and diagnostics included) against NumPy computing the same
numbers on whole arrays, in the same run; the machine is shared and noisy, so only the ratios
mean something. Besides the formula, ``estimate_bandit`` checks every row of the target's
(n, K) probabilities (non-negative, summing to 1) and scans the logged (n, K) distribution for
arms the logger could not choose (the support diagnostics): the NumPy expression reads one
(n, K) array, sdm two. The row for the same log without the logged distribution (propensities
only) shows that memory-bound cost. DR is shown twice: its estimation pass against the formula
given the same ``q_hat`` arrays, and end to end (cross-fitted ridge fit, predictions, formula)
against the same steps in NumPy. The bootstrap row is the extra time of 200 Poisson replicates,
against 200 replicates resampled n of n in NumPy the way OBP's
``estimate_confidence_interval_by_bootstrap`` does (its default is 10,000 replicates, 50 times
this).

The second table is a whole evaluation as a user runs it, ``evaluate_log`` from the log's
Parquet form: two candidates (a trained LinUCB and another system's policy given as a column
of the log) with IPS, SNIPS, DR and replay, next to the uniform-random baseline and the logging
policy's observed value that every report has. Its reference is reading the log once, into
memory, plus the estimators' own cost: the same call on the log already in memory, which reads
nothing. Their ratio is the price of streaming from the cache in several passes (reward model,
then estimation) instead of holding the log in memory; the bar is 2x. The last row is what one
parse per log saves: the time per event to parse the JSON-lines export against reading the
Parquet form back.

    .venv/bin/python benchmarks/ope.py [--quick] [--events 1000000] [--repeats 3]
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import tempfile
import timeit
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from sdm_core.learner import Z_95, FloatArray, Transition
from sdm_core.ope import evaluate_log
from sdm_core.ope.bandit import estimate_bandit
from sdm_core.ope.evaluate import CandidateInput
from sdm_core.ope.logs import (
    CHUNK_SIZE,
    LoggedEvents,
    concat,
    read_jsonl,
    read_parquet,
    write_parquet,
)
from sdm_core.ope.reward_model import assign_folds, fit_reward_model
from sdm_core.policies import make_policy

K, D = 10, 20
REPLICATES = 200
RIDGE = 1.0


class SyntheticLog:
    """A uniform-logging log of ``n`` events, its chunks, and the target's probabilities."""

    def __init__(self, n: int, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        self.n = n
        self.x = rng.normal(size=(n, D)) / math.sqrt(D)
        theta = rng.normal(size=(K, D))
        self.a = rng.integers(K, size=n)
        self.p = np.full(n, 1.0 / K)
        mu = np.clip(0.5 + 0.3 * (self.x @ theta.T), 0.0, 1.0)
        self.r = (rng.random(n) < mu[np.arange(n), self.a]).astype(np.float64)
        scores = 2.0 * self.x @ rng.normal(size=(D, K))
        self.pi = np.exp(scores - scores.max(axis=1, keepdims=True))
        self.pi /= self.pi.sum(axis=1, keepdims=True)
        self.ids = np.array([f"e{i}" for i in range(n)])
        logged = np.full((n, K), 1.0 / K)
        self.chunks: list[LoggedEvents] = []
        self.propensities_only: list[LoggedEvents] = []  # the same log, without ``logged``
        self._target: dict[int, FloatArray] = {}
        for start in range(0, n, CHUNK_SIZE):
            rows = slice(start, min(start + CHUNK_SIZE, n))
            chunk = LoggedEvents(
                arm_names=tuple(f"page{k}" for k in range(K)),
                event_ids=self.ids[rows],
                timestamps=np.full(rows.stop - rows.start, np.nan),
                arms=self.a[rows],
                propensities=self.p[rows],
                rewards=self.r[rows],
                eligible=np.ones((rows.stop - rows.start, K), dtype=bool),
                probabilities=logged[rows],
                contexts=self.x[rows],
            )
            bare = dataclasses.replace(chunk, probabilities=None)
            self.chunks.append(chunk)
            self.propensities_only.append(bare)
            self._target[id(chunk)] = self._target[id(bare)] = self.pi[rows]

    def source(self) -> list[LoggedEvents]:
        return self.chunks

    def source_without_distribution(self) -> list[LoggedEvents]:
        return self.propensities_only

    def target(self, chunk: LoggedEvents) -> FloatArray:
        return self._target[id(chunk)]


def normal_interval(contributions: FloatArray, value: float) -> tuple[float, float]:
    se = contributions.std(ddof=1) / math.sqrt(len(contributions))
    return value - Z_95 * se, value + Z_95 * se


def ips_reference(log: SyntheticLog) -> tuple[float, tuple[float, float]]:
    c = log.pi[np.arange(log.n), log.a] / log.p * log.r
    value = float(c.mean())
    return value, normal_interval(c, value)


def snips_reference(log: SyntheticLog) -> tuple[float, tuple[float, float]]:
    w = log.pi[np.arange(log.n), log.a] / log.p
    value = float((w * log.r).sum() / w.sum())
    return value, normal_interval(w * (log.r - value) / w.mean(), value)


def dr_reference(log: SyntheticLog, q: FloatArray) -> tuple[float, tuple[float, float]]:
    rows = np.arange(log.n)
    w = log.pi[rows, log.a] / log.p
    c = (log.pi * q).sum(axis=1) + w * (log.r - q[rows, log.a])
    value = float(c.mean())
    return value, normal_interval(c, value)


def ridge_reference(log: SyntheticLog, fold: np.ndarray) -> FloatArray:
    """Cross-fitted per-arm ridge on whole arrays (2 folds): each fold predicted by the model of
    the other; the intercept unpenalised, as in :mod:`sdm_core.ope.reward_model`."""
    penalty = RIDGE * np.eye(D + 1)
    penalty[D, D] = 0.0
    q = np.empty((log.n, K))
    for f in (0, 1):
        train, test = fold != f, fold == f
        theta = np.empty((K, D + 1))
        for arm in range(K):
            rows = train & (log.a == arm)
            phi = np.column_stack([log.x[rows], np.ones(int(rows.sum()))])
            theta[arm] = np.linalg.solve(phi.T @ phi + penalty, phi.T @ log.r[rows])
        q[test] = log.x[test] @ theta[:, :D].T + theta[:, D]
    return q


def bootstrap_reference(contributions: FloatArray, seed: int = 0) -> tuple[float, float]:
    """OBP's percentile bootstrap: each replicate the mean of n contributions drawn with
    replacement."""
    rng = np.random.default_rng(seed)
    n = len(contributions)
    means = [contributions[rng.integers(n, size=n)].mean() for _ in range(REPLICATES)]
    low, high = np.percentile(means, [2.5, 97.5])
    return float(low), float(high)


def dr_pass_time(log: SyntheticLog, repeats: int) -> float:
    """The fastest of ``repeats`` DR estimation passes, each timed inside one end-to-end call:
    from the progress mark of the reward model's last chunk to the estimate (the solve of the
    ridge model and the final pass). Timing the pass apart from the fit, not as the difference
    of two separate timings, keeps it positive on a noisy machine."""
    best, marks = math.inf, list[float]()
    for _ in range(repeats):
        marks.clear()
        estimate_bandit(
            log.source,
            log.target,
            ["dr"],
            bootstrap=0,
            progress=lambda _: marks.append(timeit.default_timer()),
        )
        best = min(best, timeit.default_timer() - marks[len(log.chunks) - 1])
    return best


def best_time(run: Callable[[], Any], repeats: int) -> float:
    """The fastest of ``repeats`` runs, in seconds."""
    return min(timeit.repeat(run, number=1, repeat=repeats))


def trained_linucb(log: SyntheticLog, events: int = 5000) -> dict[str, Any]:
    """A LinUCB trained on the log's first events (its ``to_dict()``: a fixed candidate)."""
    policy = make_policy("linucb", n_arms=K, context_dim=D, alpha=0.5, exploration=0.1)
    for i in range(events):
        policy.learn(Transition(log.x[i], int(log.a[i]), float(log.r[i])))
    return policy.to_dict()


def with_their_policy(log: SyntheticLog) -> list[LoggedEvents]:
    """The log's chunks with the target's probabilities as the arm column ``theirs``."""
    return [
        dataclasses.replace(chunk, arm_columns={"theirs": log.target(chunk)})
        for chunk in log.chunks
    ]


def write_jsonl(log: SyntheticLog, path: Path, events: int) -> None:
    """The first ``events`` of the log as the service exports them."""
    arms = [f"page{k}" for k in range(K)]
    with path.open("w") as file:
        for i in range(events):
            record = {
                "event_id": str(log.ids[i]),
                "timestamp": 1.765e9 + i,
                "arm": arms[log.a[i]],
                "propensity": float(log.p[i]),
                "probabilities": dict.fromkeys(arms, 1.0 / K),
                "context": log.x[i].tolist(),
                "excluded_arms": [],
                "reward": float(log.r[i]),
                "reward_status": "accepted",
            }
            file.write(json.dumps(record) + "\n")


def evaluation_rows(log: SyntheticLog, repeats: int) -> list[tuple[str, float, float, str]]:
    """``evaluate_log`` from Parquet against reading once plus the same on the log in memory;
    parsing JSON lines against reading Parquet, per event."""
    candidates: list[CandidateInput] = [trained_linucb(log), "column:theirs,label=theirs"]
    estimators = ["ips", "snips", "dr", "replay"]
    with tempfile.TemporaryDirectory() as directory:
        parquet = Path(directory) / "events.parquet"
        write_parquet(with_their_policy(log), parquet)
        in_memory = concat(read_parquet(parquet))
        from_file = evaluate_log(parquet, candidates, estimators, bootstrap=0).to_dict()
        held = evaluate_log(in_memory, candidates, estimators, bootstrap=0).to_dict()
        assert from_file["candidates"] == held["candidates"]  # the same numbers either way
        read_once = best_time(lambda: concat(read_parquet(parquet)), repeats)
        own_cost = best_time(
            lambda: evaluate_log(in_memory, candidates, estimators, bootstrap=0), repeats
        )
        streamed = best_time(
            lambda: evaluate_log(parquet, candidates, estimators, bootstrap=0), repeats
        )
        sample = min(log.n, 100_000)
        jsonl = Path(directory) / "events.jsonl"
        write_jsonl(log, jsonl, sample)
        parse = best_time(lambda: sum(len(c) for c in read_jsonl(jsonl)), 1) / sample
        read = best_time(lambda: sum(len(c) for c in read_parquet(parquet)), repeats) / log.n
    return [
        ("read the log once, into memory", math.nan, read_once, "-"),
        ("  + estimators, in memory", math.nan, own_cost, "-"),
        ("evaluate_log from Parquet", read_once + own_cost, streamed, "2x"),
        ("us/event: JSON lines, Parquet", 1e6 * read, 1e6 * parse, "-"),
    ]


def print_rows(rows: list[tuple[str, float, float, str]], reference: str, ours: str) -> None:
    print(f"{'case':<32}{reference:>10}{ours:>10}{'ratio':>8}  bar")
    for name, reference_time, sdm_time, bar in rows:
        ratio = sdm_time / reference_time
        known = "" if math.isnan(reference_time) else f"{reference_time:>10.3f}"
        shown = f"{ratio:>8.2f}" if math.isfinite(ratio) else ""
        print(f"{name:<32}{known:>10}{sdm_time:>10.3f}{shown:>8}  {bar}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--events", type=int, default=1_000_000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--quick", action="store_true", help="100,000 events, one repeat")
    args = parser.parse_args()
    n, repeats = (100_000, 1) if args.quick else (args.events, args.repeats)
    log = SyntheticLog(n)
    fold = assign_folds(log.ids, 2)
    model = fit_reward_model(log.source, "ridge", folds=2, ridge=RIDGE)
    q = np.concatenate([model.predict(chunk) for chunk in log.chunks])

    def sdm(*names: str, bootstrap: int = 0) -> Any:
        return estimate_bandit(log.source, log.target, names, bootstrap=bootstrap)

    # Both sides compute the same numbers (checked here, before timing).
    for name, reference in (
        ("ips", ips_reference(log)),
        ("snips", snips_reference(log)),
        ("dr", dr_reference(log, q)),
    ):
        estimate = sdm(name)[name]
        assert math.isclose(estimate.value, reference[0], rel_tol=1e-9), (name, estimate)
        assert np.allclose(estimate.normal_ci, reference[1], rtol=1e-9), (name, estimate)
    assert np.allclose(q, ridge_reference(log, fold), atol=1e-8)

    fit_time = best_time(lambda: fit_reward_model(log.source, "ridge", ridge=RIDGE), repeats)
    fit_reference = best_time(lambda: ridge_reference(log, fold), repeats)
    dr_time = best_time(lambda: sdm("dr"), repeats)
    dr_pass = dr_pass_time(log, repeats)
    dr_formula = best_time(lambda: dr_reference(log, q), repeats)
    ips_time = best_time(lambda: sdm("ips"), repeats)
    contributions = log.pi[np.arange(n), log.a] / log.p * log.r
    ips_bare = best_time(
        lambda: estimate_bandit(log.source_without_distribution, log.target, ["ips"], bootstrap=0),
        repeats,
    )
    ips_reference_time = best_time(lambda: ips_reference(log), repeats)
    rows = [
        ("IPS", ips_reference_time, ips_time, "2x"),
        ("IPS, propensities only", ips_reference_time, ips_bare, "2x"),
        (
            "SNIPS",
            best_time(lambda: snips_reference(log), repeats),
            best_time(lambda: sdm("snips"), repeats),
            "2x",
        ),
        ("DR estimation pass", dr_formula, dr_pass, "2x"),
        ("DR end to end", fit_reference + dr_formula, dr_time, "2x"),
        ("ridge fit (cross-fitted)", fit_reference, fit_time, "-"),
        (
            f"bootstrap, {REPLICATES} replicates",
            best_time(lambda: bootstrap_reference(contributions), 1),
            best_time(lambda: sdm("ips", bootstrap=REPLICATES), 1) - ips_time,
            "seconds",
        ),
    ]
    print(f"{n:,} events, K={K}, d={D}, chunks of {CHUNK_SIZE:,}; best of {repeats}")
    print_rows(rows, "NumPy s", "sdm s")
    print()
    print("evaluate_log: 2 candidates (trained LinUCB, a column of the log), IPS, SNIPS, DR,")
    print("replay, the uniform baseline and the logging policy; reference: read once + in memory")
    print_rows(evaluation_rows(log, repeats), "ref. s", "sdm s")


if __name__ == "__main__":
    main()
