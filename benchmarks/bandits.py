"""Library speed: every bandit's select+update against a lean NumPy loop and River, in one run.

docs/design.md's bar: every bandit's select+update within 1.5x of a lean bare NumPy loop of the same
algorithm (the leanest a peer would write) and faster than River's counterpart in the same run;
LinUCB (K=10, d=20) at least 10x faster than River's ``LinUCBDisjoint``.

Each lean loop keeps only what its algorithm needs (LinUCB: ``A^-1``, ``theta``, no ``A`` beside
them and no ``b``; the context-free bandits: counts and sums), allocates nothing it does not
use, and sets no error state per round, but makes the same decisions as sdm on the same seed:
the same scores, exact ties split at random with one uniform from the same generator, drawn
only when there is a tie (or, for epsilon-greedy and Thompson sampling, a distribution to draw
from: one uniform through the inverse CDF, as sdm logs a propensity for it). The benchmark
checks that: each row says whether sdm's arms equal the lean loops', round by round.

For ten arms, a loop on Python floats and lists is leaner than NumPy's calls (each costs about a
microsecond, on ten numbers), so the context-free bandits also have a lean loop on floats; the
``sdm/leanest`` column divides by the faster of the two. LinUCB (matrices of 20 x 20) and
Thompson sampling (1,000 joint posterior draws of ten arms a decision) are NumPy's work.

River's counterparts: ``UCB`` (its ``delta`` set to sqrt(2) gives sdm's bonus
``sqrt(4 log t / n)``), ``EpsilonGreedy`` (``burn_in=1``: each arm once first, as sdm does),
``ThompsonSampling`` with ``proba.Beta`` priors, ``LinUCBDisjoint`` (contexts as dicts, built
before timing), and for ETC, which River does not have, ``EpsilonGreedy(epsilon=0,
burn_in=m)``: m pulls of each arm, then greedy on the means, sdm's rule. River's decisions come
from its own generator, so only its time is compared.

sdm's Thompson sampling states the probability of each arm (its propensity) from ``n_draws``
posterior draws per decision (1,000 by default, estimated anew after each reward); River's and
the textbook's draw one sample per arm and cannot state a propensity. The lean loop does sdm's
work; the River row shows the price of the propensity.

Times are the best of ``--repeats`` runs of the whole loop (``timeit``), the variants of a case
interleaved so that load on the shared machine hits them alike; only the ratios are meaningful.

    .venv/bin/python benchmarks/bandits.py [--rounds 5000] [--repeats 5] [--cases ucb,linucb]

Columns: µs per round of the lean loop on NumPy and on Python floats, of sdm, sdm's time over the
leanest loop's, whether all made the same decisions, River's µs and River's time over sdm's.
"""

from __future__ import annotations

import argparse
import bisect
import itertools
import math
import time
import timeit
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np
from river import bandit as river_bandit
from river import proba as river_proba

from sdm_core.bandits import UCB, EpsilonGreedy, ExploreThenCommit, LinUCB, ThompsonSampling
from sdm_core.bandits.etc import default_m
from sdm_core.bandits.linucb import alpha_for

K, D = 10, 20
EPSILON = 0.1
N_DRAWS = 1000  # ThompsonSampling's default
SEED = 0

Arms = list[int]


@dataclass
class Data:
    """One run's inputs: Bernoulli rewards of every arm each round, and LinUCB's contexts."""

    bernoulli: np.ndarray  # (T, K) in {0, 1}
    contexts: np.ndarray  # (T, D)
    linear: np.ndarray  # (T, K): x_t . theta_k + noise
    context_dicts: list[dict[int, float]]  # the contexts as River takes them

    @classmethod
    def make(cls, rounds: int) -> Data:
        rng = np.random.default_rng(SEED)
        bernoulli = (rng.random((rounds, K)) < np.linspace(0.2, 0.6, K)).astype(np.float64)
        contexts = rng.normal(size=(rounds, D)) / math.sqrt(D)
        theta = rng.normal(size=(K, D))
        linear = contexts @ theta.T + 0.1 * rng.normal(size=(rounds, K))
        dicts = [dict(enumerate(x.tolist())) for x in contexts]
        return cls(bernoulli, contexts, linear, dicts)


# -- lean loops: the same decisions, nothing else --------------------------------------------


