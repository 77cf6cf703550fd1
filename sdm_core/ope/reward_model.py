"""The reward model ``q_hat(x, a)`` of the direct and doubly robust estimators, cross-fitted and
fitted from streamed sufficient statistics, or supplied by the user.

The direct method (DM) and the doubly robust family (DR, SNDR, Switch-DR, DRos) of
:mod:`sdm_core.ope.estimators` need an estimate of the mean reward ``q(x, a) = E[r | x, a]``.
An event's features for arm ``a`` are ``phi_a = [x_a, 1]`` (:class:`Design`): its context (for
per-arm contexts ``(n, K, d)``, the row ``x_{i,a}`` of the arm in question, the arm's *action
features*), followed by a one-hot code of its slot when the log has several, and a constant.
Two structures:

- ``"per_arm"``: one model per arm, ``eta = theta_a . phi_a``, each with its own unpenalized
  intercept. A context-free log gets exactly the per-arm mean reward.
- ``"pooled"``: one model over all arms, ``eta = theta . phi_a``: the arms share the
  coefficients of their features, which is what action features are for (an action with few
  events, or none, is predicted from the others that share its features), with one unpenalized
  intercept. On a log whose context is shared by the arms, the arm itself is one-hot coded
  among the features, so that the arms still differ, shrunk toward each other by the penalty.

and two links:

- ``"ridge"``: ``q_hat = eta``, minimising ``sum_i (r_i - eta_i)^2 + ridge |coefficients|^2``
  (the intercepts unpenalized): the sufficient statistics ``A = sum phi phi^T`` and
  ``b = sum r phi`` of each fold and arm are accumulated chunk by chunk in one pass, then one
  linear solve per model.
- ``"logistic"``: ``q_hat = sigmoid(eta)`` for rewards in [0, 1], the penalized likelihood
  maximised by Newton's method (iteratively reweighted least squares): each iteration is one
  streamed pass accumulating the gradient ``sum (r - p) phi`` and Hessian
  ``sum p (1 - p) phi phi^T`` at the current coefficients, then one Newton step.

The intercepts are never penalized. That is what keeps the model calibrated on rare rewards: at
the optimum the score equation of an unpenalized intercept reads ``sum_i (r_i - q_hat_i) = 0``
over its training events, so the mean prediction is the mean reward, however rare. A penalized
intercept is pulled toward ``eta = 0`` (``q = 1/2``) by ``ridge * c`` against a score of the
order of the number of rewards: with 25 clicks an arm's rate comes out 20% too high. Where the
training rewards of a model (per arm: of an arm) are all 0 or all 1, the unpenalized likelihood
has no finite optimum; the model then predicts that constant, the optimum's limit.

Cross-fitting (Chernozhukov et al. 2018; for off-policy evaluation Narita, Yasui and Yata 2019,
and the ``n_folds`` option of Open Bandit Pipeline's ``RegressionModel.fit_predict``, Saito et al.
2021): every event is put in one of ``folds`` folds by a hash of its ``event_id`` mixed with
``fold_seed`` (so every pass, and every run with the same seed, agrees without storing anything
per event), and the model ``f`` is fitted on all folds but ``f``. An event of fold ``f`` is always
predicted by model ``f``, which never saw it, so its DR correction ``r - q_hat`` is not shrunk by
overfitting. Memory is ``O(folds^2 K d^2)`` however long the log.

Instead of a fitted model, the user may supply the predictions (Open Bandit Pipeline's
``estimated_rewards_by_reg_model``) as an arm column of the log: :class:`SuppliedPredictions`.
Either way :mod:`sdm_core.ope.model_error` reports the model's error (held out, when
cross-fitted) next to a constant predictor's, and the variance its own error adds to the
estimates that lean on it.

References:
    Victor Chernozhukov et al. "Double/debiased machine learning for treatment and structural
    parameters." The Econometrics Journal, 2018.
    Yusuke Narita, Shota Yasui and Kohei Yata. "Efficient Counterfactual Learning from Bandit
    Feedback." AAAI 2019.
    Yuta Saito, Shunsuke Aihara, Megumi Matsutani and Yusuke Narita. "Open Bandit Dataset and
    Pipeline: Towards Realistic and Reproducible Off-Policy Evaluation." NeurIPS 2021 Datasets
    and Benchmarks (``obp.ope.RegressionModel``).

>>> import numpy as np
>>> from sdm_core.ope.logs import LoggedEvents
>>> chunk = LoggedEvents(arm_names=("a", "b"), event_ids=np.array([f"e{i}" for i in range(8)]),
...     timestamps=np.full(8, np.nan), arms=np.array([0, 1] * 4), propensities=np.full(8, 0.5),
...     rewards=np.array([1.0, 0.0, 1.0, 1.0, 0.0, 0.0, 1.0, 1.0]), eligible=np.ones((8, 2), bool))
>>> model = fit_reward_model(lambda: [chunk], "ridge", folds=2)
>>> q_hat = model.predict(chunk)  # each event's per-arm means from the other fold
>>> q_hat.shape, bool(np.all((0.0 <= q_hat) & (q_hat <= 1.0)))
((8, 2), True)
"""

