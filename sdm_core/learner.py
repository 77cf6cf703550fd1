"""The types every learner shares: bandits, tabular and neural policies alike.

A learner decides among ``n_arms`` discrete actions with probabilities it can always state, and
learns from what followed. The decision side, :class:`DiscretePolicy`:

- ``probabilities(obs, eligible)``: the full probability of each action for this observation.
  It is a pure function of the state and the observation, so a decision's propensity is always
  known;
- ``select(obs, rng, eligible)``: a :class:`Decision` drawn from those probabilities with
  ``rng`` (the service seeds ``rng`` from the event id, so one event id gives one decision);
- ``batch_probabilities(obs, eligible)``: the rows ``probabilities(obs[i], eligible[i])`` of a
  whole chunk of logged events at once, for offline evaluation (:mod:`sdm_core.ope`);
- ``to_dict()`` / :func:`sdm_core.policies.policy_from_dict`: the hyperparameters and state as
  plain JSON values (never pickle).

The learning side: ``learn(transition)`` for online learners, one :class:`Transition` at a time.

What a policy observes depends on the algorithm: nothing (context-free bandits), a context
vector (LinUCB), a state id (tabular Q-learning) or an observation array (neural policies).

Deterministic rules (UCB, LinUCB, ETC, greedy) put probability 1 on their argmax, split evenly
between tied actions. ``exploration`` mixes any policy with the uniform choice over eligible
actions: ``p = (1 - exploration) * p_policy + exploration / |eligible|``, so propensities are
never zero when ``exploration > 0`` and logs stay usable for offline evaluation.

A decision is drawn from a :class:`Distribution`: the probabilities with their running sums as
Python floats, so a draw is one bisection. Where a policy's distribution takes few values, such
as a deterministic rule's, which depends only on its best arms, the eligible arms and the
exploration rate (:meth:`DiscretePolicy.argmax_distribution`), it is built once and shared
(read-only) between decisions: ``benchmarks/bandits.py`` holds the decision path to lean loops.
"""

from __future__ import annotations

import bisect
import dataclasses
import itertools
import math
import types
import typing
from collections.abc import Hashable
from dataclasses import dataclass
from statistics import NormalDist
from typing import Any, ClassVar, Literal, Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IntArray = NDArray[np.int64]

#: What a policy decides on: nothing (context-free), a context vector (``(d,)``, or ``(K, d)``
#: per-arm contexts), or a state id of a tabular environment.
Observes = Literal["nothing", "context", "state"]

#: The standard normal quantile of a two-sided 95% interval (1.96).
Z_95 = NormalDist().inv_cdf(0.975)


class UniformSource(Protocol):
    """Where a decision's uniform number comes from: a ``np.random.Generator``, or anything with
    ``random()`` (the service derives it from the event id)."""

    def random(self) -> float: ...


@dataclass(frozen=True, slots=True)
class Decision:
    """One drawn action with the probability it was drawn with and the whole distribution."""

    arm: int
    propensity: float
    probabilities: FloatArray


class Distribution:
    """The probability of each arm, ready to draw from as :func:`sample_index` draws.

    ``probabilities`` is the array every :class:`Decision` drawn from it carries; the running
    sums and the arm of probability 1 (if any) are computed at the first draw and kept, as are
    the decisions themselves (frozen, so one per arm can be handed out again).
    """

    __slots__ = ("cdf", "decisions", "probabilities", "sure", "values")

    def __init__(self, probabilities: FloatArray, values: list[float] | None = None) -> None:
        """``values``: the probabilities as Python floats, if at hand."""
        self.probabilities = probabilities
        self.values = values
        self.cdf: list[float] = []
        self.sure = -1
        self.decisions: list[Decision | None] = []

    def draw(self, rng: UniformSource) -> Decision:
        """A decision drawn with one ``rng.random()`` through the inverse CDF (no draw when one
        arm has probability 1)."""
        if not self.decisions:
            if self.values is None:
                self.values = self.probabilities.tolist()
            values = self.values
            top = max(values)  # the first maximum, as argmax (probabilities hold no NaN)
            if top == 1.0:
                self.sure = values.index(top)
            else:
                self.cdf = list(itertools.accumulate(values))  # np.cumsum's order: same sums
            self.decisions = [None] * len(values)
        arm = self.sure
        if arm < 0:
            cdf = self.cdf
            arm = bisect.bisect_right(cdf, rng.random() * cdf[-1])  # searchsorted, side="right"
            if arm >= len(cdf):  # rounding put u*total at the very top: the last possible arm
                arm = max(k for k, p in enumerate(self.probabilities.tolist()) if p > 0)
        decision = self.decisions[arm]
        if decision is None:
            decision = Decision(arm, float(self.probabilities[arm]), self.probabilities)
            self.decisions[arm] = decision
        return decision


