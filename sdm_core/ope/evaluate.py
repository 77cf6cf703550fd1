"""Evaluate candidate policies on one log with several estimators: :func:`evaluate_log`, what
``sdm evaluate``, the service's ``POST /v1/policies/{name}/evaluate`` and Python all call, so
all three give the same numbers.

The log is read once into its columnar cache (:mod:`sdm_core.ope.cache`), and every pass reads
the cache: on a bandit log, one pass fits the reward model (when an estimator uses one; a pass
per Newton iteration for the logistic model), then one pass estimates every candidate at once:
each chunk is read once, its reward predictions made once, and every candidate's probabilities
for it computed once, for the weighting estimators of :mod:`sdm_core.ope.estimators` and for
replay (:mod:`sdm_core.ope.replay`) alike. A log of sessions is read by the sequential
estimators of :mod:`sdm_core.ope.sequential` (per-decision IS, weighted PDIS, per-decision DR).

Candidates (:mod:`sdm_core.ope.targets`): a fixed policy is evaluated as it is; a learning one
(a configuration alone) by replay, where it learns from the matched events as it would have
online (Li et al. 2011), and by the other estimators as trained on the log as it went
(progressive validation, in blocks that adapt to the log's length:
:func:`~sdm_core.ope.targets.learning_block`); the report says how much of the log it learned
from, and warns if its probabilities never changed. Another system's policy is a fixed
distribution per event.

Every report has the logging policy's own observed value (its mean reward, or mean return per
session), a uniform-random baseline and optionally an always-this-arm baseline, estimated like
the candidates; it can be restricted to a time range and to one slot, and a log with slots gets
every frequent slot's figures too, each slot's events evaluated alone as if they were the log
(what ``--slot`` gives).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from sdm_core.learner import DiscretePolicy, FloatArray, IntArray
from sdm_core.ope.bandit import (
    EstimatorRun,
    check_model_options,
    checked_target,
    coefficient_covariance,
    estimation_pass,
    target_array,
)
from sdm_core.ope.cache import LogCache, LogView, PerEvent
from sdm_core.ope.estimate import Estimate, json_safe
from sdm_core.ope.estimators import BANDIT_ESTIMATORS, ESTIMATORS, Estimator, parse_estimators
from sdm_core.ope.logs import CHUNK_SIZE, LoggedEvents, LogSummary
from sdm_core.ope.model_error import ModelCheck, ModelReport
from sdm_core.ope.replay import ReplayRun, check_replayable, replay_draws
from sdm_core.ope.reward_model import (
    Predictions,
    RewardModelKind,
    Structure,
    SuppliedPredictions,
    fit_reward_model,
)
from sdm_core.ope.sequential import SEQUENTIAL_ESTIMATORS, estimate_sessions, observed_return
from sdm_core.ope.targets import (
    AnyCandidate,
    Baseline,
    FixedDistribution,
    Learned,
    Run,
    arm_baseline,
    candidate_from,
    learning_block,
    parse_distribution,
    uniform_baseline,
)
from sdm_core.ope.uncertainty import (
    PoissonBootstrap,
    StreamingMoments,
    check_bootstrap,
    normal_interval,
    percentile_interval,
    standard_error,
)

#: The estimators run when none are named.
DEFAULT_BANDIT = (*BANDIT_ESTIMATORS, "replay")
DEFAULT_SEQUENTIAL = SEQUENTIAL_ESTIMATORS
#: The estimator candidates are ranked by, the first of these that was run: the doubly robust
#: ones first.
RANKING = (
    "dr",
    "sndr",
    "switch_dr",
    "dr_os",
    "pddr",
    "snips",
    "wpdis",
    "ips",
    "clipped_ips",
    "pdis",
    "replay",
    "dm",
)
#: The most slots of a log with slots evaluated one by one (each is a pass over the log) ...
MAX_SLOTS = 20
#: ... among those with at least this many events, unless told otherwise.
MIN_SLOT_EVENTS = 30

#: What a candidate may be given as (see :func:`~sdm_core.ope.targets.candidate_from`).
CandidateInput = str | Mapping[str, Any] | DiscretePolicy | AnyCandidate | NDArray[Any]


class Progress:
    """Where a long evaluation says how far it is: each pass over the log is a stage of known
    length (``None``: unknown, e.g. reading a JSON-lines log), advanced chunk by chunk. This one
    says nothing; ``sdm evaluate`` draws a bar, the service checks its time budget."""

    def stage(self, description: str, events: int | None) -> None:
        """A new pass begins."""

    def advance(self, events: int) -> None:
        """``events`` more events were read in this pass."""


@dataclass(frozen=True)
class CandidateReport:
    """One candidate's estimates, by estimator, its replay learning curve when replay ran, and
    for a learning candidate how much of the log it learned from."""

    label: str
    learning: bool
    estimates: dict[str, Estimate]
    replay_curve: dict[str, list[float]] | None = None
    learned: Learned | None = None

    def ranking_value(self) -> float:
        by_name = {spec.partition(":")[0]: e for spec, e in self.estimates.items()}
        for name in RANKING:
            if name in by_name:
                return by_name[name].value
        return -math.inf

    def to_dict(self) -> dict[str, Any]:
        return {
            "label": self.label,
            "learning": self.learning,
            "estimates": {name: e.to_dict() for name, e in self.estimates.items()},
            "replay_curve": self.replay_curve,
            "learned": None if self.learned is None else self.learned.to_dict(),
        }


@dataclass(frozen=True)
class Figures:
    """Everything estimated on one set of events (the log, or one slot's events).

    Attributes:
        events: the events (decisions with a learned reward; session steps for sessions).
        logging_policy: the logging policy's own observed value (``estimator="observed"``):
            the mean reward of its decisions (mean return per complete session).
        baselines: a uniform-random policy and, if asked, an always-this-arm policy.
        candidates: the candidates, best first (by the first of :data:`RANKING` that was run).
        reward_model: the reward model's error next to a constant predictor's (``None`` when
            no estimator used one).
    """

    events: int
    logging_policy: Estimate
    baselines: list[CandidateReport]
    candidates: list[CandidateReport]
    reward_model: ModelReport | None = None

    def to_dict(self) -> dict[str, Any]:
        return {
            "events": self.events,
            "logging_policy": self.logging_policy.to_dict(),
            "baselines": [report.to_dict() for report in self.baselines],
            "candidates": [report.to_dict() for report in self.candidates],
            "reward_model": None if self.reward_model is None else self.reward_model.to_dict(),
        }


@dataclass(frozen=True)
class Evaluation:
    """What :func:`evaluate_log` found.

    Attributes:
        figures: the estimates on the events evaluated (the log, restricted as asked).
        slots: each frequent slot's own figures, for a log with slots.
        summary: what the whole log holds (:class:`~sdm_core.ope.logs.LogSummary`).
        estimators: the estimators run, by spec.
        since, until, slot: the restriction asked for.
    """

    figures: Figures
    slots: dict[str, Figures]
    summary: LogSummary
    estimators: tuple[str, ...]
    since: float | None = None
    until: float | None = None
    slot: str | None = None

    @property
    def candidates(self) -> list[CandidateReport]:
        return self.figures.candidates

    def to_dict(self, **about: Any) -> dict[str, Any]:
        """As one JSON document (what ``--json`` writes and the endpoint returns), ``about``
        first."""
        summary = self.summary
        document = {
            **about,
            "events": self.figures.events,
            "skipped": summary.skipped,
            "log": {
                "arms": list(summary.arm_names),
                "events": summary.events,
                "first_timestamp": summary.first_timestamp,
                "last_timestamp": summary.last_timestamp,
                "slots": dict(zip(summary.slot_names, summary.slot_counts, strict=True)),
            },
            "since": self.since,
            "until": self.until,
            "slot": self.slot,
            "estimators": list(self.estimators),
            **{key: value for key, value in self.figures.to_dict().items() if key != "events"},
        }
        if self.slots:
            document["slots"] = {slot: figures.to_dict() for slot, figures in self.slots.items()}
        safe: dict[str, Any] = json_safe(document)
        return safe


def evaluate_log(
    log: str | Path | LoggedEvents,
    candidates: Sequence[CandidateInput],
    estimators: Sequence[str | Estimator] | None = None,
    *,
    arm_names: Sequence[str] | None = None,
    context_dim: int | None = None,
    chunk_size: int = CHUNK_SIZE,
    reward_model: RewardModelKind = "ridge",
    structure: Structure | Literal["auto"] = "auto",
    folds: int = 2,
    ridge: float = 1.0,
    fold_seed: int = 0,
    reward_predictions: PerEvent | NDArray[Any] | Mapping[str, Any] | str | None = None,
    baseline_arm: str | None = None,
    since: float | None = None,
    until: float | None = None,
    slot: str | None = None,
    slots: Sequence[str] | None = None,
    min_slot_events: int = MIN_SLOT_EVENTS,
    n_states: int | None = None,
    gamma: float = 1.0,
    bootstrap: int = 200,
    seed: int = 0,
    progress: Progress | None = None,
) -> Evaluation:
    """Estimate how each candidate would have done on the log, with each estimator.

    Parameters:
        log: a JSON-lines log (the service's export; read once into a temporary Parquet
            cache), a Parquet log (:func:`~sdm_core.ope.cache.convert_log`), or the events in
            memory (:class:`~sdm_core.ope.logs.LoggedEvents`).
        candidates: each a spec (``"linucb:alpha=0.5"``: learns from the log), a policy config
            or ``to_dict()`` (a mapping, a JSON string, a ``.json`` file: fixed if it has
            ``state``), a :class:`~sdm_core.learner.DiscretePolicy` (fixed), or another
            system's distribution for every event: a
            :class:`~sdm_core.ope.targets.FixedDistribution`, an array ``(n, K)`` (or
            ``(n, K, slots)``) in log order, ``"column:NAME"`` (an arm column of the log),
            ``"file:PATH"`` (a side file), ``{"label": ..., "probabilities": {event_id: ...}}``
            (see :func:`~sdm_core.ope.targets.parse_candidate`).
        estimators: names or specs (``"switch_dr:lambda=100"``) of the estimators; the default
            :data:`DEFAULT_BANDIT` (bandit logs) or :data:`DEFAULT_SEQUENTIAL` (sessions).
        arm_names, context_dim: to read a JSON-lines log (:func:`~sdm_core.ope.logs.read_jsonl`).
        chunk_size: events per chunk of every pass.
        reward_model: ``"ridge"`` or ``"logistic"``, fitted for DM and the DR family ...
        structure: ... ``"per_arm"``, ``"pooled"``, or ``"auto"``: pooled when the log has
            per-arm contexts (action features), per arm otherwise ...
        folds, ridge, fold_seed: ... cross-fitted on ``folds`` folds drawn with ``fold_seed``,
            its coefficients penalized by ``ridge`` (:mod:`sdm_core.ope.reward_model`).
        reward_predictions: the user's own ``q_hat(x_i, a)`` instead (Open Bandit Pipeline's
            ``estimated_rewards_by_reg_model``): an array ``(n, K)`` or ``(n, K, slots)``, a
            mapping by event id, ``"column:NAME"`` or a side file's path.
        baseline_arm: add the baseline that always picks this arm (where eligible).
        since, until: evaluate the events from ``since`` (included) to ``until`` (excluded), in
            seconds since the epoch.
        slot: evaluate this slot's events only.
        slots: the slots to give figures of one by one (default: the :data:`MAX_SLOTS` most
            frequent with at least ``min_slot_events`` events).
        n_states, gamma: sessions: the number of states (default: from the log), the discount.
        bootstrap: Poisson bootstrap replicates (0: no bootstrap interval).
        seed: seed of the bootstrap and of replay's draws.
        progress: told of every pass and of every chunk read (see :class:`Progress`).

    Raises ``ValueError`` (:class:`~sdm_core.ope.logs.LogFormatError` for the log itself) naming
    what is wrong: the log, a candidate, an estimator that does not apply to the log, an option.
    """
    progress = progress or Progress()
    if not candidates:
        raise ValueError("no candidate to evaluate")
    check_bootstrap(bootstrap)
    check_model_options(reward_model, "per_arm" if structure == "auto" else structure, folds, ridge)
    if estimators:  # a bad spec is told before the log is read
        parse_estimators(
            [e for e in estimators if e not in ("replay", *SEQUENTIAL_ESTIMATORS)] or ["ips"]
        )
    given = [parse_distribution(candidate) for candidate in candidates]
    columns = [d.values.column for d in given if d is not None and d.values.column is not None]
    joins = {d.column: d.values for d in given if d is not None}
    predicted = None
    if reward_predictions is not None:
        predictions = PerEvent.of(reward_predictions)
        predicted = SuppliedPredictions(predictions.column or "reward_predictions")
        if predictions.column is not None:
            columns.append(predictions.column)
        joins[predicted.column] = predictions
    progress.stage("reading the log", None)
    with LogCache.open(
        log,
        arm_names=arm_names,
        context_dim=context_dim,
        arm_columns=list(dict.fromkeys(columns)),
        joins=joins,
        chunk_size=chunk_size,
        progress=progress.advance,
    ) as cache:
        summary = cache.summary
        view = LogView(cache, since, until, slot)
        events, by_slot = view.counts()
        if not events:
            where = " in the events asked for" if view.restricted else ""
            raise ValueError(f"the log has no decision with a learned reward{where}")
        shape = summary.context_shape
        parsed = [
            distribution
            or candidate_from(
                candidate,
                arm_names=summary.arm_names,
                context_dim=None if shape is None else shape[-1],
                n_states=n_states or summary.n_states,
                n_events=events,
            )
            for distribution, candidate in zip(given, candidates, strict=True)
        ]
        baselines: list[AnyCandidate] = [uniform_baseline()]
        if baseline_arm is not None:
            baselines.append(arm_baseline(baseline_arm, summary.arm_names))
        labels = [c.label for c in [*parsed, *baselines]]
        if len(set(labels)) < len(labels):
            raise ValueError(f"candidate labels must be distinct (and not a baseline's): {labels}")
        if summary.sequential:
            names = _sequential_estimators(estimators)
            figures = _sessions(
                view,
                parsed,
                baselines,
                names,
                n_states or summary.n_states,
                gamma,
                bootstrap,
                seed,
                progress,
            )
            return Evaluation(figures, {}, summary, names, since, until, slot)
        chosen, replayed = _bandit_estimators(estimators)
        evaluate = _BanditEvaluation(
            chosen,
            replayed,
            parsed,
            baselines,
            model_options=(reward_model, _structure(structure, summary), folds, ridge, fold_seed),
            predictions=predicted,
            bootstrap=bootstrap,
            seed=seed,
            progress=progress,
        )
        figures = evaluate(view, events)
        reported = list(slots) if slots is not None else _frequent(by_slot, min_slot_events)
        by_slot_figures = {}
        if slot is None and summary.slot_names:
            for name in reported:
                by_slot_figures[name] = evaluate(LogView(cache, since, until, name), by_slot[name])
        names = (*(e.spec for e in chosen), *(("replay",) if replayed else ()))
        return Evaluation(figures, by_slot_figures, summary, names, since, until, slot)


def _structure(structure: str, summary: LogSummary) -> Structure:
    if structure != "auto":
        return structure  # type: ignore[return-value]
    per_arm_contexts = summary.context_shape is not None and len(summary.context_shape) == 2
    return "pooled" if per_arm_contexts else "per_arm"


def _frequent(counts: Mapping[str, int], min_events: int) -> list[str]:
    """The :data:`MAX_SLOTS` most frequent slots of those with at least ``min_events``."""
    ranked = sorted(counts.items(), key=lambda item: (-item[1], item[0]))[:MAX_SLOTS]
    return [slot for slot, n in ranked if n >= min_events]


def _bandit_estimators(
    estimators: Sequence[str | Estimator] | None,
) -> tuple[tuple[Estimator, ...], bool]:
    """The weighting estimators asked for, and whether replay is."""
    asked = list(estimators or DEFAULT_BANDIT)
    wrong = [name for name in asked if isinstance(name, str) and name in SEQUENTIAL_ESTIMATORS]
    if wrong:
        raise ValueError(
            f"estimators {wrong} apply to logs of sessions, not to this bandit log; choose "
            f"from {[*ESTIMATORS, 'replay']}"
        )
    if not asked:
        raise ValueError("no estimators asked for")
    replayed = "replay" in asked
    weighted = [e for e in asked if e != "replay"]
    return (parse_estimators(weighted) if weighted else ()), replayed


def _sequential_estimators(estimators: Sequence[str | Estimator] | None) -> tuple[str, ...]:
    asked = list(estimators or DEFAULT_SEQUENTIAL)
    wrong = [name for name in asked if name not in SEQUENTIAL_ESTIMATORS]
    if wrong or not asked:
        raise ValueError(
            f"estimators {wrong} do not apply to a log of sessions; choose from "
            f"{list(SEQUENTIAL_ESTIMATORS)}"
        )
    return tuple(str(name) for name in dict.fromkeys(asked))


@dataclass
class _BanditEvaluation:
    """The passes of one set of events of a bandit log: the reward model's, then one that
    estimates every candidate and baseline."""

    estimators: tuple[Estimator, ...]
    replayed: bool
    candidates: list[AnyCandidate]
    baselines: list[AnyCandidate]
    model_options: tuple[RewardModelKind, Structure, int, float, int]
    predictions: SuppliedPredictions | None
    bootstrap: int
    seed: int
    progress: Progress

    def __call__(self, view: LogView, events: int) -> Figures:
        if self.replayed:
            for candidate in self.candidates:
                check_replayable(candidate)
        model = self.model(view, events)
        covariance = coefficient_covariance(self.estimators, model)
        block = learning_block(events)
        passes = [
            _CandidatePass(
                Run(c, block=block, weighted=bool(self.estimators), replay=self.replayed),
                EstimatorRun(
                    self.estimators,
                    bootstrap=self.bootstrap,
                    seed=self.seed,
                    model=model,
                    covariance=covariance,
                )
                if self.estimators
                else None,
                ReplayRun(events, bootstrap=self.bootstrap, seed=self.seed, checkpoints=50)
                if self.replayed
                else None,
            )
            for c in [*self.baselines, *self.candidates]
        ]
        observed = _Observed(self.bootstrap, self.seed)
        check = None if model is None else ModelCheck(model)
        draws = replay_draws(self.seed)

        class Everyone:
            def start(self, chunk: LoggedEvents) -> None:
                u = draws.random(len(chunk))  # every candidate's replay draws with the same
                observed.add(chunk)
                for one in passes:
                    one.start(chunk, u)

            def add(
                self, block: LoggedEvents, rows: slice, q: FloatArray | None, fold: IntArray | None
            ) -> None:
                for one in passes:
                    one.add(block, rows, q, fold)

        self.progress.stage(f"estimating {len(passes)} policies", events)
        estimation_pass(
            view.chunks,
            [Everyone()],
            model,
            check=check,
            covariance=covariance,
            progress=self.progress.advance,
        )
        reports = [one.report() for one in passes]
        baselines, candidates = reports[: len(self.baselines)], reports[len(self.baselines) :]
        return Figures(
            events=events,
            logging_policy=observed.estimate(),
            baselines=baselines,
            candidates=sorted(candidates, key=CandidateReport.ranking_value, reverse=True),
            reward_model=None if check is None else check.report(),
        )

    def model(self, view: LogView, events: int) -> Predictions | None:
        if not any(e.uses_model for e in self.estimators):
            return None
        if self.predictions is not None:
            return self.predictions
        kind, structure, folds, ridge, fold_seed = self.model_options
        self.progress.stage(f"fitting the reward model ({kind}, {structure})", events)
        return fit_reward_model(
            view.chunks,
            kind,
            structure=structure,
            folds=folds,
            ridge=ridge,
            fold_seed=fold_seed,
            progress=self.progress.advance,
        )


@dataclass
class _CandidatePass:
    """One candidate (or baseline) in the estimation pass: its probabilities for each chunk
    computed once, for the weighting estimators and for replay."""

    run: Run
    estimates: EstimatorRun | None
    replay: ReplayRun | None

    def start(self, chunk: LoggedEvents, u: FloatArray) -> None:
        """The candidate's probabilities for the chunk (computed once), and its replay."""
        pi = self.run.probabilities(chunk)
        # The weighting estimators check each block as they read it, before any figure is
        # reported; replay alone reads the chunk here, unchecked otherwise.
        check = checked_target if self.estimates is None else target_array
        self.pi = None if pi is None else check(pi, chunk)
        if self.replay is not None:
            self.replay.add(chunk, self.run.matches(chunk, self.pi, u))

    def add(
        self, block: LoggedEvents, rows: slice, q: FloatArray | None, fold: IntArray | None
    ) -> None:
        if self.estimates is not None:
            assert self.pi is not None
            self.estimates.add(block, self.pi[rows], q, fold)

    def report(self) -> CandidateReport:
        estimates = {} if self.estimates is None else self.estimates.estimates()
        curve = None
        if self.replay is not None:
            result = self.replay.result()
            estimates["replay"] = result.estimate
            curve = result.curve()
        learned = self.run.learned()
        if learned is not None and learned.changed is False:
            note = (
                f"This learning candidate's probabilities never changed while it learned from "
                f"{learned.events} events: its estimates are those of the untrained policy."
            )
            estimates = {
                name: _with_warning(e, note) if name != "replay" else e
                for name, e in estimates.items()
            }
        return CandidateReport(self.run.label, self.run.learning, estimates, curve, learned)