from __future__ import annotations

from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
from numpy.typing import NDArray

from sdm_core.learner import BoolArray, FloatArray, IntArray
from sdm_core.ope.hashing import hash_ids, seeded
from sdm_core.ope.logs import LoggedEvents
from sdm_core.ope.numerics import matvec, thin_matmul

RewardModelKind = Literal["ridge", "logistic"]
REWARD_MODELS: tuple[RewardModelKind, ...] = ("ridge", "logistic")
Structure = Literal["per_arm", "pooled"]
STRUCTURES: tuple[Structure, ...] = ("per_arm", "pooled")
#: Newton passes at most for ``"logistic"``; it stops earlier once a step changes no
#: coefficient by more than :data:`LOGISTIC_TOLERANCE`.
LOGISTIC_ITERATIONS = 10
LOGISTIC_TOLERANCE = 1e-7


def assign_folds(events: NDArray[Any], folds: int, seed: int = 0) -> IntArray:
    """The fold of each event, in ``[0, folds)``: its id's hash (or the hashes themselves,
    ``uint64``; :func:`~sdm_core.ope.hashing.hash_ids`) mixed with ``seed`` by SplitMix64, so
    that the residue mod ``folds`` uses well-mixed bits. Every pass over a log, in every process,
    agrees; another seed draws other folds.

    >>> assign_folds(np.array(["e1", "e2", "e3", "a-much-longer-event-id"]), 2).tolist()
    [0, 1, 0, 0]
    >>> assign_folds(np.array(["e2"]), 2).tolist()  # alone, in an array of another width
    [1]
    """
    keys = events if events.dtype == np.uint64 else hash_ids(events)
    folds_of: IntArray = (seeded(keys, seed) % np.uint64(folds)).astype(np.int64)
    return folds_of


