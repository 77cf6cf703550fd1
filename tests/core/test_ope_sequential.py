"""Sequential off-policy estimators (PDIS, WPDIS, per-decision DR): by hand on a toy log, against
the exact value of the landing-page MDP over many simulated logs, and on awkward logs."""

from __future__ import annotations

import functools
import io
import json
import tracemalloc
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np
import pytest

from sdm_core.dp import FloatArray, IntArray, one_hot, policy_evaluation, value_iteration
from sdm_core.envs.landing_mdp import (
    ACTION_NAMES,
    CATEGORIES,
    HORIZON,
    SEGMENTS,
    LandingPageMDP,
    visitor_response,
)
from sdm_core.ope.estimate import Estimate
from sdm_core.ope.logs import DONE, LogFormatError, LoggedEvents, read_jsonl
from sdm_core.ope.sequential import SEQUENTIAL_ESTIMATORS, _session_hash, estimate_sessions

Row = tuple[str, int, int, int, float, float, int]  # session, step, state, arm, p, reward, next


def events(
    rows: list[Row], n_arms: int = 2, probabilities: FloatArray | None = None
) -> LoggedEvents:
    """A chunk of session steps in the format of :mod:`sdm_core.ope.logs`."""
    session, step, state, arm, propensity, reward, next_state = zip(*rows, strict=True)
    n = len(rows)
    return LoggedEvents(
        arm_names=tuple("xyzw"[:n_arms]),
        event_ids=np.arange(n).astype(np.str_),
        timestamps=np.full(n, np.nan),
        arms=np.array(arm, dtype=np.int64),
        propensities=np.array(propensity, dtype=np.float64),
        rewards=np.array(reward, dtype=np.float64),
        eligible=np.ones((n, n_arms), dtype=bool),
        probabilities=probabilities,
        session_ids=np.array(session, dtype=np.str_),
        steps=np.array(step, dtype=np.int64),
        states=np.array(state, dtype=np.int64),
        next_states=np.array(next_state, dtype=np.int64),
    )


def estimate(chunks: list[LoggedEvents], target: FloatArray, **options: Any) -> dict[str, Estimate]:
    return estimate_sessions(lambda: iter(chunks), target, **{"n_states": len(target), **options})


# -- By hand -------------------------------------------------------------------------------------

TOY_TARGET = np.array([[0.8, 0.2], [0.5, 0.5]])


def toy_log() -> list[Row]:
    """Four sessions of a two-state problem, A and B in fold 0 of 2 and C and D in fold 1 (the
    DR hand computation must know which model evaluates which session). Importance ratios:
    ``pi_e/p`` is 1.6 for arm 0 and 0.4 for arm 1 in state 0 (0.25 for D, logged at 0.8), and
    1 in state 1."""
    candidates = [f"s{i}" for i in range(100)]
    A, B = _in_fold(candidates, 0)
    C, D = _in_fold(candidates, 1)
    return [
        (A, 0, 0, 0, 0.5, 0.0, 1),
        (A, 1, 1, 0, 0.5, 3.0, DONE),
        (B, 0, 0, 1, 0.5, 1.0, DONE),
        (C, 0, 0, 0, 0.5, 1.0, 1),
        (C, 1, 1, 1, 0.5, 2.0, DONE),
        (D, 0, 0, 1, 0.8, 0.0, DONE),
    ]


def _in_fold(ids: list[str], fold: int) -> tuple[str, str]:
    first, second = [s for s in ids if _session_hash(s) % 2 == fold][:2]
    return first, second


def normal_ci(contributions: list[float], value: float) -> tuple[float, float]:
    half = 1.959963984540054 * np.std(contributions, ddof=1) / np.sqrt(len(contributions))
    return value - half, value + half


