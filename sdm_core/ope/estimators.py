"""Off-policy estimators for bandit logs, each a small object: the per-event columns it adds to
the one streaming pass (:mod:`sdm_core.ope.bandit`), its value and variance from their moments,
and its warnings.

Given a log of ``n`` decisions ``(x_i, a_i, r_i)`` drawn by a logging policy ``pi_0`` that recorded
its propensity ``pi_0(a_i|x_i)``, each estimator estimates the value of a target policy ``pi_e``,
``V(pi_e) = E_x[sum_a pi_e(a|x) q(x, a)]`` with ``q(x, a) = E[r | x, a]``. With the importance
weight ``w_i = pi_e(a_i|x_i) / pi_0(a_i|x_i)``, a reward model ``q_hat`` (see
:mod:`sdm_core.ope.reward_model`), ``dm_i = sum_a pi_e(a|x_i) q_hat(x_i, a)`` and the residual
``e_i = r_i - q_hat(x_i, a_i)``, the definitions are those of Open Bandit Pipeline (Saito et al.
2021, ``obp.ope``; its class names on the right)::

    ips          V = (1/n) sum_i w_i r_i                        InverseProbabilityWeighting
    snips        V = sum_i w_i r_i / sum_i w_i       SelfNormalizedInverseProbabilityWeighting
    dm           V = (1/n) sum_i dm_i                                         DirectMethod
    dr           V = (1/n) sum_i [dm_i + w_i e_i]                             DoublyRobust
    clipped_ips  V = (1/n) sum_i min(w_i, lambda) r_i     InverseProbabilityWeighting(lambda_)
    sndr         V = (1/n) sum_i dm_i + sum_i w_i e_i / sum_i w_i   SelfNormalizedDoublyRobust
    switch_dr    V = (1/n) sum_i [dm_i + 1{w_i <= lambda} w_i e_i]          SwitchDoublyRobust
    dr_os        V = (1/n) sum_i [dm_i + lambda w_i / (w_i^2 + lambda) e_i]
                                                                 DoublyRobustWithShrinkage

IPS is unbiased when ``pi_0(a|x) > 0`` wherever ``pi_e(a|x) > 0`` (Horvitz and Thompson 1952;
Strehl et al. 2010); SNIPS trades a small bias for a lower variance and values that stay in the
range of the rewards (Swaminathan and Joachims 2015); DM is as good as its model (Beygelzimer and
Langford 2009); DR is unbiased if either the propensities or the model are right, with the lower
variance of the two (Dudik, Langford and Li 2011), and SNDR normalizes its correction as SNIPS
does (Kallus and Uehara 2019). Clipping the weights at ``lambda`` (Strehl et al. 2010), switching
to the model alone where a weight exceeds ``lambda`` (Switch-DR, Wang, Agarwal and Dudik 2017)
and shrinking every weight to ``lambda w / (w^2 + lambda)`` (DR with optimistic shrinkage,
Su, Dimakopoulou, Krishnamurthy and Dudik 2020) trade bias for variance; ``lambda = inf`` is
IPS and DR again, ``lambda = 0`` (switch, shrinkage) DM.

Their ``lambda`` is a number, or ``None`` (``"auto"`` in a spec) for a data-driven choice among
:attr:`~TunedEstimator.lambdas`, as OBP's ``...Tuning`` estimators make it:

- ``tuning="mse"`` (the default): the candidate of least estimated mean squared error, the
  variance of the estimate plus the square of a high-probability bound on its bias (Su et al.
  2020, section 5; OBP's ``tuning_method="mse"`` with ``use_bias_upper_bound=True``):
  ``|mean((w - w_hat) e)| + sqrt(2 mean(w^2) log(2/delta) / n) + 2 max(w) log(2/delta) / (3 n)``
  (``e = r`` for clipped IPS).
- ``tuning="slope"`` (OBP's default): SLOPE (Su, Srinath and Krishnamurthy 2020), in the
  SLOPE++ form of Tucker and Lee 2021: the candidates sorted by the width of their confidence
  bound, widest (least biased) first, each kept while its estimate lies within
  ``cnf_i + (sqrt(6) - 1) cnf_j`` of every one kept before; the last one kept wins. ``cnf`` is
  the half-width of a one-sided Student-t bound at level ``1 - delta``. SLOPE accepts a bias of
  up to a few standard errors for a lower variance, which its interval does not show: on 200
  simulated logs of 1,500 events with an epsilon-greedy logger (the slow coverage test's
  setting), SLOPE's clipped IPS covered the truth in 18% and 62% of them (stochastic and
  deterministic targets; the MSE choice: 93% and 92%). Prefer ``"mse"`` when the interval
  matters.

Every candidate's columns are accumulated in the one pass, so the choice costs no second pass;
the interval is then that of the chosen estimator, as OBP's ``estimate_interval_with_tuning``.

Intervals, both at 95% (:mod:`sdm_core.ope.uncertainty`): ``V +- 1.96 se``, ``se`` from the
per-event contributions' variance; ratios (SNIPS, SNDR) by the delta method; DM, and Switch-DR
and DRos where their weights are smaller than the importance weights, add the delta-method
variance of the reward model's own error (:mod:`sdm_core.ope.model_error`), since their per-event
contributions alone treat ``q_hat`` as known. The bootstrap interval is the percentile interval
of the Poisson bootstrap of the same columns (DM's, Switch-DR's and DRos's replicates add a
normal draw of the model's error).

References:
    Yuta Saito, Shunsuke Aihara, Megumi Matsutani and Yusuke Narita. "Open Bandit Dataset and
    Pipeline: Towards Realistic and Reproducible Off-Policy Evaluation." NeurIPS 2021 Datasets
    and Benchmarks.
    D. G. Horvitz and D. J. Thompson. "A generalization of sampling without replacement from a
    finite universe." JASA, 1952.
    Alex Strehl, John Langford, Lihong Li and Sham Kakade. "Learning from Logged Implicit
    Exploration Data." NeurIPS 2010.
    Adith Swaminathan and Thorsten Joachims. "The Self-Normalized Estimator for Counterfactual
    Learning." NeurIPS 2015.
    Alina Beygelzimer and John Langford. "The Offset Tree for Learning with Partial Labels."
    KDD 2009.
    Miroslav Dudik, John Langford and Lihong Li. "Doubly Robust Policy Evaluation and Learning."
    ICML 2011.
    Nathan Kallus and Masatoshi Uehara. "Intrinsically Efficient, Stable, and Bounded Off-Policy
    Evaluation for Reinforcement Learning." NeurIPS 2019.
    Yu-Xiang Wang, Alekh Agarwal and Miroslav Dudik. "Optimal and Adaptive Off-policy
    Evaluation in Contextual Bandits." ICML 2017.
    Yi Su, Maria Dimakopoulou, Akshay Krishnamurthy and Miroslav Dudik. "Doubly Robust
    Off-Policy Evaluation with Shrinkage." ICML 2020.
    Yi Su, Pavithra Srinath and Akshay Krishnamurthy. "Adaptive Estimator Selection for
    Off-Policy Evaluation." ICML 2020.
    George Tucker and Jonathan Lee. "Improved Estimator Selection for Off-Policy Evaluation."
    Workshop on Reinforcement Learning Theory, ICML 2021.

>>> parse_estimator("switch_dr:lambda=50").candidates, parse_estimator("dr_os").spec
((50.0,), 'dr_os')
>>> split_estimators("ips,clipped_ips:lambda=auto,tuning=slope,dr")
['ips', 'clipped_ips:lambda=auto,tuning=slope', 'dr']
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, fields
from functools import cached_property
from statistics import NormalDist
from typing import Any, ClassVar, Literal

import numpy as np

from sdm_core.learner import FloatArray
from sdm_core.ope.logs import LoggedEvents
from sdm_core.ope.numerics import chosen

Tuning = Literal["slope", "mse"]
#: The variance the reward model's error adds to an estimator's ``j``-th estimate.
ModelVariance = Callable[[int], float]
#: The candidates of a data-driven ``lambda``: weights above it are clipped, switched, shrunk
#: (every candidate costs a few columns of the pass: a coarse grid, as OBP's examples use).
CLIP_LAMBDAS = (1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 1000.0, math.inf)
#: Switch-DR's also include 0 (DM).
SWITCH_LAMBDAS = (0.0, *CLIP_LAMBDAS)
#: Shrinkage ``lambda w / (w^2 + lambda)`` leaves ``w`` nearly whole for ``w^2 << lambda``.
SHRINKAGE_LAMBDAS = (0.0, 1.0, 10.0, 100.0, 1e3, 1e4, 1e6, math.inf)
#: SLOPE++'s constant (Tucker and Lee 2021).
SLOPE_C = math.sqrt(6.0) - 1.0
#: A tuned estimator warns when its ``lambda`` changes the weights of more than this share.
MODIFIED_SHARE = 0.01


class Terms:
    """The per-event quantities of a block of events under one target, each computed once and
    only if an estimator asks for it."""

    def __init__(self, chunk: LoggedEvents, pi: FloatArray, q: FloatArray | None) -> None:
        self.chunk, self.pi, self._q = chunk, pi, q
        self.r = chunk.rewards
        self.pi_a = chosen(pi, chunk.arms)
        self.w: FloatArray = self.pi_a / chunk.propensities  # w_i = pi_e(a_i|x_i)/pi_0(a_i|x_i)

    @property
    def q(self) -> FloatArray:
        if self._q is None:
            raise ValueError("this estimator needs a reward model")
        return self._q

    @cached_property
    def q_a(self) -> FloatArray:
        return chosen(self.q, self.chunk.arms)

    @cached_property
    def dm(self) -> FloatArray:
        """``sum_a pi_e(a|x_i) q_hat(x_i, a)``."""
        dm: FloatArray = np.einsum("nk,nk->n", self.pi, self.q)
        return dm

    @cached_property
    def residual(self) -> FloatArray:
        """``e_i = r_i - q_hat(x_i, a_i)``."""
        return self.r - self.q_a

    @cached_property
    def wr(self) -> FloatArray:
        return self.w * self.r

    @cached_property
    def w_residual(self) -> FloatArray:
        return self.w * self.residual


@dataclass(frozen=True)
class Shared:
    """What every estimator of one target and set of events shares: the number of events
    ``n`` and its importance weights' mean, mean square and maximum."""

    n: int
    mean_w: float
    mean_w2: float
    max_w: float


