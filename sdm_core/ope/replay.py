"""Replay: a bandit policy's value from a log of uniformly random decisions (Li, Chu, Langford and
Wang 2011, "Unbiased offline evaluation of contextual-bandit-based news article recommendation
algorithms", Algorithm 1 "Policy_Evaluator").

The logged events ``(x, a, r)`` are streamed in order. For each, the candidate picks an arm for
``x`` among the eligible arms; if it picks the logged arm ``a`` the event counts: ``r`` is recorded
and a learning candidate learns ``(x, a, r)``. Otherwise the event is discarded, as if it had
never happened, and the candidate learns nothing from it. The estimate is the mean reward of the
matched events::

    V_replay = sum_t r_t 1{pi(h_{t-1}, x_t) = a_t} / sum_t 1{pi(h_{t-1}, x_t) = a_t}

Why this works (Li et al. 2011, Theorem 1): when the logging policy picks uniformly among the
eligible arms, independently of everything else, an event matches with probability
``1/|eligible|`` whatever the candidate picks, so the matched events are an unbiased sample of
the candidate's own decisions: the history of ``T`` matched events has exactly the distribution
of ``T`` rounds of the candidate run online. For a fixed candidate the estimate is therefore
unbiased for its value ``E_x sum_a pi(a | x) mu(x, a)``; for a learning candidate the running
mean after ``t`` matched events follows its online learning curve at ``t`` rounds. About ``K T``
logged events give ``T`` matched ones.

Any other logging policy over-represents the arms it favoured among the matches, and the
estimate is biased: :func:`replay` then warns, and IPS, SNIPS or DR (which weigh by the logged
propensities) are the estimators to use.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from sdm_core.learner import BoolArray, FloatArray, IntArray
from sdm_core.ope.estimate import Estimate
from sdm_core.ope.logs import LoggedEvents
from sdm_core.ope.targets import Candidate, Run
from sdm_core.ope.uncertainty import (
    PoissonBootstrap,
    StreamingMoments,
    check_bootstrap,
    normal_interval,
    percentile_interval,
    standard_error,
)

#: ``propensity * |eligible|`` within this of 1 counts as uniformly random logging.
UNIFORM_TOLERANCE = 1e-6


@dataclass(frozen=True)
class ReplayResult:
    """Replay's estimate and the learning curve behind it.

    Attributes:
        estimate: ``estimator="replay"``: the mean reward of the matched events, its normal
            95% interval, and a Poisson-bootstrap interval over the matched events when
            ``bootstrap > 0``; ``n`` is the number of matched events.
        matched: the number of events matched so far at each checkpoint (checkpoints evenly
            spaced over the log's events, the last at its end).
        running_mean: the mean reward of those matched events (NaN before the first match):
            against ``matched``, a learning candidate's learning curve.
    """

    estimate: Estimate
    matched: IntArray
    running_mean: FloatArray

    def curve(self) -> dict[str, list[float]]:
        """The learning curve as plain JSON values."""
        return {
            "matched": self.matched.astype(float).tolist(),
            "running_mean": self.running_mean.tolist(),
        }


def replay(
    source: Callable[[], Iterable[LoggedEvents]],
    candidate: Candidate,
    *,
    seed: int = 0,
    bootstrap: int = 200,
    checkpoints: int = 50,
    progress: Callable[[int], None] | None = None,
) -> ReplayResult:
    """Replay ``candidate`` on the log ``source()`` (Li et al. 2011, Algorithm 1).

    Parameters:
        source: a function that streams the log's chunks in order, each time it is called;
            the log is read twice, once to count its events (to place the checkpoints) and
            once to replay it. Memory stays flat: one chunk and the checkpoints at a time.
        candidate: a bandit candidate; a learning one learns from the matched events only.
        seed: seed of the candidate's draws and, separately, of the bootstrap. Event ``i``'s
            arm is drawn from the candidate's probabilities by inverse CDF with the ``i``-th
            number of ``np.random.default_rng([seed, 0]).random``, so a run can be checked
            one event at a time.
        bootstrap: Poisson-bootstrap replicates of the matched events' mean (0: none), each
            matched event's weights keyed by its position in the log
            (:mod:`sdm_core.ope.uncertainty`).
        checkpoints: points of the learning curve.
        progress: called with the number of events of each chunk once it is replayed.

    Raises ``ValueError`` for a Q-learning candidate (a matched step learned as a bandit round
    is not Q-learning; evaluate sessions with the sequential estimators), for an empty log, and
    when the log does not fit the candidate (arms, context shape).
    """
    check_replayable(candidate)
    n_events = sum(len(chunk) for chunk in source())
    if n_events == 0:
        raise ValueError("the log has no events")
    run = Run(candidate, block=1, weighted=False, replay=True)
    replayed = ReplayRun(n_events, bootstrap=bootstrap, seed=seed, checkpoints=checkpoints)
    draws = replay_draws(seed)
    for chunk in source():
        u = draws.random(len(chunk))
        pi = run.probabilities(chunk)
        replayed.add(chunk, run.matches(chunk, pi, u))
        if progress is not None:
            progress(len(chunk))
    result = replayed.result()
    for note in result.estimate.warnings:
        warnings.warn(note, stacklevel=2)
    return result


def check_replayable(candidate: object) -> None:
    """A ValueError for a candidate replay cannot evaluate: one that observes states (it acts
    on sessions, where a matched step learned as a one-shot round is not what it learns)."""
    if isinstance(candidate, Candidate) and candidate.policy.observes == "state":
        raise ValueError(
            f"candidate {candidate.label!r}: replay evaluates bandit candidates; a "
            f"{candidate.policy.algorithm} policy acts on sessions, where learning each matched "
            "step as a one-shot round is not its learning: evaluate it with the sequential "
            "estimators (pdis, wpdis, pddr)"
        )


def replay_draws(seed: int) -> np.random.Generator:
    """The stream of uniform numbers replay draws the candidates' arms with, one per event in
    log order (every candidate of an evaluation gets the same numbers)."""
    return np.random.default_rng([seed, 0])


class ReplayRun:
    """Replay's figures for one group of ``n_events`` events (the whole log, or one slot), from
    which events the candidate matched, chunk by chunk. Memory stays flat: the checkpoints of
    the learning curve and the running moments."""

    def __init__(self, n_events: int, *, bootstrap: int, seed: int, checkpoints: int) -> None:
        check_bootstrap(bootstrap)
        if checkpoints < 1:
            raise ValueError(f"checkpoints must be at least 1, got {checkpoints}")
        self.n_events = n_events
        self.marks = np.unique(
            np.ceil(np.linspace(0.0, n_events, checkpoints + 1)[1:]).astype(np.int64)
        )
        self.moments = StreamingMoments(1)  # of the matched rewards
        self.resampled = PoissonBootstrap(bootstrap, 1, seed) if bootstrap else None
        self.curve_matched: list[int] = []
        self.curve_mean: list[float] = []
        self.seen = self.uniform_events = 0
        self.total = 0.0  # of the matched rewards
        self.expected_matches = 0.0
        self.sequential = False

    def add(self, chunk: LoggedEvents, hits: BoolArray) -> None:
        n = len(chunk)
        seen = self.seen
        if seen + n > self.n_events:
            raise ValueError("the log changed between two readings (more events the second time)")
        eligible_count = np.count_nonzero(chunk.eligible, axis=1)
        self.uniform_events += int(
            np.count_nonzero(np.abs(chunk.propensities * eligible_count - 1.0) <= UNIFORM_TOLERANCE)
        )
        self.expected_matches += float(np.sum(1.0 / eligible_count))
        self.sequential |= chunk.is_sequential

        marks = self.marks
        in_chunk = marks[(marks > seen) & (marks <= seen + n)] - seen - 1
        running_n = self.moments.n + np.cumsum(hits)[in_chunk]
        running_sum = self.total + np.cumsum(np.where(hits, chunk.rewards, 0.0))[in_chunk]
        rewards = chunk.rewards[hits]
        self.moments.add(rewards[:, None])
        self.total += float(rewards.sum())
        if self.resampled is not None:
            self.resampled.add(rewards[:, None], (seen + np.flatnonzero(hits)).astype(np.uint64))
        self.curve_matched.extend(running_n.tolist())
        with np.errstate(invalid="ignore", divide="ignore"):
            self.curve_mean.extend((running_sum / running_n).tolist())
        self.seen += n

    def result(self) -> ReplayResult:
        n_events, moments = self.n_events, self.moments
        if self.seen != n_events:
            raise ValueError("the log changed between two readings (fewer events the second time)")
        matched = moments.n
        notes = _warnings(n_events, self.uniform_events, matched, self.sequential)
        value = float(moments.mean[0]) if matched else float("nan")
        resampled = self.resampled
        estimate = Estimate(
            estimator="replay",
            value=value,
            normal_ci=normal_interval(value, standard_error(moments.covariance()[0, 0], matched)),
            bootstrap_ci=None
            if resampled is None
            else percentile_interval(resampled.means()[:, 0]),
            n=matched,
            effective_sample_size=float(matched),
            diagnostics={
                "events": float(n_events),
                "matched": float(matched),
                "match_rate": matched / n_events if n_events else float("nan"),
                "expected_match_rate": self.expected_matches / n_events
                if n_events
                else float("nan"),
                "non_uniform_events": float(n_events - self.uniform_events),
            },
            warnings=notes,
        )
        return ReplayResult(
            estimate=estimate,
            matched=np.array(self.curve_matched, dtype=np.int64),
            running_mean=np.array(self.curve_mean, dtype=np.float64),
        )


def _warnings(
    n_events: int, uniform_events: int, matched: int, sequential: bool
) -> tuple[str, ...]:
    notes = []
    if uniform_events < n_events:
        share = 1.0 - uniform_events / n_events
        notes.append(
            f"replay is unbiased only for uniformly random logging (Li et al. 2011, Theorem 1), "
            f"but {n_events - uniform_events} of {n_events} events ({share:.1%}) were logged "
            "with a propensity other than 1/|eligible arms|: the estimate is biased toward the "
            "arms the logging policy favoured; use IPS, SNIPS or DR"
        )
    if matched == 0:
        notes.append("no event matched the candidate's choice: replay has no estimate")
    elif matched < 30:
        notes.append(f"only {matched} events matched: the normal interval is unreliable")
    if sequential:
        notes.append(
            "the log has sessions: replay scores each step as a one-shot decision, while later "
            "states still follow the logging policy; for a sequential policy's value use the "
            "sequential estimators"
        )
    return tuple(notes)
