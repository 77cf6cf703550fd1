"""The one streaming pass of the bandit estimators: for each target, the columns of each of its
estimators (:mod:`sdm_core.ope.estimators`) accumulated chunk by chunk.

Memory stays flat in the log's length. ``source()`` is read once to fit the reward model (only
for estimators that use one; once per Newton iteration for ``reward_model="logistic"``), then
once more, the estimation pass, in which ``target`` is called exactly once per chunk, in log
order, and every figure is accumulated block by block: each estimator's columns' means and
co-moments, the Poisson bootstrap's replicate sums of them, the diagnostics. The pass itself
knows no estimator: each adds its own columns and makes its own estimate of their moments.

Intervals, both at 95% (:mod:`sdm_core.ope.uncertainty`): normal, ``V +- 1.96 se``; and the
percentile interval of the Poisson bootstrap, each event's weights keyed by its position among
the events of the pass. The reward model is not refitted per replicate: the DR family needs no
refit (its correction term carries the model's error), and each DM replicate adds an independent
normal draw with the model's delta-method variance, a linearised parametric bootstrap of its
coefficients (exact for ridge, whose ``q_hat`` is linear in them).

>>> import numpy as np
>>> from sdm_core.ope.logs import LoggedEvents
>>> log = LoggedEvents(arm_names=("a", "b"), event_ids=np.array(["e1", "e2", "e3", "e4"]),
...     timestamps=np.full(4, np.nan), arms=np.array([0, 1, 0, 1]),
...     propensities=np.full(4, 0.5), rewards=np.array([1.0, 0.0, 1.0, 1.0]),
...     eligible=np.ones((4, 2), dtype=bool))
>>> always_a = lambda chunk: np.tile([1.0, 0.0], (len(chunk), 1))
>>> result = estimate_bandit(lambda: [log], always_a, ["ips", "snips"], bootstrap=0)
>>> result["ips"].value, result["snips"].value, result["ips"].effective_sample_size
(1.0, 1.0, 2.0)
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from typing import Protocol

import numpy as np

from sdm_core.learner import FloatArray, IntArray
from sdm_core.ope.checks import SUM_TOLERANCE, check_distributions
from sdm_core.ope.estimate import Estimate
from sdm_core.ope.estimators import (
    BANDIT_ESTIMATORS,
    Estimator,
    ModelVariance,
    Shared,
    Terms,
    parse_estimators,
)
from sdm_core.ope.logs import LoggedEvents, blocks
from sdm_core.ope.model_error import CoefficientCovariance, ModelCheck, Sensitivity
from sdm_core.ope.numerics import squares
from sdm_core.ope.reward_model import (
    REWARD_MODELS,
    STRUCTURES,
    Predictions,
    RewardModel,
    RewardModelKind,
    Structure,
    check_folds,
    fit_reward_model,
)
from sdm_core.ope.uncertainty import (
    PoissonBootstrap,
    StreamingMoments,
    check_bootstrap,
    effective_sample_size,
    ess_warning,
    normal_interval,
    percentile_interval,
    standard_error,
)

#: The target's probability of each arm for each event of a chunk, ``(n, K)``.
TargetProbabilities = Callable[[LoggedEvents], FloatArray]
#: Each call starts a fresh pass over the log.
LogSource = Callable[[], Iterable[LoggedEvents]]

#: Flag an effective sample size below this many events (or below
#: :data:`~sdm_core.ope.uncertainty.ESS_SHARE` of them).
ESS_MIN = 30.0
#: The mean weight is flagged outside this range when it is also 3 standard errors from 1.
MEAN_WEIGHT_RANGE = (0.8, 1.2)
#: Events processed at once in the estimation pass: their (n, K) columns fit in L2 cache.
BLOCK = 16384


def estimate_bandit(
    source: LogSource,
    target: TargetProbabilities,
    estimators: Sequence[str | Estimator] = BANDIT_ESTIMATORS,
    *,
    reward_model: RewardModelKind | Predictions = "ridge",
    structure: Structure = "per_arm",
    folds: int = 2,
    ridge: float = 1.0,
    fold_seed: int = 0,
    bootstrap: int = 200,
    seed: int = 0,
    progress: Callable[[int], None] | None = None,
) -> dict[str, Estimate]:
    """Estimate the value of the ``target`` policy on a bandit log with each of ``estimators``.

    Parameters:
        source: each call returns a fresh pass over the log's chunks (e.g.
            ``lambda: read_parquet(path)``); read once to estimate, and before that once to fit
            the reward model for the estimators that use one (once per Newton iteration for
            ``"logistic"``).
        target: the target's probabilities ``(n, K)`` for a chunk; called exactly once per chunk,
            in log order, in the estimation pass only, so it may be a policy that learns as it
            goes.
        estimators: names or specs of :data:`~sdm_core.ope.estimators.ESTIMATORS`
            (``"switch_dr:lambda=100"``), or estimator objects.
        reward_model: ``"ridge"`` or ``"logistic"`` (rewards in [0, 1]), fitted for the
            estimators that use a model; or the predictions themselves (a fitted
            :class:`~sdm_core.ope.reward_model.RewardModel`, or
            :class:`~sdm_core.ope.reward_model.SuppliedPredictions`).
        structure, folds, ridge, fold_seed: of the fitted reward model
            (:func:`~sdm_core.ope.reward_model.fit_reward_model`).
        bootstrap: Poisson bootstrap replicates; 0 skips the bootstrap interval.
        seed: seed of the bootstrap weights; the same seed gives the same interval however the
            log is cut into chunks.
        progress: called with the number of events of each chunk read, in every pass.

    Returns:
        An :class:`~sdm_core.ope.estimate.Estimate` per estimator, by spec, in the order asked,
        with diagnostics ``n``, ``matched`` (events with ``pi_e(a_i|x_i) > 0``),
        ``min_propensity``, ``max_weight``, ``mean_weight``, ``unsupported_mass`` (the share of
        the target's probability on arms the logger could not choose), ``skipped`` (events
        without a reward); for the estimators that use a model ``reward_model_rmse`` (held out,
        by cross-fitting); for DM ``reward_model_se``, the standard error its interval adds for
        the model's own error; for the tuned ones ``lambda`` (JSON ``null`` for infinity) and
        ``modified_share``, the share of events whose weight it changed.

    Raises ValueError for an unknown estimator or reward model, bad parameters, target
    probabilities of the wrong shape, negative or not summing to 1, and logs whose arms or
    propensities are out of range.
    """
    chosen = parse_estimators(estimators)
    check_model_options(reward_model, structure, folds, ridge)
    check_bootstrap(bootstrap)
    model = predictions_for(
        chosen, source, reward_model, structure, folds, ridge, fold_seed, progress
    )
    covariance = coefficient_covariance(chosen, model)
    run = EstimatorRun(chosen, bootstrap=bootstrap, seed=seed, model=model, covariance=covariance)

    class OneTarget:
        def start(self, chunk: LoggedEvents) -> None:
            self.pi = target_array(target(chunk), chunk)

        def add(
            self, block: LoggedEvents, rows: slice, q: FloatArray | None, fold: IntArray | None
        ) -> None:
            run.add(block, self.pi[rows], q, fold)

    estimation_pass(source, [OneTarget()], model, covariance=covariance, progress=progress)
    return run.estimates()


def coefficient_covariance(
    estimators: Sequence[Estimator], model: Predictions | None
) -> CoefficientCovariance | None:
    """The covariance of the model's coefficients, if a fitted model's error widens some
    estimator's interval."""
    if isinstance(model, RewardModel) and any(e.model_variance for e in estimators):
        return CoefficientCovariance(model)
    return None