@dataclass(frozen=True)
class Fit:
    """What an estimator makes of its columns' moments.

    Attributes:
        value: the estimate.
        variance: the variance of its per-event contributions (``se = sqrt(variance / n)``).
        replicate: each bootstrap replicate's estimate from the replicate means of its
            bootstrapped columns, ``(B, c)`` to ``(B,)``.
        model_se: a standard error to add for the reward model's own error (DM).
        diagnostics: figures of its own (a tuned estimator's ``lambda``).
    """

    value: float
    variance: float
    replicate: Callable[[FloatArray], FloatArray]
    model_se: float = 0.0
    diagnostics: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class Estimator:
    """One estimator. A subclass says which per-event columns it accumulates (the first
    :meth:`bootstrapped` of them are also bootstrapped), and what it makes of their means and
    covariance (:meth:`fit`)."""

    name: ClassVar[str]
    #: Whether it needs a reward model ``q_hat``.
    uses_model: ClassVar[bool] = False
    #: Whether its interval adds the variance of the reward model's own error
    #: (:mod:`sdm_core.ope.model_error`): its estimate leans on the model where its weights
    #: are smaller than the importance weights (DM, Switch-DR, DRos).
    model_variance: ClassVar[bool] = False
    #: Whether it weights logged rewards (its effective sample size is then Kong's).
    weighted: ClassVar[bool] = True
    #: Whether :meth:`fit` needs the covariances between its columns, not only their variances.
    covariances: ClassVar[bool] = False
    #: What it makes of the target's choices that no log can support (a warning's clause).
    unsupported: ClassVar[str]

    @property
    def spec(self) -> str:
        """The estimator as a spec :func:`parse_estimator` reads back (its key in reports)."""
        return self.name

    def n_columns(self) -> int:
        return 1

    def bootstrapped(self) -> int:
        return self.n_columns()

    def columns(self, t: Terms) -> list[FloatArray]:
        raise NotImplementedError

    def model_weights(self, t: Terms) -> list[FloatArray]:
        """Its weights ``w_hat`` of the residuals, one column per estimate it considers, for the
        variance of the model's error (none: DM's weights are 0)."""
        return []

    def n_model_weights(self) -> int:
        return 0

    def fit(
        self,
        mean: FloatArray,
        covariance: FloatArray,
        shared: Shared,
        model_variance: ModelVariance | None = None,
    ) -> Fit:
        """By default, the mean of its one column. ``model_variance(j)``: the variance the
        model's error adds to the ``j``-th estimate it considers (``None`` without a fitted
        model)."""
        return Fit(float(mean[0]), float(covariance[0, 0]), lambda means: means[:, 0])

    def warnings(self, fit: Fit, shared: Shared) -> list[str]:
        return []