def test_toy_log_by_hand() -> None:
    result = estimate([events(toy_log())], TOY_TARGET, bootstrap=0)
    # PDIS: A 1.6 * 3, B 0.4 * 1, C 1.6 * 1 + 1.6 * 2, D 0.
    pdis = [4.8, 0.4, 4.8, 0.0]
    assert result["pdis"].value == pytest.approx(2.5)
    assert result["pdis"].normal_ci == pytest.approx(normal_ci(pdis, 2.5))
    # WPDIS: B and D ended at step 0 and carry their weights 0.4 and 0.25 into step 1, so both
    # steps divide by 1.6 + 0.4 + 1.6 + 0.25 = 3.85: (0.4 + 1.6 + 1.6 * 3 + 1.6 * 2) / 3.85.
    assert result["wpdis"].value == pytest.approx(10 / 3.85)
    W, B = np.array([2.0, 8.0]) / 3.85, 3.85 / 4  # weighted mean reward by step, mean weight
    psi = [
        (1.6 * (0 - W[0]) + 1.6 * (3 - W[1])) / B,
        (0.4 * (1 - W[0]) + 0.4 * (0 - W[1])) / B,
        (1.6 * (1 - W[0]) + 1.6 * (2 - W[1])) / B,
        (0.25 * (0 - W[0]) + 0.25 * (0 - W[1])) / B,
    ]
    assert result["wpdis"].normal_ci == pytest.approx(normal_ci(psi, 10 / 3.85))
    # PDDR. The model from C, D (evaluating A, B): q(0,x) = 1 + v(1), q(0,y) = 0, q(1,x) = 0
    # (never seen), q(1,y) = 2, so v(1) = 1, q(0,x) = 2, v(0) = 1.6. From A, B (evaluating C, D):
    # q(1,x) = 3, q(1,y) = 0, v(1) = 1.5, q(0,x) = 1.5, q(0,y) = 1, v(0) = 1.4.
    # Terms rho_t r_t - rho_t q(s_t, a_t) + rho_{t-1} v(s_t):
    pddr = [
        (0 - 1.6 * 2 + 1.6) + (1.6 * 3 - 0 + 1.6 * 1),  # A
        0.4 * 1 - 0 + 1.6,  # B
        (1.6 - 1.6 * 1.5 + 1.4) + (1.6 * 2 - 0 + 1.6 * 1.5),  # C
        0 - 0.25 * 1 + 1.4,  # D
    ]
    assert result["pddr"].value == pytest.approx(14.15 / 4)
    assert result["pddr"].normal_ci == pytest.approx(normal_ci(pddr, 14.15 / 4))
    final = np.array([1.6, 0.4, 1.6, 0.25])
    for name in SEQUENTIAL_ESTIMATORS:
        got = result[name]
        assert got.n == 4 and got.bootstrap_ci is None
        assert got.effective_sample_size == pytest.approx(final.sum() ** 2 / (final**2).sum())
        assert got.diagnostics["steps"] == 6 and got.diagnostics["sessions_skipped"] == 0
        assert got.diagnostics["min_propensity"] == 0.5 and got.diagnostics["max_weight"] == 1.6
        assert got.diagnostics["mean_final_weight"] == pytest.approx(final.mean())
        assert any("effective sample size is only 2.8 of 4 sessions" in w for w in got.warnings)


def test_discount_applies_by_step() -> None:
    result = estimate([events(toy_log())], TOY_TARGET, estimators=["pdis"], gamma=0.5, bootstrap=0)
    assert result["pdis"].value == pytest.approx((0.5 * 4.8 + 0.4 + 1.6 + 0.5 * 3.2) / 4)


def test_on_policy_weights_are_one_and_pdis_is_the_mean_return() -> None:
    rng = np.random.default_rng(1)
    rewards = rng.random((300, 2))
    rows = [
        row
        for i, (r0, r1) in enumerate(rewards)
        for row in ((f"v{i}", 0, 0, i % 2, 0.5, r0, 1), (f"v{i}", 1, 1, 0, 0.5, r1, DONE))
    ]
    result = estimate([events(rows)], np.full((2, 2), 0.5), bootstrap=50)
    mean_return = rewards.sum(1).mean()
    for name in ("pdis", "wpdis"):
        assert result[name].value == pytest.approx(mean_return)
    assert result["pdis"].effective_sample_size == pytest.approx(300)
    assert result["pdis"].warnings == ()
    low, high = result["pdis"].bootstrap_ci or (np.nan, np.nan)
    assert low < mean_return < high