#: The most shared distributions one policy keeps (:meth:`DiscretePolicy.share`); past it they
#: are forgotten and rebuilt as they come back.
MAX_SHARED_DISTRIBUTIONS = 1024


@dataclass(frozen=True, slots=True)
class Transition:
    """One step of experience: in ``obs`` the learner took ``action``, got ``reward`` and saw
    ``next_obs``. ``terminated``: the episode ended there (no value after it); ``truncated``: a
    time limit stopped it (the value of ``next_obs`` still counts). A bandit round is a
    transition with ``next_obs=None`` and ``terminated=True``."""

    obs: Any
    action: Any
    reward: float
    next_obs: Any = None
    terminated: bool = True
    truncated: bool = False


@dataclass(kw_only=True)
class DiscretePolicy:
    """Shared plumbing of discrete policies: eligibility, exploration mixing, sampling, state.

    A policy is a dataclass: its constructor arguments are the hyperparameters, its other fields
    are the learned state (plain NumPy arrays). Subclasses implement ``policy_probabilities``
    (before exploration mixing) and ``learn``; a policy with a quicker way to its whole
    distribution overrides :meth:`distribution` instead, which :meth:`probabilities` and
    :meth:`select` read.
    """

    algorithm: ClassVar[str]
    #: What the policy decides on (generic code reads this, never the concrete class).
    observes: ClassVar[Observes] = "nothing"
    #: How its state changes with one reward, as the service applies it in Redis: ``counts``
    #: (per-arm count and reward sum), ``linucb`` (also a ridge regression ``A``, ``b`` per
    #: model) or ``qlearning`` (a table ``Q``, ``visits`` over states); ``None``: not served.
    update_rule: ClassVar[str | None] = "counts"
    #: The hyperparameters that update needs (the service stores them beside the state).
    update_parameters: ClassVar[tuple[str, ...]] = ()
    #: State fields recomputed from the others after loading, never serialized.
    derived_fields: ClassVar[tuple[str, ...]] = ()

    n_arms: int
    exploration: float = 0.0

    def __post_init__(self) -> None:
        check_hyperparameters(self)
        if self.n_arms < 1:
            raise ValueError(f"n_arms must be at least 1, got {self.n_arms}")
        if not 0.0 <= self.exploration <= 1.0:
            raise ValueError(f"exploration must be in [0, 1], got {self.exploration}")
        # Distributions that depend on no learned state, by key (share); not state.
        self.shared_distributions: dict[Hashable, Distribution] = {}

    # -- the uniform API -------------------------------------------------------------------

    def probabilities(
        self, context: ArrayLike | None = None, eligible: ArrayLike | None = None
    ) -> FloatArray:
        """Probability of each arm for ``context``; zero for arms that are not ``eligible``.
        The array may be shared between calls, and is then read-only."""
        return self.distribution(context, eligible).probabilities

    def distribution(
        self, context: ArrayLike | None = None, eligible: ArrayLike | None = None
    ) -> Distribution:
        """:meth:`probabilities` ready to draw from: ``policy_probabilities`` mixed with
        ``exploration``."""
        mask = None if eligible is None else eligible_mask(eligible, self.n_arms)
        p = self.policy_probabilities(self.check_context(context), mask)
        return Distribution(self.mix_exploration(p, mask))

    def select(
        self,
        context: ArrayLike | None,
        rng: UniformSource,
        eligible: ArrayLike | None = None,
    ) -> Decision:
        """Draw an arm from :meth:`probabilities` with ``rng``."""
        return self.distribution(context, eligible).draw(rng)

    def batch_probabilities(self, contexts: ArrayLike | None, eligible: ArrayLike) -> FloatArray:
        """The rows ``probabilities(contexts[i], eligible[i])`` for ``n`` events, shape ``(n, K)``.

        ``eligible`` is an ``(n, K)`` boolean mask; ``contexts`` has one row per event (or is
        ``None``). A policy that ignores the context has one distribution per distinct mask, so
        it computes one row per mask and broadcasts it; others fall back to a loop over the rows
        unless they override this with a vectorized version (LinUCB, Q-learning).
        """
        masks = eligible_masks(eligible, self.n_arms)
        x = batch_contexts(contexts, len(masks))
        if len(masks) == 0:
            return np.zeros((0, self.n_arms))
        if self.ignores_context():
            # The distinct masks: each row packed into bytes, so one sort of n keys finds them.
            packed = np.packbits(masks, axis=1)
            keys = packed.view(np.dtype((np.void, packed.shape[1]))).ravel()
            _, first, which = np.unique(keys, return_index=True, return_inverse=True)
            rows = np.stack([self.probabilities(None, masks[i]) for i in first])
            return rows[which.reshape(-1)]
        return np.stack(
            [self.probabilities(None if x is None else x[i], mask) for i, mask in enumerate(masks)]
        )

    def ignores_context(self) -> bool:
        """Whether the distribution is the same for every context (context-free policies)."""
        return self.observes == "nothing"

    def policy_probabilities(
        self, context: FloatArray | None, mask: BoolArray | None
    ) -> FloatArray:
        """The policy's own distribution over arms before exploration; ``mask=None``: all arms."""
        raise NotImplementedError

    def learn(self, transition: Transition) -> None:
        """Learn from one transition."""
        raise NotImplementedError

    def check_context(self, context: ArrayLike | None) -> FloatArray | None:
        """Validate the context; context-free policies accept and ignore any context."""
        return None

    def greedy_actions(self, observations: ArrayLike | None, n: int) -> IntArray:
        """The action the learned estimates rank first for each of ``n`` observations (no
        exploration, no bonus; ties to the lowest action)."""
        raise NotImplementedError

    def scores(self, obs: ArrayLike | None) -> FloatArray:
        """The score of each action the policy ranks by (its probabilities unless it has
        finer ones, such as LinUCB's upper confidence bounds)."""
        return self.probabilities(obs)

    def reward_range(self) -> tuple[float, float]:
        """The rewards this policy can learn."""
        return (-math.inf, math.inf)

    @property
    def bootstraps(self) -> bool:
        """Whether it learns from where a step led (a next state), not the reward alone."""
        return False

    # -- state as plain JSON values ------------------------------------------------------------

    def state_arrays(self) -> dict[str, FloatArray]:
        """The learned state (what :meth:`to_dict` serializes, as arrays): its layout is the
        policy's fields, so a store keeps them under these names."""
        return {
            f.name: np.asarray(getattr(self, f.name), dtype=np.float64)
            for f in dataclasses.fields(self)
            if not f.init and f.name not in self.derived_fields
        }

    def to_dict(self) -> dict[str, Any]:
        """Hyperparameters and learned state as JSON-serializable values (no pickle)."""
        params: dict[str, Any] = {}
        state: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if f.init:
                params[f.name] = value
            elif f.name not in self.derived_fields:
                state[f.name] = value.tolist() if isinstance(value, np.ndarray) else value
        return {"algorithm": self.algorithm, "params": params, "state": state}

    def load_state(self, state: dict[str, Any]) -> None:
        """Replace the learned state with ``state`` (as produced by :meth:`to_dict`)."""
        for f in dataclasses.fields(self):
            if f.init or f.name in self.derived_fields:
                continue
            current = getattr(self, f.name)
            if isinstance(current, np.ndarray):
                value = np.asarray(state[f.name], dtype=current.dtype)
                if value.shape != current.shape:
                    raise ValueError(
                        f"state field {f.name!r} has shape {value.shape}, expected {current.shape}"
                    )
                setattr(self, f.name, value)
            else:
                setattr(self, f.name, type(current)(state[f.name]))
        self.refresh_derived()

    def refresh_derived(self) -> None:
        """Recompute the ``derived_fields`` from the serialized state."""

    # -- shared helpers for subclasses ---------------------------------------------------------

    def eligibility(self, eligible: ArrayLike | None) -> tuple[list[bool] | None, bytes | None]:
        """The checked mask of ``eligible`` as Python bools (``None``: every arm) and its bytes,
        a key of the distributions it gives."""
        if eligible is None:
            return None, None
        mask = eligible_mask(eligible, self.n_arms)
        return mask.tolist(), mask.tobytes()

    def argmax_distribution(
        self, best: int | tuple[int, ...], mask: list[bool] | None, mask_key: bytes | None
    ) -> Distribution:
        """:func:`argmax_probabilities` given its best arms (:func:`best_arms`) mixed with
        ``exploration`` over the ``mask``'s arms, shared: it depends on nothing else."""
        key = (best, mask_key, self.exploration)
        distribution = self.shared_distributions.get(key)
        if distribution is None:
            values = argmax_values(best, self.n_arms)
            if self.exploration == 0.0:
                distribution = self.share(key, np.array(values), values)
            else:
                p = self.mix_exploration(np.array(values), as_mask(mask))
                distribution = self.share(key, p)
        return distribution

    def share(
        self, key: Hashable, p: FloatArray, values: list[float] | None = None
    ) -> Distribution:
        """``p`` (``values``: as floats) made read-only and kept under ``key``, to be handed out
        again."""
        if len(self.shared_distributions) >= MAX_SHARED_DISTRIBUTIONS:
            self.shared_distributions.clear()
        p.flags.writeable = False
        distribution = self.shared_distributions[key] = Distribution(p, values)
        return distribution

    def mix_exploration(self, p: FloatArray, mask: BoolArray | None) -> FloatArray:
        """``(1 - exploration) p + exploration * uniform(eligible)``, for one row ``(K,)`` or a
        batch ``(n, K)`` with its masks ``(n, K)``."""
        if self.exploration == 0.0:
            return p
        mixed: FloatArray = (1.0 - self.exploration) * p + self.exploration * uniform(
            mask, self.n_arms
        )
        return mixed

    def check_arm_reward(self, arm: int, reward: float) -> None:
        if not 0 <= arm < self.n_arms:
            raise ValueError(f"arm must be in [0, {self.n_arms}), got {arm}")
        if not math.isfinite(reward):
            raise ValueError(f"reward must be a finite number, got {reward}")