@dataclass(frozen=True)
class IPS(Estimator):
    name = "ips"
    unsupported = "IPS counts those choices as earning nothing"

    def columns(self, t: Terms) -> list[FloatArray]:
        return [t.wr]


@dataclass(frozen=True)
class SNIPS(Estimator):
    name = "snips"
    covariances = True
    unsupported = "SNIPS leaves those choices out"

    def n_columns(self) -> int:
        return 2

    def columns(self, t: Terms) -> list[FloatArray]:
        return [t.w, t.wr]

    def fit(
        self,
        mean: FloatArray,
        covariance: FloatArray,
        shared: Shared,
        model_variance: ModelVariance | None = None,
    ) -> Fit:
        # V = mean(w r) / mean(w); its contributions by the delta method: w (r - V) / mean(w)
        return _ratio(mean, covariance, ratio=1, denominator=0)


@dataclass(frozen=True)
class DM(Estimator):
    name = "dm"
    uses_model = True
    model_variance = True
    weighted = False
    unsupported = "DM extrapolates its reward model to them"

    def columns(self, t: Terms) -> list[FloatArray]:
        return [t.dm]

    def fit(
        self,
        mean: FloatArray,
        covariance: FloatArray,
        shared: Shared,
        model_variance: ModelVariance | None = None,
    ) -> Fit:
        model_se = _model_se(model_variance, 0)
        return Fit(
            float(mean[0]),
            float(covariance[0, 0]),
            lambda means: means[:, 0],
            model_se=model_se,
            diagnostics={} if model_variance is None else {"reward_model_se": model_se},
        )