def _with_warning(estimate: Estimate, note: str) -> Estimate:
    return Estimate(
        estimator=estimate.estimator,
        value=estimate.value,
        normal_ci=estimate.normal_ci,
        bootstrap_ci=estimate.bootstrap_ci,
        n=estimate.n,
        effective_sample_size=estimate.effective_sample_size,
        diagnostics=estimate.diagnostics,
        warnings=(*estimate.warnings, note),
    )


class _Observed:
    """The logging policy's own value: the mean reward of the logged decisions, with the same
    intervals as the estimators'."""

    def __init__(self, bootstrap: int, seed: int) -> None:
        self.moments = StreamingMoments(1)
        self.bootstrap = PoissonBootstrap(bootstrap, 1, seed) if bootstrap else None

    def add(self, chunk: LoggedEvents) -> None:
        n = self.moments.n
        self.moments.add([chunk.rewards])
        if self.bootstrap is not None and len(chunk):
            keys = np.arange(n, n + len(chunk), dtype=np.uint64)
            self.bootstrap.add(chunk.rewards[:, None], keys)

    def estimate(self) -> Estimate:
        n = self.moments.n
        value = float(self.moments.mean[0]) if n else math.nan
        se = standard_error(float(self.moments.covariance()[0, 0]), n)
        bootstrap = None
        if self.bootstrap is not None:
            bootstrap = percentile_interval(self.bootstrap.means()[:, 0])
        return Estimate(
            estimator="observed",
            value=value,
            normal_ci=normal_interval(value, se),
            bootstrap_ci=bootstrap,
            n=n,
            effective_sample_size=float(n),
            diagnostics={"n": float(n)},
        )