def check_hyperparameters(policy: DiscretePolicy) -> None:
    """``ValueError`` naming the first hyperparameter (constructor argument) whose value is not
    of its annotated type: an integer (not a float or a bool), a finite number, a bool, one of a
    ``Literal``'s values, or ``None`` where the annotation allows it. Ranges are each
    algorithm's own checks."""
    hints = typing.get_type_hints(type(policy))
    for f in dataclasses.fields(policy):
        if f.init:
            check_hyperparameter(f.name, getattr(policy, f.name), hints[f.name])


def check_hyperparameter(name: str, value: object, annotation: object) -> None:
    union = typing.get_origin(annotation) in (typing.Union, types.UnionType)
    options = typing.get_args(annotation) if union else (annotation,)
    if any(accepts(option, value) for option in options):
        return
    wanted = " or ".join(describe(option) for option in options)
    raise ValueError(f"{name} must be {wanted}, got {value!r}")


def accepts(annotation: object, value: object) -> bool:
    if annotation is type(None):
        return value is None
    if annotation is bool:
        return isinstance(value, bool | np.bool_)
    if annotation is int:
        return isinstance(value, int | np.integer) and not isinstance(value, bool)
    if annotation is float:
        number = isinstance(value, int | float | np.integer | np.floating)
        return number and not isinstance(value, bool) and math.isfinite(value)  # type: ignore[arg-type]
    if annotation is str:
        return isinstance(value, str)
    if typing.get_origin(annotation) is Literal:
        return value in typing.get_args(annotation)
    return True  # another type: the algorithm checks it