@dataclass(frozen=True)
class RewardModel:
    """Cross-fitted reward models: model ``f`` never saw the events of fold ``f``.

    Attributes:
        kind: ``"ridge"`` (``q = eta``) or ``"logistic"`` (``q = sigmoid(eta)``).
        structure: ``"per_arm"`` or ``"pooled"`` (see the module docstring).
        theta: ``(folds, K, p)``, the coefficients of model ``f`` on arm ``a``'s features
            ``phi_a`` (the same for every arm, pooled); the last is the intercept.
        hessian: the penalized Hessian of each model's objective (ridge: ``A + penalty``;
            logistic: at the last Newton iterate), the "bread" of its sandwich covariance:
            ``(folds, K, p, p)`` per arm, ``(folds, p, p)`` pooled.
        constant: ``(folds, K)``, NaN where model ``f`` predicts arm ``a``; else the constant it
            predicts instead (the mean reward of its training events for an arm it has no
            events of, or the 0 or 1 of training rewards that are all 0 or all 1).
        counts: ``(folds, K)``, the training events of model ``f`` that played arm ``a``.
        fold_means: ``(folds,)``, the mean reward of model ``f``'s training events: the held-out
            constant predictor its error is compared with.
        design: how each event's features are made (:class:`Design`).
        fold_seed: the seed of the fold assignment.
    """

    kind: RewardModelKind
    structure: Structure
    theta: FloatArray
    hessian: FloatArray
    constant: FloatArray
    counts: IntArray
    fold_means: FloatArray
    design: Design
    fold_seed: int

    @property
    def folds(self) -> int:
        return int(self.theta.shape[0])

    @property
    def n_arms(self) -> int:
        return int(self.theta.shape[1])

    @property
    def trained(self) -> BoolArray:
        """``(folds, K)``: where the model predicts (not a constant)."""
        trained: BoolArray = np.isnan(self.constant)
        return trained

    def folds_of(self, chunk: LoggedEvents) -> IntArray:
        """The fold of every event of ``chunk``."""
        return assign_folds(chunk.hashes(), self.folds, self.fold_seed)

    def predict(self, chunk: LoggedEvents, folds: IntArray | None = None) -> FloatArray:
        """``q_hat(x_i, a)`` of every event and arm, ``(n, K)``, each event by the model of its
        fold (the one that did not see it). ``folds``: the events' folds, if already known."""
        fold = self.folds_of(chunk) if folds is None else folds
        x = self.design.features(chunk)
        intercept = self.theta[:, :, -1]
        if x is None:
            eta: FloatArray = intercept[fold]
        else:
            # Every fold's model on every event in one product, then each event's own fold: with
            # few folds this costs less than gathering the rows of each fold.
            weights = self.theta[:, :, :-1]  # (F, K, d)
            if x.ndim == 2:  # one context shared by the arms
                every = thin_matmul(x, weights.reshape(-1, weights.shape[2]).T).reshape(
                    len(x), self.folds, self.n_arms
                )
            else:  # row a of x_i is arm a's context
                every = np.einsum("nkd,fkd->nfk", x, weights)
            eta = every[:, 0] + intercept[0]
            for f in range(1, self.folds):
                np.copyto(eta, every[:, f] + intercept[f], where=(fold == f)[:, None])
        q = mean_of(eta, self.kind)
        if not self.trained.all():
            q = np.where(self.trained[fold], q, self.constant[fold])
        return q

    def solve(self, g: FloatArray) -> FloatArray:
        """``H^-1 g`` for a gradient ``g`` ``(folds, K, p)`` with respect to each model's
        coefficients on each arm's features, in the same per-arm form (0 where the model
        predicts a constant)."""
        g = np.where(self.trained[..., None], g, 0.0)
        if self.structure == "per_arm":
            return _solve(self.hessian, g, self.trained)
        pooled = _solve(self.hessian, g.sum(axis=1), np.all(self.trained, axis=1))
        return np.where(self.trained[..., None], pooled[:, None, :], 0.0)

    def small_sample_factors(self) -> FloatArray:
        """``(folds, K)``: MacKinnon and White's HC1 factor ``m / (m - p)`` of each model (``m``
        training events, ``p`` coefficients; per arm for per-arm models)."""
        if self.structure == "per_arm":
            m, p = self.counts.astype(np.float64), self.theta.shape[2]
        else:
            m = np.repeat(self.counts.sum(axis=1, keepdims=True), self.n_arms, axis=1)
            m, p = m.astype(np.float64), self.theta.shape[2]
        factors: FloatArray = np.where(m > p, m / np.maximum(m - p, 1.0), 1.0)
        return factors

    def describe(self) -> dict[str, Any]:
        return {
            "kind": self.kind,
            "structure": self.structure,
            "folds": self.folds,
            "fold_seed": self.fold_seed,
        }


@dataclass(frozen=True)
class SuppliedPredictions:
    """Reward predictions the user supplied (Open Bandit Pipeline's
    ``estimated_rewards_by_reg_model``): the arm column ``column`` of the log, ``(n, K)``."""

    column: str

    def predict(self, chunk: LoggedEvents, folds: IntArray | None = None) -> FloatArray:
        try:
            return chunk.arm_columns[self.column]
        except KeyError:
            raise ValueError(
                f"the log has no arm column {self.column!r} of reward predictions"
            ) from None

    def describe(self) -> dict[str, Any]:
        return {"kind": "supplied", "column": self.column}


Predictions = RewardModel | SuppliedPredictions


