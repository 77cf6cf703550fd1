"""LinUCB with disjoint linear models (notes §2.2.1, Algorithm 3; Li et al. 2010, Algorithm 1).

Each arm ``k`` keeps a ridge regression of reward on context, Eq. 5::

    theta_k = (D_k^T D_k + lam I)^-1 D_k^T c_k = A_k^-1 b_k

with ``A_k = lam I + sum x x^T`` and ``b_k = sum r x`` over the rounds ``k`` was played, and plays
the arm with the highest upper confidence bound (Algorithm 3, line 11)::

    a_t = argmax_k theta_k^T x_{t,k} + alpha sqrt(x_{t,k}^T A_k^-1 x_{t,k}),
    alpha = 1 + sqrt(log(2 / delta) / 2).

The context is either one vector ``x_t`` shared by all arms, shape ``(d,)``, or one vector per arm
``x_{t,k}``, shape ``(K, d)``. With ``shared_model=True`` all arms share one ridge regression
``(A, b)``: Li et al.'s reading of ``x_{t,k}``, whose features describe the action as well as the
user (notes §2.2.1), so what is learned about one action's features carries over to every
action that has them, including actions never played (the Personalizer surface of the service
uses this, with actions that change from request to request).

All arms are scored at once, and ``A_k^-1`` and ``theta_k`` are kept current by the
Sherman-Morrison identity, so no step inverts a matrix. They are kept in one array,
``theta_A_inv`` (row 0 of model ``k`` is ``theta_k``, rows 1 to d are ``A_k^-1``), so that one
matrix product gives every arm's mean and ``A_k^-1 x`` for a shared context; the few numbers per
arm that follow are Python floats (quicker than NumPy calls for a few arms).
Offline evaluation scores a whole chunk of logged contexts, ``(n, d)`` or ``(n, K, d)``, in one
pass (:meth:`LinUCB.batch_probabilities`).
``A`` and ``b`` are the serialized state (additive, so several processes can add to them);
``A_inv`` and ``theta`` are derived from them on load.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from sdm_core.bandits.base import BanditPolicy
from sdm_core.learner import (
    BoolArray,
    Distribution,
    FloatArray,
    IntArray,
    as_finite_vector,
    batch_argmax_probabilities,
    best_arms,
    eligible_masks,
    masked,
)


def alpha_for(delta: float) -> float:
    """The exploration weight ``alpha = 1 + sqrt(log(2/delta)/2)`` of Li et al. (notes §2.2.1)."""
    return 1.0 + math.sqrt(math.log(2.0 / delta) / 2.0)


@dataclass(kw_only=True)
class LinUCB(BanditPolicy):
    """Disjoint LinUCB over a shared context ``(d,)`` or per-arm contexts ``(K, d)``.

    Parameters:
        n_arms: number of arms ``K``.
        context_dim: dimension ``d`` of a context vector.
        lam: ridge regularization ``lambda``; ``A_k`` starts at ``lam * I``.
        delta: confidence level in (0, 1) that sets ``alpha``.
        alpha: the exploration weight itself, overriding ``delta``.
        shared_model: one ``(A, b)`` for all arms instead of one per arm; needs per-arm
            contexts ``(K, d)``.
        exploration: uniform mixing rate (see :mod:`sdm_core.bandits.base`).

    Example:
        >>> import numpy as np
        >>> policy = LinUCB(n_arms=2, context_dim=2, alpha=0.0)
        >>> policy.update([1.0, 0.0], 1, 1.0)
        >>> policy.probabilities([1.0, 0.0]).tolist()
        [0.0, 1.0]
    """

    algorithm = "linucb"
    observes = "context"
    update_rule = "linucb"
    update_parameters = ("shared_model",)
    derived_fields = ("theta_A_inv",)

    context_dim: int
    lam: float = 1.0
    delta: float = 0.05
    alpha: float | None = None
    shared_model: bool = False
    A: FloatArray = field(init=False)
    b: FloatArray = field(init=False)
    #: ``(models, d + 1, d)``: ``theta_k`` in row 0 of model ``k``, ``A_k^-1`` below it.
    theta_A_inv: FloatArray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        super().__post_init__()
        if self.context_dim < 1:
            raise ValueError(f"context_dim must be at least 1, got {self.context_dim}")
        if self.lam <= 0.0:
            raise ValueError(f"lam must be positive, got {self.lam}")
        if not 0.0 < self.delta < 1.0:
            raise ValueError(f"delta must be in (0, 1), got {self.delta}")
        if self.alpha is None:
            self.alpha = alpha_for(self.delta)
        if self.alpha < 0.0:
            raise ValueError(f"alpha must be non-negative, got {self.alpha}")
        identity = np.eye(self.context_dim)
        models = 1 if self.shared_model else self.n_arms
        self.A = np.tile(self.lam * identity, (models, 1, 1))  # line 5
        self.b = np.zeros((models, self.context_dim))  # line 6
        # refresh_derived's result for this A and b, without inverting: theta 0, A^-1 = I / lam
        self.theta_A_inv = np.zeros((models, self.context_dim + 1, self.context_dim))
        self.theta_A_inv[:, 1:] = identity / self.lam
        # Room for an update's outer product and scaled context; not state.
        self.scratch = (np.empty((self.context_dim, self.context_dim)), np.empty(self.context_dim))

    @property
    def A_inv(self) -> FloatArray:
        """``A_k^-1`` of each model, ``(models, d, d)`` (a view of :attr:`theta_A_inv`)."""
        return self.theta_A_inv[:, 1:]

    @property
    def theta(self) -> FloatArray:
        """The ridge estimate ``theta_k`` of each model, ``(models, d)`` (a view)."""
        return self.theta_A_inv[:, 0]

    def refresh_derived(self) -> None:
        A_inv = np.linalg.inv(self.A).astype(np.float64)
        self.theta_A_inv = np.empty((len(A_inv), self.context_dim + 1, self.context_dim))
        self.theta_A_inv[:, 0] = np.einsum("kij,kj->ki", A_inv, self.b)  # line 8
        self.theta_A_inv[:, 1:] = A_inv

    def shared_context(self, context: ArrayLike | None) -> FloatArray | None:
        """``context`` as an array if it is one context ``(d,)`` shared by disjoint models, not
        yet checked for NaN and infinities: a non-finite context makes every mean
        ``theta_k . x`` and width ``x^T A_k^-1 x`` non-finite, so the scores of a decision and
        the Sherman-Morrison denominator of an update tell, and :meth:`check_context` then
        decides (finite numbers whose products overflow pass; an infinite context is rejected
        after NumPy's warning of the invalid products). ``None`` for anything else, which gets
        the full check first."""
        if context is None or self.shared_model:
            return None
        x = np.asarray(context, dtype=np.float64)
        return x if x.shape == (self.context_dim,) else None

    def check_context(self, context: ArrayLike | None) -> FloatArray:
        if context is None:
            raise ValueError("LinUCB needs a context")
        x = as_finite_vector(context, "context")
        d, k = self.context_dim, self.n_arms
        if x.shape != (d,) and x.shape != (k, d):
            raise ValueError(
                f"context must have shape ({d},) or ({k}, {d}) (one row per arm), got {x.shape}"
            )
        return x

    def check_contexts(self, contexts: ArrayLike | None, n: int) -> FloatArray:
        """``n`` events' contexts, ``(n, d)`` or ``(n, K, d)``, checked."""
        if contexts is None:
            raise ValueError("LinUCB needs a context for every event; these events have none")
        X = as_finite_vector(contexts, "contexts")
        d, k = self.context_dim, self.n_arms
        if self.shared_model and X.shape[1:] != (k, d):
            raise ValueError(f"each event's context must have shape ({k}, {d}), got {X.shape[1:]}")
        if X.shape[1:] != (d,) and X.shape[1:] != (k, d):
            raise ValueError(
                f"each event's context must have shape ({d},) or ({k}, {d}) (one row per arm), "
                f"got {X.shape[1:]}"
            )
        if len(X) != n:
            raise ValueError(f"{len(X)} contexts for {n} events")
        return X

    def model_of(self, arm: int) -> int:
        """The index of the ridge regression ``(A, b)`` that arm ``arm`` learns into."""
        return 0 if self.shared_model else arm

    def upper_bounds(self, x: FloatArray) -> FloatArray:
        """``theta_k^T x_{t,k} + alpha sqrt(x_{t,k}^T A_k^-1 x_{t,k})`` for every arm at once."""
        return np.array(self.bounds(x))

    def bounds(self, x: FloatArray) -> list[float]:
        """:meth:`upper_bounds` as Python floats."""
        if self.shared_model:  # row k is x_{t,k}, one model for all
            if x.ndim == 1:
                raise ValueError("a shared model needs one context row per arm")
            mean = x @ self.theta[0]
            width2 = (x @ self.A_inv[0] * x).sum(axis=1)
        elif x.ndim == 1:  # one context shared by all arms: one product, then x^T (A_k^-1 x)
            scored = self.theta_A_inv @ x
            # One dot product per arm, each computed alike, so arms in one state tie exactly
            # (one (K, d) x (d,) product computes its last rows another way).
            mean, width2 = scored[:, 0], (scored[:, None, 1:] @ x)[:, 0]
        else:  # row k is x_{t,k}
            mean = np.einsum("ki,ki->k", self.theta, x)
            width2 = (np.einsum("kij,kj->ki", self.A_inv, x) * x).sum(axis=1)
        alpha = self.alpha
        assert alpha is not None
        return [  # a rounding below zero is a zero width
            m + alpha * math.sqrt(w if w > 0.0 else 0.0)
            for m, w in zip(mean.tolist(), width2.tolist(), strict=True)
        ]

    def scores(self, obs: ArrayLike | None) -> FloatArray:
        return self.upper_bounds(self.check_context(obs))

    def greedy_actions(self, observations: ArrayLike | None, n: int) -> IntArray:
        """``argmax_k theta_k^T x`` of each context (the ridge estimate, without the bonus)."""
        X = self.check_contexts(observations, n)
        if X.ndim == 2:  # one context for every arm
            means = X @ self.theta[0].T if self.shared_model else X @ self.theta.T
        else:
            theta = self.theta[[self.model_of(k) for k in range(self.n_arms)]]
            means = np.einsum("tki,ki->tk", X, theta)
        actions: IntArray = means.argmax(axis=1)
        return actions

    def batch_upper_bounds(self, X: FloatArray, arms: BoolArray | None = None) -> FloatArray:
        """:meth:`upper_bounds` of ``n`` events at once: ``X`` is ``(n, d)`` or ``(n, K, d)``.

        ``arms``: score only these arms (the others get ``-inf``), e.g. those eligible in some
        event: a log of Personalizer decisions has 50 positions, most of them always empty.
        """
        assert self.alpha is not None
        bounds = np.full((len(X), self.n_arms), -np.inf)
        scored = range(self.n_arms) if arms is None else np.flatnonzero(arms).tolist()
        for k in scored:  # K products (n, d) x (d, d); A_k^-1 is symmetric
            x = X if X.ndim == 2 else X[:, k]  # x_{t,k} of every event t
            m = self.model_of(k)
            width = np.sqrt(np.maximum(np.einsum("ti,ti->t", x @ self.A_inv[m], x), 0.0))
            bounds[:, k] = x @ self.theta[m] + self.alpha * width
        return bounds

    def distribution(
        self, context: ArrayLike | None = None, eligible: ArrayLike | None = None
    ) -> Distribution:
        """Line 11: the arm of the highest upper bound (ties split evenly), mixed with
        exploration."""
        mask, mask_key = self.eligibility(eligible)
        x = self.shared_context(context)
        if x is None:
            bounds = self.bounds(self.check_context(context))
        else:
            bounds = self.bounds(x)
            if not math.isfinite(sum(bounds)):
                self.check_context(context)
        return self.argmax_distribution(best_arms(masked(bounds, mask)), mask, mask_key)

    def batch_probabilities(self, contexts: ArrayLike | None, eligible: ArrayLike) -> FloatArray:
        """Line 11 for ``n`` events at once, ties split evenly, mixed with ``exploration``."""
        masks = eligible_masks(eligible, self.n_arms)
        X = self.check_contexts(contexts, len(masks))
        some_eligible = np.asarray(masks.any(axis=0), dtype=bool)
        p = batch_argmax_probabilities(self.batch_upper_bounds(X, some_eligible), masks)
        return self.mix_exploration(p, masks)

    def update(self, context: ArrayLike | None, arm: int, reward: float) -> None:
        """Lines 12-13 for the played arm; ``context`` as given to select, or just ``x_{t,arm}``."""
        self.check_arm_reward(arm, reward)
        x = shared = self.shared_context(context)
        if x is None:
            x = self.check_context(context)
            if x.ndim == 2:
                x = x[arm]
        m = self.model_of(arm)
        A, b, model = self.A[m], self.b[m], self.theta_A_inv[m]  # views of the arm's model
        A_inv = model[1:]
        A_inv_x = A_inv @ x  # Sherman-Morrison: (A + x x^T)^-1 from A^-1, no inversion
        denominator = 1.0 + x @ A_inv_x
        if shared is not None and not math.isfinite(denominator):
            self.check_context(context)  # before anything changes
        outer, scaled = self.scratch  # the products, written in place (no temporaries)
        A += np.multiply(x[:, None], x, out=outer)  # line 12
        b += np.multiply(x, reward, out=scaled)  # line 13
        step = np.multiply(A_inv_x[:, None], A_inv_x, out=outer)
        step /= denominator
        A_inv -= step
        np.matmul(A_inv, b, out=model[0])  # theta = A^-1 b