@dataclass(frozen=True)
class DR(Estimator):
    name = "dr"
    uses_model = True
    unsupported = "DR has only its reward model's guess for them"

    def columns(self, t: Terms) -> list[FloatArray]:
        return [t.dm + t.w_residual]


@dataclass(frozen=True)
class SNDR(Estimator):
    name = "sndr"
    uses_model = True
    covariances = True
    unsupported = "SNDR has only its reward model's guess for them"

    def n_columns(self) -> int:
        return 3

    def columns(self, t: Terms) -> list[FloatArray]:
        return [t.dm, t.w_residual, t.w]

    def fit(
        self,
        mean: FloatArray,
        covariance: FloatArray,
        shared: Shared,
        model_variance: ModelVariance | None = None,
    ) -> Fit:
        # V = mean(dm) + mean(w e) / mean(w), by the delta method
        return _ratio(mean, covariance, ratio=1, denominator=2, plain=0)


def _model_se(model_variance: ModelVariance | None, j: int) -> float:
    """The standard error the model's error adds to estimate ``j`` (0 if unknown)."""
    variance = math.nan if model_variance is None else model_variance(j)
    return math.sqrt(variance) if variance >= 0.0 else 0.0


def _ratio(
    mean: FloatArray,
    covariance: FloatArray,
    *,
    ratio: int,
    denominator: int,
    plain: int | None = None,
) -> Fit:
    """``mean[plain] + mean[ratio] / mean[denominator]`` (without ``plain`` if ``None``), the
    delta-method variance of its contributions and its replicates: SNIPS and SNDR."""
    m = float(mean[denominator])
    if not m > 0.0:
        nan = math.nan
        return Fit(nan, nan, lambda means: np.full(len(means), nan))
    base = 0.0 if plain is None else float(mean[plain])
    part = float(mean[ratio]) / m
    gradient = np.zeros(len(mean))
    if plain is not None:
        gradient[plain] = 1.0
    gradient[ratio] = 1.0 / m
    gradient[denominator] = -part / m
    variance = float(gradient @ covariance @ gradient)

    def replicate(means: FloatArray) -> FloatArray:
        with np.errstate(invalid="ignore", divide="ignore"):
            values: FloatArray = means[:, ratio] / means[:, denominator]
        return values if plain is None else values + means[:, plain]

    return Fit(base + part, variance, replicate)