def etc_lean(rewards: np.ndarray, m: int) -> Arms:
    """Algorithm 1: the least-played arm for mK rounds, then the best empirical mean (sdm keeps
    taking the best current mean after mK, and so does this loop)."""
    rng = np.random.default_rng(SEED)
    n = np.zeros(K)
    s = np.zeros(K)
    explore = m * K
    arms = []
    for t, r in enumerate(rewards):
        if t < explore:
            best = n == n.min()
            k = int(best.argmax())
        else:
            mu = s / n
            k = int(mu.argmax())
            best = mu == mu[k]
        ties = np.count_nonzero(best)
        if ties > 1:
            k = int(np.flatnonzero(best)[int(rng.random() * ties)])
        n[k] += 1.0
        s[k] += r[k]
        arms.append(k)
    return arms


def ucb_lean(rewards: np.ndarray) -> Arms:
    """Algorithm 2 with delta = 1/t^2: each arm once first, then argmax mu + sqrt(4 log t / n)."""
    rng = np.random.default_rng(SEED)
    n = np.zeros(K)
    s = np.zeros(K)
    arms = []
    for t, r in enumerate(rewards, start=1):
        if t <= K:  # unplayed arms have an infinite bound
            best = n == 0.0
            k = int(best.argmax())
        else:
            bounds = s / n + np.sqrt(4.0 * math.log(t) / n)
            k = int(bounds.argmax())
            best = bounds == bounds[k]
        ties = np.count_nonzero(best)
        if ties > 1:
            k = int(np.flatnonzero(best)[int(rng.random() * ties)])
        n[k] += 1.0
        s[k] += r[k]
        arms.append(k)
    return arms


def epsilon_greedy_lean(rewards: np.ndarray) -> Arms:
    """Greedy on the means (unplayed arms first) with probability 1 - eps, else uniform: one
    uniform through the inverse CDF of that distribution."""
    rng = np.random.default_rng(SEED)
    n = np.zeros(K)
    s = np.zeros(K)
    unplayed = K
    spread = EPSILON / K
    arms = []
    for r in rewards:
        if unplayed:
            best = n == 0.0
        else:
            mu = s / n
            best = mu == mu.max()
        p = best * ((1.0 - EPSILON) / np.count_nonzero(best)) + spread
        cdf = np.cumsum(p)
        k = int(np.searchsorted(cdf, rng.random() * cdf[-1], side="right"))
        if n[k] == 0.0:
            unplayed -= 1
        n[k] += 1.0
        s[k] += r[k]
        arms.append(k)
    return arms


def thompson_lean(rewards: np.ndarray) -> Arms:
    """Beta-Bernoulli Thompson sampling with stated propensities: P(k is best) from N_DRAWS
    posterior draws seeded by the round, then one uniform through its inverse CDF."""
    rng = np.random.default_rng(SEED)
    n = np.zeros(K)
    s = np.zeros(K)
    arms = []
    for t, r in enumerate(rewards):
        draws = np.random.default_rng([SEED, t]).beta(1.0 + s, 1.0 + n - s, size=(N_DRAWS, K))
        p = np.bincount(draws.argmax(axis=1), minlength=K) / N_DRAWS
        k = int(p.argmax())
        if p[k] != 1.0:
            cdf = np.cumsum(p)
            k = int(np.searchsorted(cdf, rng.random() * cdf[-1], side="right"))
        n[k] += 1.0
        s[k] += r[k]
        arms.append(k)
    return arms


def linucb_lean(contexts: np.ndarray, rewards: np.ndarray) -> Arms:
    """Algorithm 3 keeping A^-1 (Sherman-Morrison) and theta (the recursive least-squares step
    theta += A'^-1 x (r - theta.x)), no A and no b."""
    rng = np.random.default_rng(SEED)
    alpha = alpha_for(0.05)
    A_inv = np.tile(np.eye(D), (K, 1, 1))
    theta = np.zeros((K, D))
    arms = []
    for x, r in zip(contexts, rewards, strict=True):
        A_inv_x = A_inv @ x
        # One dot product per arm, not the product A_inv_x @ x: BLAS computes that product's
        # last rows another way, so arms in the same state would differ in the last bit and no
        # longer tie.
        bounds = theta @ x + alpha * np.sqrt((A_inv_x[:, None] @ x)[:, 0])
        k = int(bounds.argmax())
        best = bounds == bounds[k]
        ties = np.count_nonzero(best)
        if ties > 1:
            k = int(np.flatnonzero(best)[int(rng.random() * ties)])
        v = A_inv_x[k]
        w = v / (1.0 + x @ v)  # (A + x x^T)^-1 x
        A_inv[k] -= v[:, None] * w
        theta[k] += (r[k] - theta[k] @ x) * w
        arms.append(k)
    return arms