def fit_reward_model(
    source: Callable[[], Iterable[LoggedEvents]],
    kind: RewardModelKind = "ridge",
    *,
    structure: Structure = "per_arm",
    folds: int = 2,
    ridge: float = 1.0,
    fold_seed: int = 0,
    iterations: int = LOGISTIC_ITERATIONS,
    progress: Callable[[int], None] | None = None,
) -> RewardModel:
    """Fit the cross-fitted reward models on the log ``source()`` yields, streamed.

    Parameters:
        source: each call starts a fresh pass over the log: one pass for ``"ridge"``, one per
            Newton iteration (at most ``iterations``) for ``"logistic"``.
        kind: ``"ridge"`` or ``"logistic"`` (rewards in [0, 1]).
        structure: ``"per_arm"`` or ``"pooled"``.
        folds: number of cross-fitting folds, at least 2.
        ridge: the L2 penalty ``lambda > 0`` of every coefficient but the intercepts.
        fold_seed: seed of the fold assignment.
        iterations: Newton passes at most for ``"logistic"``.
        progress: called with the number of events of each chunk read, in every pass.

    Raises ValueError for bad parameters, for contexts that change shape within the log, and for
    rewards outside [0, 1] with ``"logistic"``.
    """
    if kind not in REWARD_MODELS:
        raise ValueError(f"unknown reward model {kind!r}; expected one of {list(REWARD_MODELS)}")
    if structure not in STRUCTURES:
        raise ValueError(
            f"unknown reward model structure {structure!r}; expected one of {list(STRUCTURES)}"
        )
    check_folds(folds)
    if not ridge > 0.0:
        raise ValueError(f"ridge must be positive, got {ridge}")
    if iterations < 1:
        raise ValueError(f"iterations must be at least 1, got {iterations}")
    stats = _pass(source, structure, folds, fold_seed, None, kind, progress)
    fit = _Fit(kind, structure, ridge, folds, stats.n_arms, stats.n_features)
    if kind == "ridge":
        coefficients, hessian = fit.newton_step(stats, fit.start())
    else:  # Newton's method from 0, each step one more pass at the new coefficients
        coefficients = fit.start()
        for iteration in range(iterations):
            if iteration:
                stats = _pass(
                    source, structure, folds, fold_seed, fit.per_arm(coefficients), kind, progress
                )
            step, hessian = fit.newton_step(stats, coefficients)
            coefficients = coefficients + step
            if np.abs(step).max(initial=0.0) <= LOGISTIC_TOLERANCE:
                break
    theta = fit.per_arm(coefficients)
    return RewardModel(
        kind,
        structure,
        theta,
        hessian,
        fit.constants(stats),
        stats.outside(stats.counts),
        stats.fold_means(),
        stats.design,
        fold_seed,
    )


@dataclass
class _Fit:
    """The solves of one fit. The coefficients are in the structure's own form: per arm
    ``(folds, K, p)``, pooled ``(folds, p)``."""

    kind: RewardModelKind
    structure: Structure
    ridge: float
    folds: int
    n_arms: int
    n_features: int

    def start(self) -> FloatArray:
        K, p = self.n_arms, self.n_features
        return np.zeros((self.folds, K, p) if self.structure == "per_arm" else (self.folds, p))

    def per_arm(self, coefficients: FloatArray) -> FloatArray:
        """The coefficients on each arm's features ``phi_a``, ``(folds, K, p)``."""
        if self.structure == "per_arm":
            return coefficients
        return np.repeat(coefficients[:, None, :], self.n_arms, axis=1)

    def newton_step(
        self, stats: _FoldStatistics, coefficients: FloatArray
    ) -> tuple[FloatArray, FloatArray]:
        """The step from ``coefficients`` to the minimum of the quadratic model of the penalized
        objective at them (ridge: its exact minimum, from 0), and the penalized Hessian."""
        A, b = stats.training(stats.A), stats.training(stats.b)
        active = np.isnan(self.constants(stats))
        penalty = _penalty(stats.n_features, self.ridge)
        if self.structure == "per_arm":
            hessian = A + np.diag(penalty)
            return _solve(hessian, b - penalty * coefficients, active), hessian
        hessian = A.sum(axis=1) + np.diag(penalty)  # one model: every arm's statistics
        gradient = b.sum(axis=1) - penalty * coefficients
        return _solve(hessian, gradient, np.all(active, axis=1)), hessian

    def constants(self, stats: _FoldStatistics) -> FloatArray:
        """What each model predicts for the arms it cannot fit (NaN where it fits)."""
        counts, sums = stats.outside(stats.counts), stats.outside(stats.reward_sums)
        means = stats.fold_means()
        constant = np.full(counts.shape, np.nan)
        if self.structure == "per_arm":
            n, s = counts, sums
            constant = np.where(counts == 0, means[:, None], constant)
        else:  # one model over all arms
            n = np.repeat(counts.sum(1, keepdims=True), counts.shape[1], axis=1)
            s = np.repeat(sums.sum(1, keepdims=True), counts.shape[1], axis=1)
            constant = np.where(n == 0, means[:, None], constant)
        if self.kind == "logistic":  # all 0 or all 1: the unpenalized optimum is at infinity
            degenerate = (n > 0) & ((s == 0) | (s == n))
            constant = np.where(degenerate, s / np.maximum(n, 1), constant)
        return constant