def check_model_options(
    reward_model: RewardModelKind | Predictions, structure: str, folds: int, ridge: float
) -> None:
    """A ValueError naming the reward model option that is wrong."""
    if isinstance(reward_model, str) and reward_model not in REWARD_MODELS:
        raise ValueError(
            f"unknown reward model {reward_model!r}; expected one of {list(REWARD_MODELS)}"
        )
    if structure not in STRUCTURES:
        raise ValueError(
            f"unknown reward model structure {structure!r}; expected one of {list(STRUCTURES)}"
        )
    check_folds(folds)
    if not ridge > 0.0:
        raise ValueError(f"ridge must be positive, got {ridge}")


def predictions_for(
    estimators: Sequence[Estimator],
    source: LogSource,
    reward_model: RewardModelKind | Predictions,
    structure: Structure,
    folds: int,
    ridge: float,
    fold_seed: int,
    progress: Callable[[int], None] | None,
) -> Predictions | None:
    """The reward predictions the estimators need: ``None`` if none uses a model, the given
    predictions, or a model fitted on the log (its own passes)."""
    if not any(estimator.uses_model for estimator in estimators):
        return None
    if not isinstance(reward_model, str):
        return reward_model
    return fit_reward_model(
        source,
        reward_model,
        structure=structure,
        folds=folds,
        ridge=ridge,
        fold_seed=fold_seed,
        progress=progress,
    )


