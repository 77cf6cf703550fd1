"""Library speed: LinUCB and UCB select+update against bare NumPy loops, measured in one run.

docs/design.md's bar: LinUCB (K=10, d=20) and UCB each within 1.5x of a bare NumPy reference loop
that computes the same decisions with no API around it. Prints the time per round of each and
the ratio; the machine is noisy, so only the ratio is meaningful.

    .venv/bin/python benchmarks/bandits.py [--rounds 20000] [--repeats 5]
"""

from __future__ import annotations

import argparse
import math
import timeit
from collections.abc import Callable

import numpy as np

from sdm_core.bandits import UCB, LinUCB
from sdm_core.bandits.linucb import alpha_for

K, D = 10, 20


def linucb_reference(contexts: np.ndarray, rewards: np.ndarray) -> list[int]:
    """Algorithm 3 as a bare loop: score all arms, argmax, lines 12-13, A^-1 by Sherman-Morrison."""
    alpha = alpha_for(0.05)
    A = np.tile(np.eye(D), (K, 1, 1))
    A_inv = np.tile(np.eye(D), (K, 1, 1))
    b = np.zeros((K, D))
    theta = np.zeros((K, D))
    arms = []
    for x, r in zip(contexts, rewards, strict=True):
        A_inv_x = A_inv @ x
        k = int(np.argmax(theta @ x + alpha * np.sqrt((A_inv_x * x).sum(axis=1))))
        v = A_inv_x[k]
        A[k] += np.outer(x, x)
        b[k] += r[k] * x
        A_inv[k] -= np.outer(v, v) / (1.0 + x @ v)
        theta[k] = A_inv[k] @ b[k]
        arms.append(k)
    return arms


def linucb_library(contexts: np.ndarray, rewards: np.ndarray) -> list[int]:
    policy = LinUCB(n_arms=K, context_dim=D)
    rng = np.random.default_rng(0)
    arms = []
    for x, r in zip(contexts, rewards, strict=True):
        k = policy.select(x, rng).arm
        policy.update(x, k, float(r[k]))
        arms.append(k)
    return arms


def ucb_reference(rewards: np.ndarray) -> list[int]:
    """Algorithm 2 with delta = 1/t^2 as a bare loop over counts and sums."""
    n = np.zeros(K)
    s = np.zeros(K)
    arms = []
    for t, r in enumerate(rewards, start=1):
        with np.errstate(divide="ignore", invalid="ignore"):
            bounds = np.where(n > 0, s / n + np.sqrt(4.0 * math.log(t) / n), np.inf)
        k = int(np.argmax(bounds))
        n[k] += 1.0
        s[k] += r[k]
        arms.append(k)
    return arms


def ucb_library(rewards: np.ndarray) -> list[int]:
    policy = UCB(n_arms=K)
    rng = np.random.default_rng(0)
    arms = []
    for r in rewards:
        k = policy.select(None, rng).arm
        policy.update(None, k, float(r[k]))
        arms.append(k)
    return arms


def best_time(run: Callable[[], list[int]], repeats: int) -> float:
    """The fastest of ``repeats`` runs, in seconds."""
    return min(timeit.repeat(run, number=1, repeat=repeats))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rounds", type=int, default=20_000)
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()
    rng = np.random.default_rng(0)
    contexts = rng.normal(size=(args.rounds, D)) / math.sqrt(D)
    rewards = rng.random((args.rounds, K))
    bernoulli = (rng.random((args.rounds, K)) < np.linspace(0.2, 0.6, K)).astype(float)

    print(f"{'case':<22}{'reference µs/round':>20}{'sdm µs/round':>16}{'ratio':>8}")
    cases = {
        f"LinUCB K={K} d={D}": (
            lambda: linucb_reference(contexts, rewards),
            lambda: linucb_library(contexts, rewards),
        ),
        f"UCB K={K}": (lambda: ucb_reference(bernoulli), lambda: ucb_library(bernoulli)),
    }
    for name, (reference, library) in cases.items():
        # Ties are broken at random by the library and by the first index in the reference, so
        # only the amount of work, not the exact path, is compared.
        ref = best_time(reference, args.repeats) / args.rounds * 1e6
        lib = best_time(library, args.repeats) / args.rounds * 1e6
        print(f"{name:<22}{ref:>20.1f}{lib:>16.1f}{lib / ref:>8.2f}")


if __name__ == "__main__":
    main()