def _penalty(size: int, ridge: float) -> FloatArray:
    """The diagonal of the penalty: every coefficient but the intercept (the last)."""
    diagonal = np.full(size, ridge)
    diagonal[-1] = 0.0
    return diagonal


# -- streamed sufficient statistics ------------------------------------------------------------


@dataclass
class _FoldStatistics:
    """Per fold ``g`` and arm ``a`` (index ``[f, g, a]``, ``f`` the model that trains on fold
    ``g``): ``A = sum s phi phi^T`` and ``b = sum u phi`` over the events of fold ``g`` that played
    ``a``; ridge: ``s = 1``, ``u = r``; logistic, at model ``f``'s coefficients:
    ``s = p (1 - p)``, ``u = r - p``."""

    A: FloatArray
    b: FloatArray
    counts: IntArray  # (g, a)
    reward_sums: FloatArray  # (g, a)
    design: Design

    @property
    def n_arms(self) -> int:
        return int(self.A.shape[2])

    @property
    def n_features(self) -> int:
        return int(self.A.shape[3])

    def training(self, per_model_and_fold: FloatArray) -> FloatArray:
        """For each model ``f``, the sum of ``per_model_and_fold[f, g]`` (statistics at model
        ``f``'s coefficients) over the folds ``g != f`` it trains on."""
        folds = per_model_and_fold.shape[0]
        outside = (~np.eye(folds, dtype=bool)).astype(np.float64)
        total: FloatArray = np.einsum("fg,fg...->f...", outside, per_model_and_fold)
        return total

    def outside(self, per_fold: NDArray[Any]) -> NDArray[Any]:
        """For each model ``f``, the sum of ``per_fold[g]`` over the folds ``g != f``."""
        folds = per_fold.shape[0]
        outside = (~np.eye(folds, dtype=bool)).astype(per_fold.dtype)
        total: NDArray[Any] = np.einsum("fg,g...->f...", outside, per_fold)
        return total

    def fold_means(self) -> FloatArray:
        """``(folds,)``: the mean reward of model ``f``'s training events (NaN if none)."""
        n = self.outside(self.counts).sum(1).astype(np.float64)
        total = self.outside(self.reward_sums).sum(1)
        mean: FloatArray = np.divide(total, n, out=np.full_like(total, np.nan), where=n > 0)
        return mean


def _pass(
    source: Callable[[], Iterable[LoggedEvents]],
    structure: Structure,
    folds: int,
    fold_seed: int,
    theta: FloatArray | None,
    kind: RewardModelKind,
    progress: Callable[[int], None] | None,
) -> _FoldStatistics:
    """One pass over the log: the statistics of :class:`_FoldStatistics` (at ``theta`` for the
    logistic model, ``None`` for its first pass, where ``theta = 0``)."""
    stats: _FoldStatistics | None = None
    for chunk in source():
        if stats is None:
            stats = _empty_statistics(folds, Design.of(chunk, structure))
        if len(chunk):
            _accumulate(stats, chunk, fold_seed, theta, kind)
        if progress is not None:
            progress(len(chunk))
    return _empty_statistics(folds, Design(0, None, 0, False)) if stats is None else stats


def _empty_statistics(folds: int, design: Design) -> _FoldStatistics:
    K, p = design.n_arms, design.n_features
    return _FoldStatistics(
        A=np.zeros((folds, folds, K, p, p)),
        b=np.zeros((folds, folds, K, p)),
        counts=np.zeros((folds, K), dtype=np.int64),
        reward_sums=np.zeros((folds, K)),
        design=design,
    )