class Consumer(Protocol):
    """Something that reads every chunk of the estimation pass: the whole chunk first (the
    place to call a target, once per chunk), then each of its blocks with the reward model's
    predictions ``q`` for it and the events' folds (``None`` without a fitted model)."""

    def start(self, chunk: LoggedEvents) -> None: ...

    def add(
        self, block: LoggedEvents, rows: slice, q: FloatArray | None, fold: IntArray | None
    ) -> None: ...


def estimation_pass(
    source: LogSource,
    consumers: Sequence[Consumer],
    model: Predictions | None,
    *,
    check: ModelCheck | None = None,
    covariance: CoefficientCovariance | None = None,
    progress: Callable[[int], None] | None = None,
) -> None:
    """One pass over the log, in blocks of :data:`BLOCK` events whose columns stay in cache
    while every consumer reads them: each block's predictions made once, for every consumer,
    compared with the rewards in ``check``, and the model's residuals added to ``covariance``."""
    for chunk in source():
        for consumer in consumers:
            consumer.start(chunk)
        start = 0
        for block in blocks(chunk, BLOCK):
            rows = slice(start, start + len(block))
            start += len(block)
            fold = q = None
            if len(block) and model is not None:
                fold = model.folds_of(block) if isinstance(model, RewardModel) else None
                q = model.predict(block, fold)
                if check is not None:
                    check.add(block, q, fold)
                if covariance is not None and fold is not None:
                    covariance.add(block, fold)
            for consumer in consumers:
                consumer.add(block, rows, q, fold)
        if progress is not None:
            progress(len(chunk))


def target_array(probabilities: FloatArray, chunk: LoggedEvents) -> FloatArray:
    """``probabilities`` as a float array if it has the ``(n, K)`` shape of a target for
    ``chunk``; a ValueError otherwise."""
    pi = np.asarray(probabilities, dtype=np.float64)
    n, K = len(chunk), chunk.n_arms
    if pi.shape != (n, K):
        raise ValueError(
            f"target probabilities must have shape (events, arms) = ({n}, {K}) for this chunk, "
            f"got {pi.shape}"
        )
    return pi


def checked_target(probabilities: FloatArray, chunk: LoggedEvents) -> FloatArray:
    """``probabilities`` as a float array if it is a valid ``(n, K)`` target for ``chunk``:
    non-negative, finite, each row summing to 1; a ValueError naming the event otherwise."""
    pi = target_array(probabilities, chunk)
    for start in range(0, len(chunk), BLOCK):  # in blocks that stay in cache
        check_distributions(pi[start : start + BLOCK], _namer(chunk, start))
    return pi


def _namer(chunk: LoggedEvents, offset: int) -> Callable[[int], str]:
    """Names row ``i`` of a block starting at ``offset`` of ``chunk`` in messages."""
    return lambda i: chunk.describe(offset + i)