@dataclass(frozen=True)
class TunedEstimator(Estimator):
    """An estimator whose weights ``w_hat(w, lambda)`` are modified by a tuning parameter:
    ``base_i + w_hat_i target_i``, with ``lambda`` fixed or chosen from the data.

    Attributes:
        lambda_: the tuning parameter, or ``None`` to choose it among ``lambdas``.
        lambdas: the candidates of a data-driven choice.
        tuning: ``"mse"`` or ``"slope"`` (see the module docstring).
        delta: the confidence level ``1 - delta`` of SLOPE's intervals and of the MSE's bias
            bound (OBP's default, 0.1).
    """

    lambda_: float | None = None
    lambdas: tuple[float, ...] = CLIP_LAMBDAS
    tuning: Tuning = "mse"
    delta: float = 0.1
    #: A sentence's verb and what the modification does, for the warning.
    verb: ClassVar[str]
    consequence: ClassVar[str]

    def __post_init__(self) -> None:
        if self.tuning not in ("slope", "mse"):
            raise ValueError(f"{self.name}: tuning must be 'slope' or 'mse', got {self.tuning!r}")
        if not 0.0 < self.delta < 1.0:
            raise ValueError(f"{self.name}: delta must be in (0, 1), got {self.delta}")
        for value in self.candidates:
            if not value >= 0.0:  # also NaN
                raise ValueError(
                    f"{self.name}: lambda must be a non-negative number or 'auto', got {value}"
                )
        if not self.candidates:
            raise ValueError(f"{self.name}: no candidate lambdas")

    @property
    def candidates(self) -> tuple[float, ...]:
        return self.lambdas if self.lambda_ is None else (float(self.lambda_),)

    @property
    def spec(self) -> str:
        defaults = {f.name: f.default for f in fields(type(self))}
        params = []
        if self.lambda_ is not None:
            params.append(f"lambda={_number(self.lambda_)}")
        elif self.lambdas != defaults["lambdas"]:
            params.append("lambdas=" + "/".join(_number(value) for value in self.lambdas))
        if self.lambda_ is None and self.tuning != defaults["tuning"]:
            params.append(f"tuning={self.tuning}")
        if self.lambda_ is None and self.delta != defaults["delta"]:
            params.append(f"delta={_number(self.delta)}")
        return self.name + (":" + ",".join(params) if params else "")

    def base(self, t: Terms) -> FloatArray | float:
        raise NotImplementedError

    def target(self, t: Terms) -> FloatArray:
        raise NotImplementedError

    def modified(self, w: FloatArray, lam: float) -> FloatArray:
        """``w_hat``, the weights as ``lambda`` modifies them."""
        raise NotImplementedError

    @property
    def tuned(self) -> bool:
        return len(self.candidates) > 1

    def n_columns(self) -> int:
        L = len(self.candidates)
        return L * (3 if self.tuned and self.tuning == "mse" else 2)

    def bootstrapped(self) -> int:
        return len(self.candidates)

    def columns(self, t: Terms) -> list[FloatArray]:
        """Each candidate's contributions; for ``"mse"`` each one's bias terms
        ``(w - w_hat) target``; then whether each modified an event's weight."""
        base, target = self.base(t), self.target(t)
        values, bias, changed = [], [], []
        for lam in self.candidates:
            w_hat = self.modified(t.w, lam)
            values.append(base + w_hat * target)
            if self.tuned and self.tuning == "mse":
                bias.append((t.w - w_hat) * target)
            changed.append((w_hat != t.w).astype(np.float64))
        return values + bias + changed

    def model_weights(self, t: Terms) -> list[FloatArray]:
        if not self.model_variance:
            return []
        return [self.modified(t.w, lam) for lam in self.candidates]

    def n_model_weights(self) -> int:
        return len(self.candidates) if self.model_variance else 0

    def fit(
        self,
        mean: FloatArray,
        covariance: FloatArray,
        shared: Shared,
        model_variance: ModelVariance | None = None,
    ) -> Fit:
        L = len(self.candidates)
        variances = np.diag(covariance)[:L]
        if not self.tuned:
            best = 0
        elif self.tuning == "slope":
            best = slope(mean[:L], variances, shared.n, self.delta)
        else:
            bias = mean[L : 2 * L]
            best = least_mse(variances, bias, shared, self.delta)
        model_se = _model_se(model_variance, best)
        diagnostics = {
            "lambda": self.candidates[best],
            "modified_share": float(mean[self.n_columns() - L + best]),
        }
        if model_variance is not None:
            diagnostics["reward_model_se"] = model_se
        return Fit(
            float(mean[best]),
            float(variances[best]),
            lambda means: means[:, best],
            model_se=model_se,
            diagnostics=diagnostics,
        )

    def warnings(self, fit: Fit, shared: Shared) -> list[str]:
        share = fit.diagnostics.get("modified_share", 0.0)
        if not share > MODIFIED_SHARE:
            return []
        return [
            f"lambda = {_number(fit.diagnostics['lambda'])} {self.verb} "
            f"{100 * share:.3g}% of the events: {self.consequence}."
        ]


