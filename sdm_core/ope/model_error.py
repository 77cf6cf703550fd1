"""How far to trust the reward model: the variance its own estimation error adds to the
estimates that lean on it, and its error on the log next to a constant predictor's.

A model-based estimate ``V = (1/n) sum_i [sum_a pi_e(a|x_i) q_hat(x_i, a) + w_hat_i (r_i -
q_hat(x_i, a_i))]`` (DM: ``w_hat = 0``; Switch-DR and DRos: their modified weights) depends on
the coefficients of model ``f`` (the one that predicts fold ``f``) through its
:class:`Sensitivity`

    g_{f,a} = (1/n) sum_{i in fold f} [pi_e(a|x_i) - w_hat_i 1{a = a_i}] dq/dtheta(x_i, a)

(``dq/dtheta = phi_{i,a}`` for ridge, ``q (1 - q) phi_{i,a}`` for logistic). With DR's weights
``w_hat = w`` the bracket has mean 0, which is why DR needs no such term; with smaller weights
the model's error shows through. The sandwich covariance of the coefficients (Huber 1967, White
1980), with the small-sample factor ``m / (m - p)`` of MacKinnon and White 1985 (HC1; ``m``
training events of ``p`` coefficients), is ``Cov(theta_f, theta_f') = H_f^-1 M_ff' H_f'^-1``,
``M_ff' = sum e_f e_f' phi phi^T`` over the events both models train on (``e_f`` their residuals
under model ``f``; models of different folds share training events once there are more than 2
folds): :class:`CoefficientCovariance`. The delta method then adds
``sum_a sum_{f,f'} g_{f,a}^T Cov(theta_{f,a}, theta_{f',a}) g_{f',a}`` to the variance of the
per-event contributions, which alone treat ``q_hat`` as known and make the interval too narrow.

Both are accumulated chunk by chunk in the estimation pass: the covariance once for every
target (it depends on the model and the events alone), each target's sensitivity with it
(memory ``O(folds^2 K d^2)``; the pooled model's covariance is assembled from the same per-arm
sums). :class:`ModelCheck` compares the model's error with a constant predictor's.

References:
    Peter J. Huber. "The behavior of maximum likelihood estimates under nonstandard
    conditions." Berkeley Symposium, 1967.
    Halbert White. "A heteroskedasticity-consistent covariance matrix estimator and a direct
    test for heteroskedasticity." Econometrica, 1980.
    James G. MacKinnon and Halbert White. "Some heteroskedasticity-consistent covariance
    matrix estimators with improved finite sample properties." J. Econometrics, 1985.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from sdm_core.learner import FloatArray, IntArray
from sdm_core.ope.logs import LoggedEvents
from sdm_core.ope.numerics import chosen, matvec, squares, thin_matmul
from sdm_core.ope.reward_model import (
    Predictions,
    RewardModel,
    chosen_features,
    groups,
    mean_of,
)


class CoefficientCovariance:
    """The "meat" ``M_ff'`` of the coefficients' sandwich covariance, accumulated once per pass,
    and the variance it gives an estimate of a given :class:`Sensitivity`."""

    def __init__(self, model: RewardModel) -> None:
        self.model = model
        F, K, p = model.theta.shape
        self.M = np.zeros((F, F, K, p, p))

    def add(self, chunk: LoggedEvents, fold: IntArray) -> None:
        model = self.model
        if not len(chunk):
            return
        x = model.design.features(chunk)
        p = model.theta.shape[2]
        Z = chosen_features(chunk, x, extra=chunk.rewards)
        for g, a, block in groups(fold, chunk.arms, model.folds, model.n_arms, Z):
            S, y = block[:, :p], block[:, p]
            others = [f for f in range(model.folds) if f != g]  # the models that train on fold g
            e = {f: y - mean_of(matvec(S, model.theta[f, a]), model.kind) for f in others}
            for f in others:
                for f2 in others:
                    if f2 >= f:
                        product = thin_matmul((S * (e[f] * e[f2])[:, None]).T, S)
                        self.M[f, f2, a] += product
                        if f2 != f:
                            self.M[f2, f, a] += product

    def variance(self, gradient: FloatArray) -> float:
        """The variance of an estimate whose gradient in the coefficients is ``gradient``
        ``(folds, K, p)`` (:meth:`Sensitivity.gradient`)."""
        u = self.model.solve(gradient)
        u *= np.sqrt(self.model.small_sample_factors())[..., None]
        return float(np.einsum("fki,fhkij,hkj->", u, self.M, u))


class Sensitivity:
    """The gradients ``g`` of a target's model-based estimates in the model's coefficients: one
    base, ``sum_a pi_e(a|x) dq/dtheta(x, a)`` (DM's), and one correction per column of
    modified weights ``w_hat``, ``w_hat dq/dtheta(x, a_i)``, each estimate's gradient being the
    base minus its correction."""

    def __init__(self, model: RewardModel, corrections: int) -> None:
        self.model = model
        F, K, p = model.theta.shape
        self.base = np.zeros((F, K, p))
        self.corrections = np.zeros((corrections, F, K, p))
        self.n = 0

    def add(
        self,
        chunk: LoggedEvents,
        fold: IntArray,
        pi: FloatArray,
        q: FloatArray,
        weights: Sequence[FloatArray],
    ) -> None:
        """A block of events, its target probabilities and predictions, and the ``w_hat``
        columns of the corrections, in order."""
        model = self.model
        if not len(chunk):
            return
        self.n += len(chunk)
        x = model.design.features(chunk)
        slope = np.ones_like(q) if model.kind == "ridge" else q * (1.0 - q)  # dq / d(theta.phi)
        s = pi * slope
        for f in range(model.folds):
            rows = fold == f
            s_f = s[rows]
            self.base[f, :, -1] += s_f.sum(axis=0)
            if x is not None and x.ndim == 2:
                self.base[f, :, :-1] += thin_matmul(s_f.T, x[rows])
            elif x is not None:
                self.base[f, :, :-1] += np.einsum("nk,nkd->kd", s_f, x[rows])
        if not weights:
            return
        p = model.theta.shape[2]
        W = np.column_stack(weights) * chosen(slope, chunk.arms)[:, None]
        rows = np.hstack([chosen_features(chunk, x), W])
        for g, a, block in groups(fold, chunk.arms, model.folds, model.n_arms, rows):
            self.corrections[:, g, a, :] += thin_matmul(block[:, p:].T, block[:, :p])

    def gradient(self, correction: int | None = None) -> FloatArray:
        """``g`` of DM (``correction=None``) or of the estimate of that correction, per event."""
        if not self.n:
            return np.zeros_like(self.base)
        total = self.base if correction is None else self.base - self.corrections[correction]
        gradient: FloatArray = np.where(self.model.trained[..., None], total / self.n, 0.0)
        return gradient


# -- how good the model is ---------------------------------------------------------------------


@dataclass(frozen=True)
class ModelReport:
    """The reward model's error on the log next to a constant predictor's.

    Attributes:
        model: what the model is (kind, structure, folds, fold seed; or the supplied column).
        held_out: whether each event's error is from a model that never saw it (cross-fitted);
            supplied predictions are compared in-sample, with the log's own mean reward.
        events: the events compared.
        rmse: the root mean squared error of ``q_hat(x_i, a_i)`` against ``r_i``.
        constant_rmse: the same for the constant predictor (the mean reward of the training
            folds; in-sample, the log's mean reward).
        mean_prediction, mean_reward: the mean of ``q_hat(x_i, a_i)`` and of ``r_i``: a
            calibrated model has them close, however rare the rewards.
        warnings: when the model predicts no better than the constant, or is miscalibrated.
    """

    model: dict[str, Any]
    held_out: bool
    events: int
    rmse: float
    constant_rmse: float
    mean_prediction: float
    mean_reward: float
    warnings: tuple[str, ...]

    def to_dict(self) -> dict[str, Any]:
        return asdict(self)


class ModelCheck:
    """The sums behind a :class:`ModelReport`, accumulated in the estimation pass."""

    def __init__(self, model: Predictions) -> None:
        self.model = model
        self.n = 0
        self.squared_error = self.constant_error = 0.0
        self.prediction_sum = self.reward_sum = self.reward_squares = 0.0

    def add(self, chunk: LoggedEvents, q: FloatArray, fold: IntArray | None) -> None:
        r = chunk.rewards
        q_a = chosen(q, chunk.arms)
        self.n += len(r)
        residual = r - q_a
        self.squared_error += squares(residual)
        self.prediction_sum += float(q_a.sum())
        self.reward_sum += float(r.sum())
        self.reward_squares += squares(r)
        if isinstance(self.model, RewardModel) and fold is not None:
            self.constant_error += squares(r - self.model.fold_means[fold])

    def report(self) -> ModelReport:
        n = self.n
        held_out = isinstance(self.model, RewardModel)
        if not n:
            nan = math.nan
            return ModelReport(self.model.describe(), held_out, 0, nan, nan, nan, nan, ())
        mean_reward = self.reward_sum / n
        spread = math.sqrt(max(self.reward_squares / n - mean_reward**2, 0.0))
        constant_rmse = math.sqrt(self.constant_error / n) if held_out else spread
        rmse = math.sqrt(self.squared_error / n)
        mean_prediction = self.prediction_sum / n
        found = []
        where = "held out" if held_out else "on the log"
        if not rmse < constant_rmse:
            found.append(
                f"The reward model predicts no better than a constant ({where}: RMSE "
                f"{rmse:.4g} against {constant_rmse:.4g}): DM rests on a model the log does not "
                "support, and the DR family gains little from it (try another reward model, a "
                "larger ridge penalty, or features that explain the reward)."
            )
        gap = abs(mean_prediction - mean_reward)
        if gap > 3.0 * spread / math.sqrt(n) and gap > 0.1 * abs(mean_reward):
            found.append(
                f"The reward model is not calibrated: its mean prediction {mean_prediction:.4g} "
                f"is far from the mean reward {mean_reward:.4g} ({where}), so DM is biased."
            )
        return ModelReport(
            self.model.describe(),
            held_out,
            n,
            rmse,
            constant_rmse,
            mean_prediction,
            mean_reward,
            tuple(found),
        )
