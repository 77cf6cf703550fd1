"""Off-policy evaluation of a fixed target policy on logged sessions, one decision at a time.

A session ``i`` is the steps ``t = 0 .. T_i - 1`` of one visitor, ``(s_t, a_t, p_t, r_t)`` with
``p_t = pi_b(a_t | s_t)`` the logged propensity. The target ``pi_e`` is a table ``(S, K)``. With
the cumulative importance weight ``rho_{0:t} = prod_{k <= t} pi_e(a_k | s_k) / p_k`` (and
``rho_{0:-1} = 1``), over ``N`` sessions:

- ``pdis``, per-decision importance sampling (Precup, Sutton & Singh 2000)::

      V = 1/N sum_i sum_t gamma^t rho_{i,0:t} r_{i,t}

- ``wpdis``, its weighted version, normalized at every step (Precup et al. 2000; Thomas &
  Brunskill 2016, §3)::

      V = sum_t gamma^t (sum_i rho_{i,0:t} r_{i,t}) / (sum_i rho_{i,0:t})

  A session that ended before ``t`` sits in an absorbing state with reward 0 and the single
  action of probability 1 under both policies, so its weight carries on unchanged
  (``rho_{i,0:t} = rho_{i,0:T_i-1}``): every session counts in every step's denominator, as
  when trajectories are padded to a common horizon with an absorbing state (Thomas &
  Brunskill 2016).

- ``pddr``, per-decision doubly robust (Jiang & Li 2016, the recursive estimator unrolled;
  Thomas & Brunskill 2016)::

      V = 1/N sum_i sum_t gamma^t [rho_{0:t} r_t - (rho_{0:t} q(s_t, a_t) - rho_{0:t-1} v(s_t))]

  with ``v(s) = sum_a pi_e(a|s) q(s, a)`` and ``q = Q^{pi_e}`` of a tabular model estimated
  from the log: transition counts and mean rewards per ``(s, a)``, a step that ends its session
  being mass that leaves (as in :mod:`sdm_core.dp`), evaluated by
  :func:`~sdm_core.dp.policy_evaluation`. The model is cross-fitted (Chernozhukov et al. 2018):
  sessions fall in ``folds`` by a hash of their id and each is evaluated with the model fitted
  on the other folds, so ``q`` is independent of the session it corrects and the estimate
  stays unbiased whatever the model's errors.

Intervals (:mod:`sdm_core.ope.uncertainty`): ``normal_ci`` is ``V +- 1.96 se`` with ``se`` the
standard error of the per-session contributions; for ``wpdis``, a ratio of means, the delta
method (Owen 2013, ch. 9) makes them ``psi_i = sum_t gamma^t rho_{i,0:t} (r_{i,t} - W_t) / B_t``
with ``W_t`` the step's weighted mean and ``B_t`` the mean weight. ``bootstrap_ci`` is the
percentile interval of a Poisson bootstrap over sessions: each session's ``Poisson(1)`` weights
are keyed by a hash of its id, so the result does not depend on how the log is chunked or
ordered. The effective sample size is Kong's (1992) ``(sum w)^2 / sum w^2`` of the final weights
``w_i = rho_{i,0:T_i-1}``.

The log is read in two passes of ``source()``: the first fits the models and WPDIS's
normalizers, the second estimates. Sessions are assembled from chunks in any order; memory
holds the sessions still open (and ``folds`` count tables of ``S * K * S``), and a session is
complete when its steps ``0 .. T-1`` are all there and step ``T-1`` has ``next_state ==
DONE``. Sessions never completed are left out (counted, with a warning). A step whose
``next_state`` is not the next step's state, a step logged twice or after the session's end,
is an error (:class:`~sdm_core.ope.logs.LogFormatError`): the log or its session ids are
corrupt, and no estimate from it could be trusted.

References:
    Precup, Sutton & Singh (2000), Eligibility traces for off-policy policy evaluation, ICML.
    Jiang & Li (2016), Doubly robust off-policy value evaluation for reinforcement learning, ICML.
    Thomas & Brunskill (2016), Data-efficient off-policy policy evaluation for RL, ICML.
    Chernozhukov et al. (2018), Double/debiased machine learning, Econometrics Journal.
    Kong (1992), A note on importance sampling using standardized weights, TR 348, U. Chicago.
    Owen (2013), Monte Carlo theory, methods and examples, ch. 9.

Example:
    >>> from sdm_core.ope.logs import from_records
    >>> def step(session, t, state, arm, reward, next_state):
    ...     end = {"done": True} if next_state is None else {"next_state": next_state}
    ...     return {"session_id": session, "step": t, "state": state, "arm": arm,
    ...             "propensity": 0.5, "probabilities": {"x": 0.5, "y": 0.5}, "reward": reward,
    ...             **end}
    >>> log = [step("a", 0, 0, "x", 0.0, 1), step("b", 0, 0, "y", 1.0, None),
    ...        step("a", 1, 1, "y", 3.0, None)]
    >>> target = np.array([[0.8, 0.2], [0.5, 0.5]])
    >>> result = estimate_sessions(lambda: from_records(enumerate(log)), target, n_states=2)
    >>> round(result["pdis"].value, 3)  # (1.6 * 3 + 0.4 * 1) / 2
    2.6
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from sdm_core.dp import policy_evaluation, q_values
from sdm_core.learner import FloatArray, IntArray
from sdm_core.ope.checks import check_distributions, check_names
from sdm_core.ope.estimate import Estimate
from sdm_core.ope.logs import DONE, LogFormatError, LoggedEvents, StrArray
from sdm_core.ope.reward_model import check_folds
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

SEQUENTIAL_ESTIMATORS = ("pdis", "wpdis", "pddr")
#: Warn when the effective sample size is below this many sessions (or below
#: :data:`~sdm_core.ope.uncertainty.ESS_SHARE` of them).
ESS_MIN = 10.0


def estimate_sessions(
    source: Callable[[], Iterable[LoggedEvents]],
    target: FloatArray,
    estimators: Sequence[str] = SEQUENTIAL_ESTIMATORS,
    *,
    n_states: int,
    gamma: float = 1.0,
    folds: int = 2,
    bootstrap: int = 200,
    seed: int = 0,
    progress: Callable[[int], None] | None = None,
) -> dict[str, Estimate]:
    """The value (expected discounted return per session) of ``target`` by each estimator.

    Parameters:
        source: starts a fresh pass over the log's chunks (it is called twice).
        target: ``(n_states, K)`` probabilities ``pi_e(a | s)``, rows summing to 1.
        estimators: any of :data:`SEQUENTIAL_ESTIMATORS`.
        gamma: discount in ``[0, 1]``, applied by step number.
        folds: session folds (at least 2) for cross-fitting the ``pddr`` model.
        bootstrap: Poisson bootstrap replicates; 0 leaves ``bootstrap_ci`` out.
        progress: called with the number of events of every chunk read, in both passes (a
            tqdm bar's ``update`` fits).

    Raises :class:`~sdm_core.ope.logs.LogFormatError` for a log that is not one of sessions,
    has states out of range, inconsistent sessions or none complete; ``ValueError`` for bad
    arguments (``target``'s shape or rows, unknown estimators, ``gamma``, ``folds``).
    """
    pi = np.asarray(target, dtype=np.float64)
    names = _check_arguments(pi, estimators, n_states, gamma, folds, bootstrap)
    fit = _Fit(pi, gamma, folds)
    for batch in _complete_sessions(source, pi.shape, fit.tally, progress):
        fit.add(batch)
    if fit.tally.sessions == 0:
        raise LogFormatError("the log has no complete session (steps 0 .. T-1, the last DONE)")
    q = fit.models() if "pddr" in names else np.zeros((folds, *pi.shape))
    run = _Estimation(pi, gamma, q, fit.normalizers(), bootstrap, seed)
    for batch in _complete_sessions(source, pi.shape, run.tally, progress, fit.horizon):
        run.add(batch)
    if run.tally.sessions != fit.tally.sessions:
        raise RuntimeError("source() gave a different log on its second pass")
    return {name: run.estimate(name) for name in names}


def observed_return(
    source: Callable[[], Iterable[LoggedEvents]],
    *,
    n_states: int,
    n_arms: int,
    gamma: float = 1.0,
    bootstrap: int = 200,
    seed: int = 0,
    progress: Callable[[int], None] | None = None,
) -> Estimate:
    """The logging policy's own value on its sessions (``estimator="observed"``): the mean
    discounted return ``sum_t gamma^t r_t`` of the complete sessions, with the intervals of the
    estimators (the bootstrap over sessions keyed by their ids)."""
    tally = _Tally()
    moments = StreamingMoments(1)
    resampled = PoissonBootstrap(bootstrap, 1, seed) if bootstrap else None
    for batch in _complete_sessions(source, (n_states, n_arms), tally, progress):
        returns = (gamma ** np.arange(batch.rewards.shape[1]) * batch.rewards).sum(1)
        moments.add(returns[:, None])
        if resampled is not None:
            resampled.add(returns[:, None], batch.keys)
    N = moments.n
    value = float(moments.mean[0]) if N else float("nan")
    return Estimate(
        estimator="observed",
        value=value,
        normal_ci=normal_interval(value, standard_error(float(moments.covariance()[0, 0]), N)),
        bootstrap_ci=None if resampled is None else percentile_interval(resampled.means()[:, 0]),
        n=N,
        effective_sample_size=float(N),
        diagnostics={
            "sessions": float(N),
            "sessions_skipped": float(tally.unfinished + tally.no_start),
        },
    )


def _check_arguments(
    pi: FloatArray, estimators: Sequence[str], n_states: int, gamma: float, folds: int, B: int
) -> tuple[str, ...]:
    """The estimators' names, each once, if all the arguments are valid."""
    if pi.ndim != 2 or pi.shape[0] != n_states:
        raise ValueError(f"target must have shape (n_states={n_states}, K), got {pi.shape}")
    check_distributions(pi, lambda s: f"state {s}")
    if not 0.0 <= gamma <= 1.0:
        raise ValueError(f"gamma must be in [0, 1], got {gamma}")
    check_folds(folds)
    check_bootstrap(B)
    return check_names(estimators, SEQUENTIAL_ESTIMATORS)


# -- Sessions from chunks ----------------------------------------------------------------------


@dataclass(frozen=True)
class _Steps:
    """The columns of logged steps these estimators read (``logged``: ``(n, K)`` or None)."""

    session_ids: StrArray
    steps: IntArray
    states: IntArray
    arms: IntArray
    propensities: FloatArray
    rewards: FloatArray
    next_states: IntArray
    logged: FloatArray | None

    @staticmethod
    def of(chunk: LoggedEvents, n_states: int, n_arms: int) -> _Steps:
        if chunk.session_ids is None or chunk.steps is None or chunk.states is None:
            raise LogFormatError("not a log of sessions: no session_id, step and state")
        if chunk.n_arms != n_arms:
            raise ValueError(f"target has {n_arms} actions, the log {chunk.n_arms}")
        assert chunk.next_states is not None  # logged with every session step
        rows = _Steps(
            chunk.session_ids,
            chunk.steps,
            chunk.states,
            chunk.arms,
            chunk.propensities,
            chunk.rewards,
            chunk.next_states,
            chunk.probabilities,
        )

        def in_range(states: IntArray) -> bool:
            return bool(((states >= 0) & (states < n_states)).all())

        ended = rows.next_states == DONE
        if not in_range(rows.states) or not in_range(rows.next_states[~ended]):
            raise LogFormatError(f"states must be in [0, {n_states}) (next_state or DONE)")
        if rows.steps.min() < 0 or not ((rows.propensities > 0) & (rows.propensities <= 1)).all():
            raise LogFormatError("steps must be >= 0 and propensities in (0, 1]")
        return rows

    def take(self, index: Any) -> _Steps:
        return _Steps(**{name: _pick(c, index) for name, c in vars(self).items()})

    def concat(self, other: _Steps) -> _Steps:
        """Both sets of rows; ``logged`` only if both have it (else support goes unchecked)."""
        theirs = vars(other)
        return _Steps(**{name: _join(c, theirs[name]) for name, c in vars(self).items()})


def _pick(column: Any, index: Any) -> Any:
    return None if column is None else column[index]


def _join(a: Any, b: Any) -> Any:
    return None if a is None or b is None else np.concatenate([a, b])


@dataclass(frozen=True)
class _Batch:
    """``m`` complete sessions as ``(m, H)`` matrices; past a session's end ``active`` is False,
    the reward 0 and the propensity 1 (the absorbing state). ``keys`` are hashes of the
    sessions' ids: they pick each session's fold and bootstrap weights."""

    keys: NDArray[np.uint64]
    active: FloatArray
    states: IntArray
    arms: IntArray
    propensities: FloatArray
    rewards: FloatArray
    next_states: IntArray
    logged: FloatArray | None

    @staticmethod
    def of(rows: _Steps, session: IntArray, ids: StrArray, width: int) -> _Batch:
        H = max(width, int(rows.steps.max()) + 1)
        at = (session, rows.steps)

        def matrix(values: Any, fill: float, dtype: Any = np.float64) -> Any:
            out = np.full((len(ids), H, *values.shape[1:]), fill, dtype=dtype)
            out[at] = values
            return out

        return _Batch(
            np.array([_session_hash(str(sid)) for sid in ids], dtype=np.uint64),
            active=matrix(np.ones(len(session)), 0.0),
            states=matrix(rows.states, 0, np.int64),
            arms=matrix(rows.arms, 0, np.int64),
            propensities=matrix(rows.propensities, 1.0),
            rewards=matrix(rows.rewards, 0.0),
            next_states=matrix(rows.next_states, DONE, np.int64),
            logged=None if rows.logged is None else matrix(rows.logged, 1.0),
        )


@dataclass
class _Tally:
    sessions: int = 0
    unfinished: int = 0
    no_start: int = 0
    events_skipped: int = 0


def _complete_sessions(
    source: Callable[[], Iterable[LoggedEvents]],
    shape: tuple[int, ...],
    tally: _Tally,
    progress: Callable[[int], None] | None,
    width: int = 0,
) -> Iterator[_Batch]:
    """The complete sessions of one pass over the log, chunk by chunk; open sessions wait in
    ``pending`` (the only memory that grows), the rest are counted in ``tally`` at the end."""
    pending: _Steps | None = None
    for chunk in source():
        if progress is not None:
            progress(len(chunk))
        tally.events_skipped += chunk.skipped
        if len(chunk) == 0:
            continue
        rows = _Steps.of(chunk, *shape)
        rows = rows if pending is None else pending.concat(rows)
        ids, session = np.unique(rows.session_ids, return_inverse=True)
        order = np.lexsort((rows.steps, session))
        rows, session = rows.take(order), session[order]
        _check_sessions(rows, session)
        count = np.bincount(session, minlength=len(ids))
        last = np.cumsum(count) - 1
        first = last - count + 1
        ended = rows.next_states[last] == DONE
        complete = ended & (rows.steps[first] == 0) & (rows.steps[last] == count - 1)
        done = complete[session]
        if done.any():
            kept, index = np.unique(session[done], return_inverse=True)
            tally.sessions += len(kept)
            yield _Batch.of(rows.take(done), index, ids[kept], width)
        pending = rows.take(~done)
    if pending is not None and len(pending.steps):
        _, start = np.unique(pending.session_ids, return_index=True)
        tally.no_start += int((pending.steps[start] > 0).sum())
        tally.unfinished += int((pending.steps[start] == 0).sum())


def _check_sessions(rows: _Steps, session: IntArray) -> None:
    """Steps sorted by (session, step): no step twice, none after DONE, and each step's
    ``next_state`` the following step's ``state``."""
    same = session[1:] == session[:-1]
    following = same & (rows.steps[1:] == rows.steps[:-1] + 1)
    problems = {
        "has step {step} twice": same & (rows.steps[1:] == rows.steps[:-1]),
        "has steps after step {step}, which ended it": same & (rows.next_states[:-1] == DONE),
        "step {step} leads to a state other than the next step's": following
        & (rows.next_states[:-1] != rows.states[1:]),
    }
    for message, bad in problems.items():
        if bad.any():
            j = int(np.argmax(bad))
            sid, step = rows.session_ids[j], int(rows.steps[j])
            raise LogFormatError(f"session {sid!r} " + message.format(step=step))


def _session_hash(session_id: str) -> int:
    """A 64-bit hash of the id, the same in every process (unlike Python's ``hash``)."""
    return int.from_bytes(hashlib.blake2b(session_id.encode(), digest_size=8).digest(), "little")


def _folds(batch: _Batch, folds: int) -> IntArray:
    """``(m, 1)``: the fold of each session of ``batch``."""
    fold: IntArray = (batch.keys % np.uint64(folds)).astype(np.int64)[:, None]
    return fold


def _weights(batch: _Batch, pi: FloatArray) -> FloatArray:
    """``rho_{0:t}`` for every session and step, carried on unchanged past a session's end."""
    ratio = pi[batch.states, batch.arms] / batch.propensities
    rho: FloatArray = np.cumprod(np.where(batch.active > 0, ratio, 1.0), axis=1, dtype=np.float64)
    return rho


def _grow(total: FloatArray, values: FloatArray) -> FloatArray:
    if len(values) > len(total):
        total = np.concatenate([total, np.zeros(len(values) - len(total))])
    total[: len(values)] += values
    return total


# -- Pass 1: the pddr models and the wpdis normalizers -----------------------------------------


@dataclass
class _Fit:
    pi: FloatArray
    gamma: float
    folds: int
    tally: _Tally = field(default_factory=_Tally)
    horizon: int = 0
    weighted_rewards: FloatArray = field(default_factory=lambda: np.zeros(0))  # sum_i rho r
    weights: FloatArray = field(default_factory=lambda: np.zeros(0))  # sum_i rho, in-batch
    carried: FloatArray = field(default_factory=lambda: np.zeros(0))  # ended before step t

    def __post_init__(self) -> None:
        S, K = self.pi.shape
        self.transitions = np.zeros((self.folds, S, K, S))
        self.visits, self.reward_sums = np.zeros((self.folds, S, K)), np.zeros((self.folds, S, K))

    def add(self, batch: _Batch) -> None:
        rho = _weights(batch, self.pi)
        H = rho.shape[1]
        self.horizon = max(self.horizon, H)
        self.weighted_rewards = _grow(self.weighted_rewards, (rho * batch.rewards).sum(0))
        self.weights = _grow(self.weights, rho.sum(0))
        self.carried = _grow(self.carried, np.r_[np.zeros(H), rho[:, -1].sum()])
        fold = _folds(batch, self.folds)
        f, s, a = (
            np.broadcast_to(x, rho.shape)[batch.active > 0]
            for x in (fold, batch.states, batch.arms)
        )
        next_s, r = batch.next_states[batch.active > 0], batch.rewards[batch.active > 0]
        np.add.at(self.visits, (f, s, a), 1.0)
        np.add.at(self.reward_sums, (f, s, a), r)
        goes_on = next_s != DONE  # a step that ends its session is mass that leaves the model
        np.add.at(self.transitions, (f[goes_on], s[goes_on], a[goes_on], next_s[goes_on]), 1.0)

    def models(self) -> FloatArray:
        """``q[f] = Q^{pi_e}`` of the model fitted on every fold but ``f``."""
        q = np.zeros((self.folds, *self.pi.shape))
        for f in range(self.folds):
            n = self.visits.sum(0) - self.visits[f]
            seen = np.maximum(n, 1.0)
            P = (self.transitions.sum(0) - self.transitions[f]) / seen[..., None]
            R = (self.reward_sums.sum(0) - self.reward_sums[f]) / seen
            try:
                V = policy_evaluation(P, R, self.pi, self.gamma, max_iterations=100_000)
            except RuntimeError:
                raise ValueError(
                    "the model estimated from the log never ends under the target policy "
                    "(the log has loops): use gamma < 1"
                ) from None
            q[f] = q_values(P, R, V, self.gamma)
        return q

    def normalizers(self) -> tuple[FloatArray, FloatArray]:
        """WPDIS's ``W_t`` (weighted mean reward) and ``B_t`` (mean weight) for every step."""
        B = (self.weights + np.cumsum(self.carried)[: self.horizon]) / self.tally.sessions
        A = self.weighted_rewards / self.tally.sessions
        W = np.divide(A, B, out=np.zeros_like(A), where=B > 0)
        return W, B


# -- Pass 2: per-session contributions, bootstrap, diagnostics ---------------------------------


class _Estimation:
    def __init__(
        self,
        pi: FloatArray,
        gamma: float,
        q: FloatArray,
        normalizers: tuple[FloatArray, FloatArray],
        bootstrap: int,
        seed: int,
    ) -> None:
        self.pi, self.q = pi, q
        self.v = np.einsum("sa,fsa->fs", pi, q)
        self.W, self.B = normalizers
        H = len(self.W)
        self.discount = gamma ** np.arange(H)
        self.tally = _Tally()
        self.moments = StreamingMoments(len(SEQUENTIAL_ESTIMATORS))  # per-session contributions
        # Replicate sums of the PDIS and PDDR contributions and, by step, of WPDIS's sum_i rho r
        # and sum_i rho.
        self.bootstrap = PoissonBootstrap(bootstrap, 2 + 2 * H, seed) if bootstrap else None
        self.steps, self.unsupported, self.min_propensity, self.max_weight = 0, 0, 1.0, 0.0
        self.final_weights, self.final_squares, self.logged_probabilities = 0.0, 0.0, True

    def add(self, b: _Batch) -> None:
        rho, d, on = _weights(b, self.pi), self.discount, b.active > 0
        rho_before = np.hstack([np.ones((len(b.keys), 1)), rho[:, :-1]])
        fold = _folds(b, len(self.q))
        q_sa = np.where(on, self.q[fold, b.states, b.arms], 0.0)
        v_s = np.where(on, self.v[fold, b.states], 0.0)
        B = np.where(self.B > 0, self.B, np.inf)  # a step with no weight adds nothing
        pdis = (d * rho * b.rewards).sum(1)
        pddr = (d * (rho * (b.rewards - q_sa) + rho_before * v_s)).sum(1)
        wpdis = (d * rho * (b.rewards - self.W) / B).sum(1)  # influence (delta method)
        self.moments.add([pdis, wpdis, pddr])  # in the order of SEQUENTIAL_ESTIMATORS
        if self.bootstrap is not None:
            X = np.column_stack([pdis, pddr, rho * b.rewards, rho])
            self.bootstrap.add(X, b.keys)
        self.steps += int(on.sum())
        self.min_propensity = min(self.min_propensity, float(b.propensities[on].min()))
        self.max_weight = max(self.max_weight, float(rho[on].max()))
        self.final_weights += float(rho[:, -1].sum())
        self.final_squares += float((rho[:, -1] ** 2).sum())
        if b.logged is None:
            self.logged_probabilities = False
        else:  # target mass on actions the logging policy could not take
            missing = (self.pi[b.states] * (b.logged <= 0)).sum(-1)
            self.unsupported += int(((missing > 1e-12) & on).sum())

    def estimate(self, name: str) -> Estimate:
        N, column = self.tally.sessions, SEQUENTIAL_ESTIMATORS.index(name)
        if name == "wpdis":
            value = float((self.discount * self.W).sum())
        else:
            value = float(self.moments.mean[column])
        se = standard_error(float(self.moments.covariance()[column, column]), N)
        ess = effective_sample_size(self.final_weights, self.final_squares)
        return Estimate(
            estimator=name,
            value=value,
            normal_ci=normal_interval(value, se),
            bootstrap_ci=self._bootstrap_interval(name),
            n=N,
            effective_sample_size=ess,
            diagnostics=self.diagnostics(),
            warnings=self.warnings(ess),
        )

    def _bootstrap_interval(self, name: str) -> tuple[float, float] | None:
        if self.bootstrap is None:
            return None
        if name == "pdis":
            return percentile_interval(self.bootstrap.means()[:, 0])
        if name == "pddr":
            return percentile_interval(self.bootstrap.means()[:, 1])
        H = len(self.W)  # wpdis: each replicate's W_t, 0 for a step without weight
        num, den = self.bootstrap.sums[:, 2 : 2 + H], self.bootstrap.sums[:, 2 + H :]
        W = np.divide(num, den, out=np.zeros_like(num), where=den > 0)
        return percentile_interval((self.discount * W).sum(1))

    def diagnostics(self) -> dict[str, float]:
        t = self.tally
        found: dict[str, float] = {
            "sessions": t.sessions,
            "sessions_skipped": t.unfinished + t.no_start,
            "sessions_unfinished": t.unfinished,
            "sessions_without_start": t.no_start,
            "events_skipped": t.events_skipped,
            "steps": self.steps,
            "horizon": len(self.W),
            "min_propensity": self.min_propensity,
            "max_weight": self.max_weight,
            "mean_final_weight": self.final_weights / t.sessions,
        }
        if self.logged_probabilities:  # support can be checked only against logged probabilities
            found["unsupported_steps"] = self.unsupported
        return found

    def warnings(self, ess: float) -> tuple[str, ...]:
        t, found = self.tally, []
        if t.unfinished + t.no_start:
            found.append(
                f"{t.unfinished + t.no_start} sessions left out: {t.unfinished} never ended "
                f"(no DONE step, or a step missing) and {t.no_start} do not start at step 0 "
                "(the log was cut off)"
            )
        if self.unsupported:
            found.append(
                f"the target puts probability on actions the logging policy could not take at "
                f"{self.unsupported} of {self.steps} steps: every estimate here is biased"
            )
        low_ess = ess_warning(ess, t.sessions, "sessions", ESS_MIN)
        if low_ess is not None:
            found.append(low_ess)
        return tuple(found)