@dataclass(frozen=True)
class ClippedIPS(TunedEstimator):
    name = "clipped_ips"
    unsupported = "clipped IPS counts those choices as earning nothing"
    verb = "clips the weights of"
    consequence = (
        "a clipped weight counts less of its reward, which biases the estimate toward 0 "
        "(Strehl et al. 2010)"
    )

    def base(self, t: Terms) -> float:
        return 0.0

    def target(self, t: Terms) -> FloatArray:
        return t.r

    def modified(self, w: FloatArray, lam: float) -> FloatArray:
        return np.minimum(w, lam)


@dataclass(frozen=True)
class TunedDR(TunedEstimator):
    """A tuned estimator of DR's form: ``dm_i + w_hat_i (r_i - q_hat(x_i, a_i))``."""

    uses_model = True
    model_variance = True

    def base(self, t: Terms) -> FloatArray:
        return t.dm

    def target(self, t: Terms) -> FloatArray:
        return t.residual


@dataclass(frozen=True)
class SwitchDR(TunedDR):
    name = "switch_dr"
    lambdas: tuple[float, ...] = SWITCH_LAMBDAS
    unsupported = "Switch-DR has only its reward model's guess for them"
    verb = "switches DR's correction off for"
    consequence = "those events count on the reward model alone, and carry its error"

    def modified(self, w: FloatArray, lam: float) -> FloatArray:
        return np.where(w <= lam, w, 0.0)