class EstimatorRun:
    """A target's estimators over one group of events (the whole log, or one slot): their
    columns, the shared diagnostics, and the bootstrap of every estimator's columns at once."""

    def __init__(
        self,
        estimators: Sequence[Estimator],
        *,
        bootstrap: int,
        seed: int,
        model: Predictions | None,
        covariance: CoefficientCovariance | None = None,
    ) -> None:
        self.estimators = tuple(estimators)
        self.seed = seed
        self.moments = [
            StreamingMoments(e.n_columns(), diagonal=not e.covariances) for e in self.estimators
        ]
        self.weights = StreamingMoments(1)  # of w: the ESS and the mean weight
        widths = [e.bootstrapped() for e in self.estimators]
        self.offsets = np.cumsum([0, *widths])
        self.bootstrap = (
            PoissonBootstrap(bootstrap, int(self.offsets[-1]), seed) if bootstrap else None
        )
        self.uses_model = any(e.uses_model for e in self.estimators)
        self.covariance = covariance
        self.sensitivity: Sensitivity | None = None
        corrections = [e.n_model_weights() for e in self.estimators]
        if covariance is not None and isinstance(model, RewardModel):
            self.sensitivity = Sensitivity(model, sum(corrections))
        self.corrections = np.cumsum([0, *corrections])
        self.n_arms: int | None = None
        self.matched = self.skipped = 0
        self.min_propensity = math.inf
        self.max_weight = 0.0
        self.unsupported = 0.0
        self.squared_error = 0.0

    @property
    def n(self) -> int:
        return self.weights.n

    def add(
        self, chunk: LoggedEvents, pi: FloatArray, q: FloatArray | None, fold: IntArray | None
    ) -> None:
        """Add a block of events, the target's probabilities for it (checked here, while the
        block is in cache: the target is read from memory once), the reward model's predictions
        and the events' folds."""
        self.skipped += chunk.skipped
        if not len(chunk):
            return
        check_log(chunk, self.n_arms)
        check_distributions(pi, chunk.describe)
        self.n_arms = chunk.n_arms
        if self.uses_model and q is None:
            raise ValueError("these estimators need reward predictions, and none were made")
        t = Terms(chunk, pi, q)
        self.matched += int(np.count_nonzero(t.pi_a))
        self.min_propensity = min(self.min_propensity, float(chunk.propensities.min()))
        self.max_weight = max(self.max_weight, float(t.w.max()))
        self.unsupported += unsupported_mass(chunk, pi)
        if self.uses_model:
            self.squared_error += squares(t.residual)
        replicated = []
        for estimator, moments in zip(self.estimators, self.moments, strict=True):
            columns = estimator.columns(t)
            moments.add(columns)
            replicated += columns[: estimator.bootstrapped()]
        if self.bootstrap is not None:  # each event's weights keyed by its position in the pass
            keys = np.arange(self.n, self.n + len(chunk), dtype=np.uint64)
            self.bootstrap.add(np.column_stack(replicated), keys)
        if self.sensitivity is not None and fold is not None and q is not None:
            weights = [w for e in self.estimators for w in e.model_weights(t)]
            self.sensitivity.add(chunk, fold, pi, q, weights)
        self.weights.add([t.w])

    def shared(self) -> Shared:
        n, mean_w = self.n, float(self.weights.mean[0])
        mean_w2 = (float(self.weights.M2[0, 0]) + n * mean_w**2) / n if n else math.nan
        return Shared(n, mean_w if n else math.nan, mean_w2, self.max_weight)

    def model_variance(self, j: int) -> ModelVariance | None:
        """The variance the model's error adds to each estimate estimator ``j`` considers,
        computed for the one it asks for."""
        sensitivity, covariance = self.sensitivity, self.covariance
        if sensitivity is None or covariance is None or not self.estimators[j].model_variance:
            return None
        first, last = int(self.corrections[j]), int(self.corrections[j + 1])

        def variance(k: int) -> float:
            # DM's weights are all 0: its gradient is the base alone
            return covariance.variance(sensitivity.gradient(None if first == last else first + k))

        return variance

    def estimates(self) -> dict[str, Estimate]:
        shared = self.shared()
        n = shared.n
        ess = effective_sample_size(n * shared.mean_w, n * shared.mean_w2) if n else 0.0
        diagnostics = {
            "n": float(n),
            "matched": float(self.matched),
            "min_propensity": self.min_propensity if n else math.nan,
            "max_weight": self.max_weight if n else math.nan,
            "mean_weight": shared.mean_w,
            "unsupported_mass": self.unsupported / n if n else math.nan,
            "skipped": float(self.skipped),
        }
        means = None if self.bootstrap is None else self.bootstrap.means()
        results = {}
        for j, (estimator, moments) in enumerate(zip(self.estimators, self.moments, strict=True)):
            extra: dict[str, float] = {}
            if estimator.uses_model:
                extra["reward_model_rmse"] = math.sqrt(self.squared_error / n) if n else math.nan
            nan = math.nan
            value, se, bootstrap_ci = nan, nan, None if means is None else (nan, nan)
            warnings = ["The log has no events: there is nothing to estimate from."]
            if n:
                fit = estimator.fit(
                    moments.mean, moments.covariance(), shared, self.model_variance(j)
                )
                value, se = fit.value, standard_error(fit.variance, n)
                if fit.model_se:
                    se = math.hypot(se, fit.model_se)  # the events' and the model's, independent
                extra |= fit.diagnostics
                warnings = self._warnings(estimator, shared, ess) + estimator.warnings(fit, shared)
                if means is not None:
                    columns = means[:, self.offsets[j] : self.offsets[j + 1]]
                    bootstrap_ci = self._bootstrap_interval(fit.replicate(columns), fit.model_se)
            results[estimator.spec] = Estimate(
                estimator=estimator.spec,
                value=value,
                normal_ci=normal_interval(value, se),
                bootstrap_ci=bootstrap_ci,
                n=n,
                effective_sample_size=ess if estimator.weighted else float(n),
                diagnostics={**diagnostics, **extra},
                warnings=tuple(warnings),
            )
        return results

    def _bootstrap_interval(self, replicates: FloatArray, model_se: float) -> tuple[float, float]:
        """The percentile interval of the replicates; ``model_se`` (DM) adds a normal draw."""
        if model_se > 0.0:
            noise = np.random.default_rng([self.seed, 1, 0]).standard_normal(len(replicates))
            replicates = replicates + model_se * noise
        return percentile_interval(replicates)

    def _warnings(self, estimator: Estimator, shared: Shared, ess: float) -> list[str]:
        n, found = shared.n, []
        share = self.unsupported / n
        if share > 1e-9:
            found.append(
                f"The target puts {100 * share:.3g}% of its probability on arms the logging "
                "policy could not choose (probability 0 or not eligible), so no log can support "
                f"those choices: {estimator.unsupported} and the estimate is biased."
            )
        if estimator.weighted:
            low_ess = ess_warning(ess, n, "events", ESS_MIN)
            if low_ess is not None:
                found.append(low_ess)
            se_w = standard_error(float(self.weights.covariance()[0, 0]), n)
            low, high = MEAN_WEIGHT_RANGE
            if not low <= shared.mean_w <= high and abs(shared.mean_w - 1.0) > 3.0 * se_w:
                found.append(
                    f"The mean importance weight is {shared.mean_w:.3g}, far from 1 (what it "
                    "averages to when the logged propensities are right and the target is "
                    "supported): check the propensities and the target's support."
                )
        return found