def describe(annotation: object) -> str:
    names: dict[object, str] = {
        type(None): "null",
        bool: "true or false",
        int: "an integer",
        float: "a finite number",
    }
    if annotation in names:
        return names[annotation]
    if typing.get_origin(annotation) is Literal:
        return "one of " + ", ".join(repr(v) for v in typing.get_args(annotation))
    return getattr(annotation, "__name__", str(annotation))


def eligible_mask(eligible: ArrayLike, n_arms: int) -> BoolArray:
    """Validate a boolean mask of eligible arms."""
    mask = np.asarray(eligible, dtype=bool)
    if mask.shape != (n_arms,):
        raise ValueError(f"eligible must be a boolean mask of length {n_arms}, got {mask.shape}")
    if not mask.any():
        raise ValueError("at least one arm must be eligible")
    return mask


def eligible_masks(eligible: ArrayLike, n_arms: int) -> BoolArray:
    """Validate ``(n, K)`` boolean masks of eligible arms, one row per event."""
    masks = np.asarray(eligible, dtype=bool)
    if masks.ndim != 2 or masks.shape[1] != n_arms:
        raise ValueError(
            f"eligible must be boolean masks of shape (n, {n_arms}), one row per event, "
            f"got {masks.shape}"
        )
    empty = np.flatnonzero(~masks.any(axis=1))
    if empty.size:
        raise ValueError(f"at least one arm must be eligible; row {int(empty[0])} has none")
    return masks


def batch_contexts(contexts: ArrayLike | None, n: int) -> NDArray[Any] | None:
    """``contexts`` as an array with one row per event (``n`` rows), or ``None``."""
    if contexts is None:
        return None
    x = np.asarray(contexts)
    if x.ndim == 0 or len(x) != n:
        raise ValueError(f"contexts must have one row per event ({n}), got shape {x.shape}")
    return x