def _sessions(
    view: LogView,
    candidates: list[AnyCandidate],
    baselines: list[AnyCandidate],
    estimators: tuple[str, ...],
    n_states: int | None,
    gamma: float,
    bootstrap: int,
    seed: int,
    progress: Progress,
) -> Figures:
    """Figures of a log of sessions: fixed policies only, each by a table ``pi(a | s)``."""
    if n_states is None:
        raise ValueError("a log of sessions needs n_states")
    n_arms = len(view.cache.summary.arm_names)
    reports = []
    for candidate in [*baselines, *candidates]:
        table = state_table(candidate, n_states, n_arms)
        progress.stage(f"estimating {candidate.label}", None)
        estimates = estimate_sessions(
            view.chunks,
            table,
            estimators,
            n_states=n_states,
            gamma=gamma,
            bootstrap=bootstrap,
            seed=seed,
            progress=progress.advance,
        )
        reports.append(CandidateReport(candidate.label, False, estimates))
    observed = observed_return(
        view.chunks, n_states=n_states, n_arms=n_arms, gamma=gamma, bootstrap=bootstrap, seed=seed
    )
    events = view.counts()[0]
    return Figures(
        events=events,
        logging_policy=observed,
        baselines=reports[: len(baselines)],
        candidates=sorted(
            reports[len(baselines) :], key=CandidateReport.ranking_value, reverse=True
        ),
    )


def state_table(candidate: AnyCandidate, n_states: int, n_arms: int) -> FloatArray:
    """``pi(a | s)`` of a fixed candidate for every state, as a ``(n_states, K)`` table."""
    if isinstance(candidate, FixedDistribution):
        raise ValueError(
            f"candidate {candidate.label!r}: a distribution per event evaluates on bandit logs; "
            "a log of sessions needs a policy of the states (e.g. a qlearning policy's to_dict())"
        )
    eligible = np.ones((n_states, n_arms), dtype=bool)
    if isinstance(candidate, Baseline):
        return candidate.rows(eligible)
    if candidate.learning:
        raise ValueError(
            f"candidate {candidate.label!r} has no learned state: the sequential estimators "
            "evaluate a fixed policy (give its state, e.g. a qlearning policy's to_dict())"
        )
    policy = candidate.fresh_policy()
    return policy.batch_probabilities(np.arange(n_states), eligible)