def check_log(chunk: LoggedEvents, n_arms: int | None) -> None:
    """A ValueError unless the chunk's arms and propensities are in range (and its arms those
    of earlier chunks)."""
    K = chunk.n_arms
    if n_arms is not None and n_arms != K:
        raise ValueError(f"the log's chunks have different numbers of arms ({n_arms}, {K})")
    a, p = chunk.arms, chunk.propensities
    if not (a.min() >= 0 and a.max() < K):
        raise ValueError(f"logged arms must be indices in [0, {K}), got [{a.min()}, {a.max()}]")
    if not (p.min() > 0.0 and p.max() <= 1.0 + SUM_TOLERANCE):
        raise ValueError(
            f"logged propensities must lie in (0, 1], got [{p.min():g}, {p.max():g}]; an event "
            "with propensity 0 could not have been logged"
        )


def unsupported_mass(chunk: LoggedEvents, pi: FloatArray) -> float:
    """The target's total probability, over the chunk's events, on arms the logger could not
    choose: probability 0 where the full logging distribution is known, or not eligible."""
    logged = chunk.probabilities
    unsupported = None if logged is None or logged.min() > 0.0 else logged <= 0.0
    if not chunk.eligible.all():
        unsupported = ~chunk.eligible if unsupported is None else unsupported | ~chunk.eligible
    if unsupported is None or not unsupported.any():
        return 0.0
    return float(pi[unsupported].sum())