# -- lean loops on Python floats: for a few arms, leaner than NumPy's calls ----------------------


def draw_tied(best: list[int], rng: np.random.Generator) -> int:
    """The arm of ``best``, or one of the tied arms with one uniform, as sdm draws them."""
    return best[0] if len(best) == 1 else best[int(rng.random() * len(best))]


def etc_python(rewards: list[list[float]], m: int) -> Arms:
    """:func:`etc_lean` on lists of floats."""
    rng = np.random.default_rng(SEED)
    n, s = [0.0] * K, [0.0] * K
    explore = m * K
    arms = []
    for t, r in enumerate(rewards):
        if t < explore:
            fewest = min(n)
            best = [k for k in range(K) if n[k] == fewest]
        else:
            mu = [s_k / n_k for s_k, n_k in zip(s, n, strict=True)]
            top = max(mu)
            best = [k for k in range(K) if mu[k] == top]
        k = draw_tied(best, rng)
        n[k] += 1.0
        s[k] += r[k]
        arms.append(k)
    return arms


def ucb_python(rewards: list[list[float]]) -> Arms:
    """:func:`ucb_lean` on lists of floats."""
    rng = np.random.default_rng(SEED)
    n, s = [0.0] * K, [0.0] * K
    arms = []
    for t, r in enumerate(rewards, start=1):
        if t <= K:
            best = [k for k in range(K) if n[k] == 0.0]
        else:
            c = 4.0 * math.log(t)
            bounds = [s_k / n_k + math.sqrt(c / n_k) for s_k, n_k in zip(s, n, strict=True)]
            top = max(bounds)
            best = [k for k in range(K) if bounds[k] == top]
        k = draw_tied(best, rng)
        n[k] += 1.0
        s[k] += r[k]
        arms.append(k)
    return arms


def epsilon_greedy_python(rewards: list[list[float]]) -> Arms:
    """:func:`epsilon_greedy_lean` on lists of floats: the distribution's running sums and one
    uniform through them (bisect)."""
    rng = np.random.default_rng(SEED)
    n, s = [0.0] * K, [0.0] * K
    spread = EPSILON * (1.0 / K)
    arms = []
    for r in rewards:
        if 0.0 in n:
            best = [k for k in range(K) if n[k] == 0.0]
        else:
            mu = [s_k / n_k for s_k, n_k in zip(s, n, strict=True)]
            top = max(mu)
            best = [k for k in range(K) if mu[k] == top]
        p = [spread] * K
        for k in best:
            p[k] = (1.0 - EPSILON) * (1.0 / len(best)) + spread
        cdf = list(itertools.accumulate(p))
        k = bisect.bisect_right(cdf, rng.random() * cdf[-1])
        n[k] += 1.0
        s[k] += r[k]
        arms.append(k)
    return arms


# -- sdm ---------------------------------------------------------------------------------------


def sdm_loop(policy: Any, contexts: np.ndarray | None, rewards: np.ndarray) -> Arms:
    rng = np.random.default_rng(SEED)
    arms = []
    if contexts is None:
        for r in rewards:
            k = policy.select(None, rng).arm
            policy.update(None, k, r[k])
            arms.append(k)
    else:
        for x, r in zip(contexts, rewards, strict=True):
            k = policy.select(x, rng).arm
            policy.update(x, k, r[k])
            arms.append(k)
    return arms


# -- River -------------------------------------------------------------------------------------


def river_loop(policy: Any, rewards: np.ndarray) -> Arms:
    arm_ids = list(range(K))
    arms = []
    for r in rewards:
        k = policy.pull(arm_ids)
        policy.update(k, r[k])
        arms.append(k)
    return arms


def river_contextual_loop(policy: Any, contexts: list[dict[int, float]], rewards: Any) -> Arms:
    arm_ids = list(range(K))
    arms = []
    for x, r in zip(contexts, rewards, strict=True):
        k = policy.pull(arm_ids, context=x)
        policy.update(k, x, r[k])
        arms.append(k)
    return arms


# -- the run -----------------------------------------------------------------------------------


@dataclass
class Case:
    name: str
    lean: Callable[[], Arms]
    sdm: Callable[[], Arms]
    river: Callable[[], Arms]
    river_name: str
    python: Callable[[], Arms] | None = None  # the lean loop on Python floats, where it is leaner