# -- Logs of awkward shape -----------------------------------------------------------------------


def env_records(behaviour: FloatArray, n_sessions: int, seed: int) -> list[dict[str, Any]]:
    """Sessions of the gymnasium :class:`LandingPageMDP` under ``behaviour``, as the JSON-lines
    records the service exports (propensities and the whole logging distribution logged)."""
    env, rng = LandingPageMDP(), np.random.default_rng(seed)
    env.reset(seed=seed)
    records: list[dict[str, Any]] = []
    for i in range(n_sessions):
        state, _ = env.reset()
        for step in range(HORIZON):
            arm = int(rng.choice(len(ACTION_NAMES), p=behaviour[state]))
            next_state, reward, terminated, truncated, _ = env.step(arm)
            end = {"done": True} if terminated or truncated else {"next_state": next_state}
            records.append(
                {
                    "event_id": f"e{len(records)}",
                    "session_id": f"visitor-{i}",
                    "step": step,
                    "state": state,
                    "arm": ACTION_NAMES[arm],
                    "propensity": float(behaviour[state, arm]),
                    "probabilities": dict(
                        zip(ACTION_NAMES, behaviour[state].tolist(), strict=True)
                    ),
                    "reward": reward,
                    "reward_status": "accepted",
                    **end,
                }
            )
            if terminated or truncated:
                break
            state = next_state
    return records


def jsonl(records: list[dict[str, Any]]) -> str:
    return "\n".join(json.dumps(record) for record in records)


def test_interleaved_chunks_give_the_same_estimates_as_one_chunk() -> None:
    lab = landing()
    records = env_records(lab.behaviours["myopic, epsilon 0.5"], 300, seed=3)
    shuffled = [records[i] for i in np.random.default_rng(0).permutation(len(records))]
    target = lab.targets["optimal, epsilon 0.1"]

    def run(text: str, chunk_size: int) -> dict[str, Estimate]:
        chunks = lambda: read_jsonl(io.StringIO(text), chunk_size=chunk_size)  # noqa: E731
        return estimate_sessions(chunks, target, n_states=len(target), bootstrap=100, seed=5)

    whole, pieces = run(jsonl(records), 100_000), run(jsonl(shuffled), 7)
    for name in SEQUENTIAL_ESTIMATORS:
        a, b = whole[name], pieces[name]
        assert b.value == pytest.approx(a.value, rel=0, abs=1e-9)
        assert b.normal_ci == pytest.approx(a.normal_ci, rel=0, abs=1e-9)
        assert b.bootstrap_ci == pytest.approx(a.bootstrap_ci, rel=0, abs=1e-9)
        assert b.effective_sample_size == pytest.approx(a.effective_sample_size, abs=1e-9)
        assert b.diagnostics == pytest.approx(a.diagnostics, abs=1e-9)
        assert a.n == 300 and a.diagnostics["steps"] == len(records)


def test_the_bootstrap_depends_on_the_seed_only() -> None:
    lab = landing()  # enough sessions that the percentiles are not the few extreme values
    text = jsonl(env_records(lab.behaviours["uniform"], 100, seed=1))
    target = lab.targets["optimal, epsilon 0.1"]

    def pdis(seed: int) -> Estimate:
        chunks = lambda: read_jsonl(io.StringIO(text))  # noqa: E731
        return estimate_sessions(chunks, target, ["pdis"], n_states=len(target), seed=seed)["pdis"]

    one, again, other = pdis(1), pdis(1), pdis(2)
    assert one.bootstrap_ci == again.bootstrap_ci != other.bootstrap_ci