@dataclass(frozen=True)
class DRos(TunedDR):
    name = "dr_os"
    lambdas: tuple[float, ...] = SHRINKAGE_LAMBDAS
    unsupported = "DRos has only its reward model's guess for them"
    verb = "shrinks the weights of"
    consequence = "shrinking pulls the estimate toward DM's (Su et al. 2020)"

    def modified(self, w: FloatArray, lam: float) -> FloatArray:
        if lam == math.inf:
            return w
        if lam == 0.0:
            return np.zeros_like(w)
        shrunk: FloatArray = lam * w / (w * w + lam)
        return shrunk


# -- data-driven choices of lambda -------------------------------------------------------------


def slope(values: FloatArray, variances: FloatArray, n: int, delta: float) -> int:
    """The index SLOPE++ picks among estimates ``values`` with per-event variances
    ``variances`` (OBP's ``_tune_hyperparam_with_slope``): sorted by the half-width ``cnf`` of a
    one-sided Student-t bound at ``1 - delta``, widest first, each kept while its estimate is
    within ``cnf_i + C cnf_j`` of every one kept before; the last one kept."""
    # OBP's sqrt(var(x) / (n - 1)) with NumPy's var (ddof 0) is sqrt(variance / n) here
    cnf = np.sqrt(variances / n) * student_t_quantile(1.0 - delta, n - 1)
    order = np.argsort(cnf)[::-1]
    kept: list[int] = []
    for i in order:
        if kept and not np.all(np.abs(values[kept] - values[i]) <= cnf[i] + SLOPE_C * cnf[kept]):
            return kept[-1]
        kept.append(int(i))
    return kept[-1]


def least_mse(variances: FloatArray, bias: FloatArray, shared: Shared, delta: float) -> int:
    """The index of least estimated MSE: the estimate's variance plus the square of Su et al.
    (2020)'s high-probability bound on its bias (OBP's ``_estimate_mse_score`` with
    ``use_bias_upper_bound=True``); ``bias`` the means of ``(w - w_hat) target``."""
    n, log_term = shared.n, math.log(2.0 / delta)
    bound = (
        np.abs(bias)
        + math.sqrt(2.0 * shared.mean_w2 * log_term / n)
        + 2.0 * shared.max_w * log_term / (3.0 * n)
    )
    # OBP's var(x) / n with NumPy's var (ddof 0)
    scores = variances * (n - 1) / n / n + bound**2
    return int(np.argmin(scores))


def student_t_quantile(p: float, dof: int) -> float:
    """The ``p`` quantile of Student's t with ``dof`` degrees of freedom, by the Cornish-Fisher
    expansion around the normal quantile (Abramowitz and Stegun 26.7.5; within 1e-4 from 5
    degrees of freedom on, exact in the limit).

    >>> round(student_t_quantile(0.9, 9), 3), round(student_t_quantile(0.9, 10**9), 4)
    (1.383, 1.2816)
    """
    z = NormalDist().inv_cdf(p)
    v = float(max(dof, 1))
    g1 = (z**3 + z) / 4
    g2 = (5 * z**5 + 16 * z**3 + 3 * z) / 96
    g3 = (3 * z**7 + 19 * z**5 + 17 * z**3 - 15 * z) / 384
    g4 = (79 * z**9 + 776 * z**7 + 1482 * z**5 - 1920 * z**3 - 945 * z) / 92160
    return z + g1 / v + g2 / v**2 + g3 / v**3 + g4 / v**4


# -- names and specs ---------------------------------------------------------------------------