def uniform(mask: BoolArray | None, n_arms: int) -> FloatArray | float:
    """The uniform distribution over the eligible arms (all arms for ``mask=None``); ``mask``
    is one row ``(K,)`` or a batch of rows ``(n, K)``."""
    if mask is None:
        return 1.0 / n_arms
    if mask.ndim == 1:
        return mask / np.count_nonzero(mask)
    return mask / np.count_nonzero(mask, axis=1, keepdims=True)


def as_mask(mask: list[bool] | None) -> BoolArray | None:
    """A mask of :meth:`DiscretePolicy.eligibility` as an array again."""
    return None if mask is None else np.array(mask, dtype=bool)


def masked(scores: list[float], mask: list[bool] | None) -> list[float]:
    """``scores`` with ``-inf`` for the arms not in ``mask``, as :func:`argmax_probabilities`
    masks them."""
    if mask is None:
        return scores
    return [score if eligible else -math.inf for score, eligible in zip(scores, mask, strict=True)]


def best_arms(scores: list[float]) -> int | tuple[int, ...]:
    """The arm of the highest score, or the arms exactly tied for it: where
    :func:`argmax_probabilities` puts its mass, found on Python floats (quicker than NumPy for a
    few arms). A NaN score is the highest, the first one alone, as ``argmax`` has it."""
    top = max(scores)
    total = sum(scores)
    if total != total:  # a NaN, or infinities of both signs
        nan = [k for k, score in enumerate(scores) if score != score]
        if nan:
            return nan[0]
    if scores.count(top) == 1:
        return scores.index(top)
    return tuple([k for k, score in enumerate(scores) if score == top])


def argmax_values(best: int | tuple[int, ...], n_arms: int) -> list[float]:
    """:func:`argmax_probabilities` given its best arms (:func:`best_arms`), as floats."""
    values = [0.0] * n_arms
    if isinstance(best, int):
        values[best] = 1.0
    else:
        share = 1.0 / len(best)  # the floats of best / ties
        for arm in best:
            values[arm] = share
    return values


def argmax_probabilities(scores: FloatArray, mask: BoolArray | None) -> FloatArray:
    """Probability 1 on the highest-scoring eligible arm, split evenly between exact ties."""
    if mask is not None:
        scores = np.where(mask, scores, -np.inf)
    k = scores.argmax()
    best = scores == scores[k]
    ties = np.count_nonzero(best)
    if ties > 1:
        split: FloatArray = best / ties
        return split
    p = np.zeros(len(scores))
    p[k] = 1.0
    return p


def batch_argmax_probabilities(scores: FloatArray, mask: BoolArray | None) -> FloatArray:
    """:func:`argmax_probabilities` of every row of ``scores`` ``(n, K)`` at once."""
    if mask is not None:
        scores = np.where(mask, scores, -np.inf)
    best = scores == scores.max(axis=1, keepdims=True)
    split: FloatArray = best / np.count_nonzero(best, axis=1, keepdims=True)
    return split


def sample_index(p: FloatArray, rng: UniformSource) -> int:
    """An index drawn from ``p`` with ``rng`` (inverse CDF; no draw when ``p`` is one-hot)."""
    arm = int(p.argmax())
    if p[arm] == 1.0:
        return arm
    cdf = np.cumsum(p)
    arm = int(np.searchsorted(cdf, rng.random() * cdf[-1], side="right"))
    if arm >= len(p):  # rounding put u*total at the very top: take the last possible arm
        arm = int(np.flatnonzero(p > 0)[-1])
    return arm


def sample_indices(p: FloatArray, u: FloatArray) -> NDArray[np.int64]:
    """:func:`sample_index` of each row of ``p`` ``(n, K)``, row ``i`` with the uniform ``u[i]``."""
    cdf = np.cumsum(p, axis=1)
    arms = np.count_nonzero(cdf <= (u * cdf[:, -1])[:, None], axis=1)
    over = np.flatnonzero(arms >= p.shape[1])  # rounding put u*total at the very top
    if over.size:
        arms[over] = p.shape[1] - 1 - np.argmax(p[over, ::-1] > 0, axis=1)
    indices: NDArray[np.int64] = arms.astype(np.int64)
    return indices


def as_finite_vector(values: ArrayLike, name: str) -> FloatArray:
    """``values`` as a float64 array, rejecting NaN and infinities with a clear message."""
    array = np.asarray(values, dtype=np.float64)
    if not np.isfinite(array).all():
        raise ValueError(f"{name} must contain only finite numbers")
    return array