def _accumulate(
    stats: _FoldStatistics,
    chunk: LoggedEvents,
    fold_seed: int,
    theta: FloatArray | None,
    kind: RewardModelKind,
) -> None:
    folds, K = stats.counts.shape
    if chunk.n_arms != K:
        raise ValueError(f"the log's chunks have different numbers of arms ({K}, {chunk.n_arms})")
    x = stats.design.features(chunk)
    r = chunk.rewards
    if kind == "logistic" and not (r.min() >= 0.0 and r.max() <= 1.0):
        raise ValueError(
            "reward_model='logistic' needs rewards in [0, 1]; this log's rewards range over "
            f"[{r.min():g}, {r.max():g}] (use reward_model='ridge')"
        )
    fold = assign_folds(chunk.hashes(), folds, fold_seed)
    key = fold * K + chunk.arms
    stats.counts += np.bincount(key, minlength=folds * K).reshape(folds, K)
    stats.reward_sums += np.bincount(key, weights=r, minlength=folds * K).reshape(folds, K)
    p = stats.n_features
    # [phi, r] sorted by (fold, arm): each group's statistics are one product of a contiguous
    # block with itself, A = S^T S and b = S^T y in one.
    Z = chosen_features(chunk, x, extra=r)
    for g, a, block in groups(fold, chunk.arms, folds, K, Z):
        S, y = block[:, :p], block[:, p]
        if theta is None:
            ZZ = thin_matmul(block.T, block)
            A, b = ZZ[:p, :p], ZZ[:p, p]
            if kind == "logistic":  # the first Newton pass, at theta = 0: p = 1/2
                A, b = 0.25 * A, b - 0.5 * ZZ[:p, p - 1]  # S^T (y - 1/2); S^T 1 = ZZ[:p, p-1]
        for f in range(folds):
            if f == g:  # model f never sees fold f
                continue
            if theta is not None:  # logistic: IRLS weights at model f's coefficients
                mean = _sigmoid(matvec(S, theta[f, a]))
                A = thin_matmul((S * (mean * (1.0 - mean))[:, None]).T, S)
                b = matvec(S.T, y - mean)
            stats.A[f, g, a] += A
            stats.b[f, g, a] += b


def groups(
    fold: IntArray, arms: IntArray, folds: int, K: int, rows: FloatArray
) -> Iterable[tuple[int, int, FloatArray]]:
    """``(g, a, block)``: the ``rows`` of the events of each fold ``g`` and arm ``a`` present, as
    contiguous blocks of ``rows`` sorted by ``(fold, arm)``."""
    key = fold * K + arms
    # Sorting small integers is a radix sort, several times faster than sorting int64.
    order = np.argsort(key.astype(np.int16) if folds * K < 2**15 else key, kind="stable")
    bounds = np.concatenate([[0], np.cumsum(np.bincount(key, minlength=folds * K))])
    ordered = rows[order]
    for group in np.flatnonzero(np.diff(bounds)):
        g, a = divmod(int(group), K)
        yield g, a, ordered[bounds[group] : bounds[group + 1]]


def chosen_features(
    chunk: LoggedEvents, x: FloatArray | None, extra: FloatArray | None = None
) -> FloatArray:
    """``phi_i = [x_{i,a_i}, 1]``, ``(n, d + 1)``: the features of each event's chosen arm,
    followed by the column ``extra`` if given."""
    n = len(chunk)
    p = 1 if x is None else x.shape[-1] + 1
    phi = np.empty((n, p + (extra is not None)))
    if x is not None:
        phi[:, : p - 1] = x if x.ndim == 2 else x[np.arange(n), chunk.arms]
    phi[:, p - 1] = 1.0
    if extra is not None:
        phi[:, p] = extra
    return phi


def _solve(hessian: FloatArray, gradient: FloatArray, active: BoolArray) -> FloatArray:
    """``hessian^-1 gradient`` for every model and arm; 0 where not ``active`` (those arms'
    predictions are constants)."""
    eye = np.eye(hessian.shape[-1])
    safe = np.where(active[..., None, None], hessian, eye)
    solution = np.linalg.solve(safe, gradient[..., None])[..., 0].astype(np.float64)
    solution[~active] = 0.0
    return solution