ESTIMATORS: dict[str, type[Estimator]] = {
    cls.name: cls for cls in (IPS, SNIPS, DM, DR, ClippedIPS, SNDR, SwitchDR, DRos)
}
#: The estimators :func:`~sdm_core.ope.bandit.estimate_bandit` runs when none are named.
BANDIT_ESTIMATORS = ("ips", "snips", "dm", "dr")


def parse_estimator(spec: str | Estimator) -> Estimator:
    """An estimator from its spec ``name[:key=value,...]``: ``ips``, ``switch_dr:lambda=100``,
    ``clipped_ips:lambda=auto,tuning=slope,delta=0.05`` (``lambda``: a number, ``inf`` or
    ``auto``; ``lambdas``: candidates joined by ``/``). A ValueError names what is wrong."""
    if isinstance(spec, Estimator):
        return spec
    name, _, rest = spec.strip().partition(":")
    name = name.strip()
    cls = ESTIMATORS.get(name)
    if cls is None:
        raise ValueError(f"unknown estimator(s) {[name]}; expected some of {list(ESTIMATORS)}")
    params: dict[str, Any] = {}
    for item in (part for part in rest.split(",") if part.strip()):
        key, equals, value = (part.strip() for part in item.partition("="))
        if not equals or not value:
            raise ValueError(f"estimator {spec!r}: {item.strip()!r} is not key=value")
        if not issubclass(cls, TunedEstimator):
            raise ValueError(f"estimator {name!r} has no parameters, got {key!r}")
        params |= _tuning_param(name, key, value)
    try:
        return cls(**params)
    except (TypeError, ValueError) as error:
        raise ValueError(f"estimator {spec!r}: {error}") from None


def _tuning_param(name: str, key: str, value: str) -> dict[str, Any]:
    if key == "lambda":
        return {"lambda_": None if value.lower() == "auto" else _parse_number(name, key, value)}
    if key == "lambdas":
        return {"lambdas": tuple(_parse_number(name, key, v) for v in value.split("/"))}
    if key == "tuning":
        return {"tuning": value}
    if key == "delta":
        return {"delta": _parse_number(name, key, value)}
    raise ValueError(
        f"estimator {name!r} has no parameter {key!r}; its parameters: lambda, lambdas, tuning, "
        "delta"
    )


def _parse_number(name: str, key: str, value: str) -> float:
    try:
        return float(value)
    except ValueError:
        raise ValueError(
            f"estimator {name!r}: {key} must be a number{' or auto' if key == 'lambda' else ''}"
            f", got {value!r}"
        ) from None


def _number(value: float) -> str:
    return "inf" if value == math.inf else f"{value:g}"


def split_estimators(text: str) -> list[str]:
    """A comma-separated list of estimator specs, as one option takes them: an item with
    ``=`` but no ``:`` is one more parameter of the spec before it."""
    specs: list[str] = []
    for item in (part.strip() for part in text.split(",")):
        if not item:
            continue
        if "=" in item and ":" not in item and specs:
            specs[-1] += "," + item
        else:
            specs.append(item)
    return specs


def parse_estimators(specs: Sequence[str | Estimator]) -> tuple[Estimator, ...]:
    """The estimators asked for, each once (by spec), in order; a ValueError for none, for an
    unknown one (naming every unknown) or a bad parameter."""
    items = [specs] if isinstance(specs, str) else list(specs)
    unknown = [
        s
        for s in items
        if isinstance(s, str) and s.strip().partition(":")[0].strip() not in ESTIMATORS
    ]
    if unknown:
        raise ValueError(f"unknown estimator(s) {unknown}; expected some of {list(ESTIMATORS)}")
    if not items:
        raise ValueError(f"no estimators asked for; expected some of {list(ESTIMATORS)}")
    parsed = [parse_estimator(item) for item in items]
    return tuple({estimator.spec: estimator for estimator in parsed}.values())