def test_incomplete_sessions_are_left_out_with_a_warning() -> None:
    cut = [
        ("unfinished", 0, 0, 0, 0.5, 5.0, 1),  # the log ends before this session does
        ("unfinished", 1, 1, 0, 0.5, 5.0, 0),
        ("late", 1, 1, 1, 0.5, 7.0, DONE),  # the log starts after this session's step 0
        ("gap", 0, 0, 0, 0.5, 1.0, 1),  # step 1 is missing
        ("gap", 2, 1, 0, 0.5, 1.0, DONE),
    ]
    clean = estimate([events(toy_log())], TOY_TARGET, bootstrap=20)
    result = estimate([events(cut[:3] + toy_log() + cut[3:])], TOY_TARGET, bootstrap=20)
    for name in SEQUENTIAL_ESTIMATORS:
        assert result[name].value == pytest.approx(clean[name].value)
        assert result[name].bootstrap_ci == clean[name].bootstrap_ci
        d = result[name].diagnostics
        assert (d["sessions"], d["sessions_skipped"]) == (4, 3)
        assert (d["sessions_unfinished"], d["sessions_without_start"]) == (2, 1)
        assert any("3 sessions left out" in w for w in result[name].warnings)


def test_support_deficiency_is_warned() -> None:
    # The logging policy never shows arm y (probability 0); the target shows it half the time.
    rows: list[Row] = [(f"v{i}", 0, 0, 0, 1.0, float(i % 2), DONE) for i in range(40)]
    logged = np.tile([1.0, 0.0], (40, 1))
    result = estimate([events(rows, probabilities=logged)], np.array([[0.5, 0.5]]), bootstrap=0)
    assert result["pdis"].value == pytest.approx(0.25)  # half the truth when y pays as x does
    assert result["pdis"].diagnostics["unsupported_steps"] == 40
    assert any("could not take at 40 of 40 steps" in w for w in result["pdis"].warnings)
    without = estimate([events(rows)], np.array([[0.5, 0.5]]), bootstrap=0)["pdis"]
    assert "unsupported_steps" not in without.diagnostics  # nothing to check against


def test_progress_counts_every_event_of_both_passes() -> None:
    seen: list[int] = []
    chunks = [events(toy_log()[:3]), events(toy_log()[3:])]
    estimate(chunks, TOY_TARGET, bootstrap=0, progress=seen.append)
    assert seen == [3, 3, 3, 3]


def test_memory_is_bounded_by_the_open_sessions_not_the_log() -> None:
    """20,000 two-step sessions streamed 100 at a time: the estimate holds a chunk or two."""
    log_bytes = 0

    def source() -> Iterator[LoggedEvents]:
        nonlocal log_bytes
        for start in range(0, 20_000, 100):
            rows: list[Row] = []
            for i in range(start, start + 100):
                rows += [(f"v{i}", 0, 0, i % 2, 0.5, 1.0, 1), (f"v{i}", 1, 1, 0, 0.5, 2.0, DONE)]
            chunk = events(rows)
            log_bytes += sum(v.nbytes for v in vars(chunk).values() if isinstance(v, np.ndarray))
            yield chunk

    tracemalloc.start()
    result = estimate_sessions(source, TOY_TARGET, n_states=2, bootstrap=20)
    peak = tracemalloc.get_traced_memory()[1]
    tracemalloc.stop()
    assert result["pdis"].n == 20_000
    assert peak < 0.1 * log_bytes / 2  # log_bytes counts both passes