def mean_of(eta: FloatArray, kind: RewardModelKind) -> FloatArray:
    return eta if kind == "ridge" else _sigmoid(eta)


def _sigmoid(z: FloatArray) -> FloatArray:
    p: FloatArray = 0.5 * (1.0 + np.tanh(0.5 * z))  # no overflow for large |z|
    return p


@dataclass(frozen=True)
class Design:
    """How a reward model makes each event's features ``x_a`` (its ``phi_a`` without the
    constant): the context (the arm's row of per-arm contexts), a one-hot code of the event's
    slot when the log has several, and a one-hot code of the arm itself for a pooled model on
    contexts the arms share.

    Attributes:
        n_arms: the log's arms.
        context_shape: ``None``, ``(d,)`` or ``(K, d)``: the contexts, checked on every chunk.
        n_slots: the width of the slots' code (0: none).
        arm_codes: whether the arm is coded among the features.
    """

    n_arms: int
    context_shape: tuple[int, ...] | None
    n_slots: int
    arm_codes: bool

    @staticmethod
    def of(chunk: LoggedEvents, structure: Structure) -> Design:
        shape = None if chunk.contexts is None else tuple(chunk.contexts.shape[1:])
        n_slots = len(chunk.slot_names) if len(chunk.slot_names) > 1 else 0
        arm_codes = structure == "pooled" and (shape is None or len(shape) == 1)
        return Design(chunk.n_arms, shape, n_slots, arm_codes)

    @property
    def n_features(self) -> int:
        """``p``, the length of ``phi_a``: the features and the constant."""
        d = 0 if self.context_shape is None else self.context_shape[-1]
        return d + self.n_slots + (self.n_arms if self.arm_codes else 0) + 1

    def features(self, chunk: LoggedEvents) -> FloatArray | None:
        """The features of every event: ``(n, d)`` shared by the arms, ``(n, K, d)`` per arm,
        or ``None`` (a constant alone)."""
        x, shape, K = chunk.contexts, self.context_shape, self.n_arms
        found = None if x is None else tuple(x.shape[1:])
        if found != shape:
            raise ValueError(
                f"contexts of shape {found} in a log whose contexts have shape {shape}"
            )
        if x is not None and x.ndim == 3 and x.shape[1] != K:
            raise ValueError(f"per-arm contexts must have one row per arm ({K}), got {x.shape}")
        if x is not None and x.ndim not in (2, 3):
            raise ValueError(f"contexts must have shape (n, d) or (n, K, d), got {x.shape}")
        n = len(chunk)
        parts: list[FloatArray] = [] if x is None else [x]
        if self.n_slots:
            parts.append(self._slot_code(chunk))
        if self.arm_codes:  # each arm's row: the shared features and the arm's own code
            shared = [np.broadcast_to(part[:, None], (n, K, part.shape[1])) for part in parts]
            return np.concatenate([*shared, np.broadcast_to(np.eye(K), (n, K, K))], axis=2)
        if not parts:
            return None
        if len(parts) == 1:
            return parts[0]
        if x is not None and x.ndim == 3:
            code = np.broadcast_to(parts[1][:, None], (n, K, self.n_slots))
            return np.concatenate([x, code], axis=2)
        return np.hstack(parts)

    def _slot_code(self, chunk: LoggedEvents) -> FloatArray:
        if chunk.slots is None:
            raise ValueError("the reward model was fitted on slots, but these events have none")
        if len(chunk) and chunk.slots.max() >= self.n_slots:
            raise ValueError(
                f"slot {chunk.slot_names[int(chunk.slots.max())]!r} was not in the log's first "
                "chunk, which fixed the slots: read the log from its Parquet conversion, which "
                "knows them all"
            )
        code = np.zeros((len(chunk), self.n_slots))
        code[np.arange(len(chunk)), chunk.slots] = 1.0
        return code


def check_folds(folds: int) -> None:
    """A ValueError unless ``folds`` is an integer of at least 2."""
    if isinstance(folds, bool) or not isinstance(folds, int | np.integer) or folds < 2:
        raise ValueError(f"folds must be an integer of at least 2 (cross-fitting), got {folds!r}")