def cases(data: Data) -> dict[str, Case]:
    rounds = len(data.bernoulli)
    m = default_m(rounds, K)
    bern, linear = data.bernoulli, data.linear
    bern_lists, linear_lists = bern.tolist(), linear.tolist()  # River takes Python numbers
    return {
        "etc": Case(
            f"ETC K={K} m={m}",
            lambda: etc_lean(bern, m),
            lambda: sdm_loop(ExploreThenCommit(n_arms=K, m=m), None, bern),
            lambda: river_loop(
                river_bandit.EpsilonGreedy(epsilon=0.0, burn_in=m, seed=SEED), bern_lists
            ),
            f"EpsilonGreedy(0, burn_in={m})",
            lambda: etc_python(bern_lists, m),
        ),
        "ucb": Case(
            f"UCB K={K}",
            lambda: ucb_lean(bern),
            lambda: sdm_loop(UCB(n_arms=K), None, bern),
            lambda: river_loop(river_bandit.UCB(delta=math.sqrt(2.0), seed=SEED), bern_lists),
            "UCB",
            lambda: ucb_python(bern_lists),
        ),
        "epsilon_greedy": Case(
            f"eps-greedy K={K} eps={EPSILON}",
            lambda: epsilon_greedy_lean(bern),
            lambda: sdm_loop(EpsilonGreedy(n_arms=K, epsilon=EPSILON), None, bern),
            lambda: river_loop(
                river_bandit.EpsilonGreedy(epsilon=EPSILON, burn_in=1, seed=SEED), bern_lists
            ),
            "EpsilonGreedy",
            lambda: epsilon_greedy_python(bern_lists),
        ),
        "thompson": Case(
            f"Thompson K={K} draws={N_DRAWS}",
            lambda: thompson_lean(bern),
            lambda: sdm_loop(ThompsonSampling(n_arms=K, n_draws=N_DRAWS), None, bern),
            lambda: river_loop(
                river_bandit.ThompsonSampling(reward_obj=river_proba.Beta(), seed=SEED),
                bern_lists,
            ),
            "ThompsonSampling",
        ),
        "linucb": Case(
            f"LinUCB K={K} d={D}",
            lambda: linucb_lean(data.contexts, linear),
            lambda: sdm_loop(LinUCB(n_arms=K, context_dim=D), data.contexts, linear),
            lambda: river_contextual_loop(
                river_bandit.LinUCBDisjoint(seed=SEED), data.context_dicts, linear_lists
            ),
            "LinUCBDisjoint",
        ),
    }


def best_times(runs: dict[str, Callable[[], Arms]], repeats: int) -> dict[str, float]:
    """The fastest of ``repeats`` runs of each, in seconds, the runs interleaved."""
    best = dict.fromkeys(runs, math.inf)
    for _ in range(repeats):
        for name, run in runs.items():
            elapsed = timeit.repeat(run, timer=time.process_time, number=1, repeat=1)
            best[name] = min(best[name], *elapsed)
    return best


def main() -> None:
    parser = argparse.ArgumentParser(description=(__doc__ or "").splitlines()[0])
    parser.add_argument("--rounds", type=int, default=5000)
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--cases", default="etc,ucb,epsilon_greedy,thompson,linucb")
    parser.add_argument("--no-river", action="store_true", help="time sdm and the lean loop only")
    args = parser.parse_args()
    data = Data.make(args.rounds)
    every = cases(data)
    print(
        f"{'case':<28}{'NumPy lean':>11}{'Python lean':>12}{'sdm':>7}{'sdm/leanest':>12}"
        f"{'same arms':>11}{'River':>8}{'River/sdm':>11}  River's"
    )
    for key in args.cases.split(","):
        case = every[key]
        runs = {"lean": case.lean, "sdm": case.sdm}
        if case.python is not None:
            runs["python"] = case.python
        if not args.no_river:
            runs["river"] = case.river
        arms = case.sdm()
        same = all(arms == runs[name]() for name in ("lean", "python") if name in runs)
        per_round = {
            name: t / args.rounds * 1e6 for name, t in best_times(runs, args.repeats).items()
        }
        lean, sdm = per_round["lean"], per_round["sdm"]
        python = per_round.get("python", math.nan)
        river = per_round.get("river", math.nan)
        leanest = min(lean, python) if case.python is not None else lean
        print(
            f"{case.name:<28}{lean:>11.1f}{python:>12.1f}{sdm:>7.1f}{sdm / leanest:>12.2f}"
            f"{'yes' if same else 'NO':>11}{river:>8.1f}{river / sdm:>11.1f}  {case.river_name}"
        )


if __name__ == "__main__":
    main()