@pytest.mark.parametrize(
    ("change", "error", "message"),
    [
        ({"target": np.full((3, 2), 0.5)}, ValueError, "target must have shape"),
        ({"target": np.array([[0.8, 0.3], [0.5, 0.5]])}, ValueError, "for state 0 they sum to 1.1"),
        ({"target": np.full((2, 3), 1 / 3)}, ValueError, "target has 3 actions"),
        ({"estimators": ["ips"]}, ValueError, r"unknown estimator\(s\) \['ips'\]"),
        ({"gamma": 1.5}, ValueError, "gamma must be in"),
        ({"folds": 1}, ValueError, "folds must be an integer of at least 2"),
        ({"rows": [("a", 0, 2, 0, 0.5, 1.0, DONE)]}, LogFormatError, "states must be in"),
        ({"rows": [("a", 0, 0, 0, 0.5, 1.0, 5)]}, LogFormatError, "states must be in"),
        (
            {"rows": [("a", 0, 0, 0, 0.5, 1.0, 1), ("a", 1, 0, 0, 0.5, 1.0, DONE)]},
            LogFormatError,
            "step 0 leads to a state other than the next step's",
        ),
        (
            {"rows": [("a", 0, 0, 0, 0.5, 1.0, DONE), ("a", 0, 0, 0, 0.5, 1.0, DONE)]},
            LogFormatError,
            "has step 0 twice",
        ),
        (
            {"rows": [("a", 0, 0, 0, 0.5, 1.0, DONE), ("a", 1, 0, 0, 0.5, 1.0, DONE)]},
            LogFormatError,
            "has steps after step 0, which ended it",
        ),
        ({"rows": [("a", 0, 0, 0, 0.5, 1.0, 1)]}, LogFormatError, "no complete session"),
        ({"rows": [("a", 0, 0, 0, 0.0, 1.0, DONE)]}, LogFormatError, "propensities in"),
    ],
)
def test_bad_input_is_an_error(
    change: dict[str, Any], error: type[Exception], message: str
) -> None:
    target = change.get("target", TOY_TARGET)
    chunk = events(change.get("rows", toy_log()))
    options = {key: value for key, value in change.items() if key not in ("target", "rows")}
    with pytest.raises(error, match=message):
        estimate_sessions(lambda: [chunk], target, n_states=2, **options)


def test_a_log_of_single_decisions_is_not_a_log_of_sessions() -> None:
    chunk = events(toy_log())
    bandit = LoggedEvents(**{**chunk.__dict__, "session_ids": None, "steps": None})
    with pytest.raises(LogFormatError, match="not a log of sessions"):
        estimate_sessions(lambda: [bandit], TOY_TARGET, n_states=2)


# -- Against the exact value of the landing-page MDP ---------------------------------------------


@dataclass(frozen=True)
class Landing:
    """:class:`LandingPageMDP` as arrays, to simulate thousands of sessions at once: from state
    ``s`` after action ``a`` the outcome is a next state ``s'`` with probability ``P[s, a, s']``,
    a purchase (the episode ends, ``profit[s, a]`` paid) or the end without pay."""

    P: FloatArray
    initial: FloatArray
    profit: FloatArray
    outcomes: FloatArray  # cumulative over (s' = 0 .. S-1, buy, end)
    behaviours: dict[str, FloatArray]
    targets: dict[str, FloatArray]
    truth: dict[str, float]


@functools.cache
def landing() -> Landing:
    env = LandingPageMDP()
    model = env.model()
    S, A = model.R.shape
    buy, profit = np.zeros((S, A)), np.zeros((S, A))
    for s in range(S):
        fields = env.decode(s)
        segment = SEGMENTS.index(str(fields["segment"]))
        interest = (
            None if fields["interest"] == "none" else CATEGORIES.index(str(fields["interest"]))
        )
        for a in range(A):
            (buy[s, a], *_), profit[s, a] = visitor_response(
                segment, interest, int(fields["engagement"]), a
            )
    np.testing.assert_allclose(buy * profit, model.R)  # the simulator pays the model's mean reward
    end = 1.0 - model.P.sum(axis=2) - buy
    assert end.min() > -1e-12
    outcomes = np.concatenate([model.P, buy[..., None], end[..., None]], axis=2).cumsum(axis=2)
    optimal = one_hot(value_iteration(model.P, model.R, gamma=1.0).actions, A)
    myopic = one_hot(model.R.argmax(axis=1), A)  # what a contextual bandit on the state learns
    targets = {"optimal, epsilon 0.1": 0.9 * optimal + 0.1 / A, "optimal": optimal}
    truth = {
        name: model.expected_return(policy_evaluation(model.P, model.R, pi, 1.0))
        for name, pi in targets.items()
    }
    behaviours = {
        "uniform": np.full((S, A), 1 / A),
        "myopic, epsilon 0.5": 0.5 * myopic + 0.5 / A,
        "optimal, epsilon 0.5": 0.5 * optimal + 0.5 / A,  # an earlier version of the target
    }
    return Landing(model.P, model.initial, profit, outcomes, behaviours, targets, truth)


def simulate(behaviour: FloatArray, n_sessions: int, seed: int) -> LoggedEvents:
    """``n_sessions`` visitors under ``behaviour``, all advanced a step at a time (so the log
    interleaves them), with propensities and the logging distribution logged."""
    lab, rng = landing(), np.random.default_rng(seed)
    S, A = lab.profit.shape
    state = rng.choice(S, size=n_sessions, p=lab.initial)
    alive = np.arange(n_sessions)
    columns: list[tuple[IntArray, ...]] = []
    for step in range(HORIZON):
        s = state[alive]
        a = np.minimum((rng.random(len(s))[:, None] >= behaviour[s].cumsum(1)).sum(1), A - 1)
        o = np.minimum((rng.random(len(s))[:, None] >= lab.outcomes[s, a]).sum(1), S + 1)
        reward = np.where(o == S, lab.profit[s, a], 0.0)
        next_state = np.where(o < S, o, DONE)
        columns.append((alive, np.full(len(s), step), s, a, reward, next_state))
        state[alive] = np.maximum(next_state, 0)
        alive = alive[next_state != DONE]
    session, steps, states, arms, rewards, next_states = (
        np.concatenate(c) for c in zip(*columns, strict=True)
    )
    n = len(session)
    return LoggedEvents(
        arm_names=ACTION_NAMES,
        event_ids=np.arange(n).astype(np.str_),
        timestamps=np.full(n, np.nan),
        arms=arms,
        propensities=behaviour[states, arms],
        rewards=rewards,
        eligible=np.ones((n, A), dtype=bool),
        probabilities=behaviour[states],
        session_ids=np.char.add(f"{seed}-", session.astype(np.str_)),
        steps=steps,
        states=states,
        next_states=next_states,
    )


SEEDS, SESSIONS = 200, 2000
BEHAVIOURS = ("uniform", "myopic, epsilon 0.5", "optimal, epsilon 0.5")
TARGETS = ("optimal, epsilon 0.1", "optimal")
CASES = [(behaviour, target) for behaviour in BEHAVIOURS for target in TARGETS]
#: Logging policies that take the target's actions often enough for PDDR's model to help.
WELL_COVERED = [case for case in CASES if case[0] != "myopic, epsilon 0.5"]


@dataclass(frozen=True)
class Trials:
    """Estimates of one target from ``SEEDS`` logs of ``SESSIONS`` sessions of one behaviour."""

    truth: float
    values: dict[str, FloatArray]  # (SEEDS,) by estimator
    covered: dict[str, float]  # share of normal intervals that cover the truth
    bootstrap_covered: dict[str, float]  # the same for bootstrap intervals, if computed


@functools.cache
def trials(behaviour: str, target: str, bootstrap: int = 0) -> Trials:
    lab = landing()
    pi, truth = lab.targets[target], lab.truth[target]
    found: list[dict[str, Estimate]] = []
    for seed in range(SEEDS):
        chunk = simulate(lab.behaviours[behaviour], SESSIONS, seed)
        found.append(estimate([chunk], pi, bootstrap=bootstrap, seed=seed))

    def share(name: str, bootstrap: bool) -> float:
        return float(np.mean([f[name].covers(truth, bootstrap=bootstrap) for f in found]))

    return Trials(
        truth,
        values={name: np.array([f[name].value for f in found]) for name in SEQUENTIAL_ESTIMATORS},
        covered={name: share(name, False) for name in SEQUENTIAL_ESTIMATORS},
        bootstrap_covered={name: share(name, True) for name in SEQUENTIAL_ESTIMATORS}
        if bootstrap
        else {},
    )


def test_simulator_starts_where_the_model_does() -> None:
    log = simulate(landing().behaviours["uniform"], 3000, seed=0)
    assert log.states is not None and log.steps is not None
    first = log.states[log.steps == 0]
    shares = np.bincount(first, minlength=len(landing().initial)) / len(first)
    np.testing.assert_allclose(shares, landing().initial, atol=0.03)


@pytest.mark.slow
@pytest.mark.parametrize(("behaviour", "target"), CASES)
def test_intervals_cover_the_truth_at_their_nominal_rate(behaviour: str, target: str) -> None:
    # The share of 200 logs whose 95% interval covers has binomial SE ~0.015 (two SE: [0.92,
    # 0.98]); the band [0.88, 0.99] also allows the under-coverage of the normal approximation
    # to heavy-tailed weights (measured 0.915-0.97).
    covered = trials(behaviour, target).covered
    for name in SEQUENTIAL_ESTIMATORS:
        assert 0.88 <= covered[name] <= 0.99, (name, covered[name])


@pytest.mark.slow
@pytest.mark.parametrize(("behaviour", "target"), CASES)
def test_pddr_is_unbiased(behaviour: str, target: str) -> None:
    t = trials(behaviour, target)
    pdis, pddr = t.values["pdis"], t.values["pddr"]
    # z measured -0.2 to 2.4 (the control variate is skewed; 2000 further myopic logs: -0.6).
    assert abs(pddr.mean() - t.truth) < 3 * pddr.std(ddof=1) / np.sqrt(SEEDS)
    # PDIS is unbiased, so PDDR is exactly when its control variate (PDDR - PDIS on the same
    # log) has mean zero, which cross-fitting ensures; the paired difference is the sharper test.
    difference = pddr - pdis  # z measured 0.5 to 1.5
    assert abs(difference.mean()) < 3 * difference.std(ddof=1) / np.sqrt(SEEDS)


def errors(t: Trials, name: str) -> FloatArray:
    error: FloatArray = np.abs(t.values[name] - t.truth)
    return error


@pytest.mark.slow
@pytest.mark.parametrize(("behaviour", "target"), WELL_COVERED)
def test_pddr_is_more_accurate_than_pdis(behaviour: str, target: str) -> None:
    t = trials(behaviour, target)
    rmse = {name: np.sqrt((errors(t, name) ** 2).mean()) for name in ("pdis", "pddr")}
    assert rmse["pddr"] < 0.95 * rmse["pdis"]  # measured 0.87-0.90


@pytest.mark.slow
@pytest.mark.parametrize("target", TARGETS)
def test_pddr_is_usually_more_accurate_than_pdis_from_myopic_logs(target: str) -> None:
    """The myopic logger rarely takes the optimal path, so a session on it can weigh ~600 and
    meet a q from one or two visits of the other fold. Those few logs make PDDR's RMSE larger
    than PDIS's (measured 1.05 and 1.12 times), while its typical error is smaller."""
    t = trials("myopic, epsilon 0.5", target)
    median = {name: np.median(errors(t, name)) for name in ("pdis", "pddr")}
    assert median["pddr"] < 0.95 * median["pdis"]  # measured 0.88


@pytest.mark.slow
@pytest.mark.parametrize(("behaviour", "target"), CASES)
def test_wpdis_trades_a_small_bias_for_less_variance(behaviour: str, target: str) -> None:
    t = trials(behaviour, target)
    pdis, wpdis = t.values["pdis"], t.values["wpdis"]
    assert wpdis.var() < 0.9 * pdis.var()  # measured 0.57-0.87
    assert abs(wpdis.mean() - t.truth) < 3 * wpdis.std(ddof=1) / np.sqrt(SEEDS)
    assert abs(wpdis.mean() - t.truth) < 0.03 * t.truth


@pytest.mark.slow
def test_bootstrap_intervals_cover_the_truth() -> None:
    covered = trials("uniform", "optimal, epsilon 0.1", bootstrap=200).bootstrap_covered
    for name in SEQUENTIAL_ESTIMATORS:
        assert 0.88 <= covered[name] <= 0.99, (name, covered)
