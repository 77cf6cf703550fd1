"""Locust users of the decision service, built on the simulated users of :mod:`sdm_core.envs`.

Run by ``sdm loadtest`` (see :mod:`loadtests.runner`), which creates the policies and passes
their names in ``SDM_LOADTEST_CONFIG`` (:class:`loadtests.scenario.RunConfig`). Each simulated
user is an application front end that a stream of visitors reaches (one every ``think_time``
seconds on average). A visitor's later actions (a bandit reward after its delay, the steps of a
session) run in their own greenlets, so a slow reward never holds up the next visitor:

- :class:`BanditVisitor`: one decision on a bandit policy for a visitor of
  ``ContextualVisitors.random(n_pages=5, seed=0, link="linear")``, then the visitor's reward
  after an exponential delay, never for 10% of visitors and twice for 5%;
- :class:`SessionVisitor`: a session of ``LandingPageMDP`` on the Q-learning policy, one step at a
  time (decide on the state, report the reward with the next state or ``done``); 10% of the
  sessions are marked at arrival to stop reporting at a random step (abandoned if they last).

A 503 (Redis slower than the service's timeout) or a request left without an answer is sent
again with the same body, up to 4 attempts, as the API allows: the same event id never decides
or learns twice. An attempt without an answer (the connection closed or reset before any byte
came back, or nothing within ``network_timeout``) is its own category, ``no answer: ...``, not
an HTTP error. Every answer is tallied (:mod:`loadtests.tally`) along with the oracle's view
of each decision, and at the end of the run (``events.test_stop``, after the visitors still in
flight have finished) each process writes its tallies to ``SDM_LOADTEST_TALLY``.
"""

from __future__ import annotations

import copy
import itertools
import logging
import os
import time
from pathlib import Path
from typing import Any

import gevent
import numpy as np
from gevent.pool import Group
from locust import FastHttpUser, between, events, task
from locust.env import Environment
from locust.runners import MasterRunner, WorkerRunner

from loadtests.scenario import BANDITS, ENV_SEED, N_PAGES, PAGES, SESSIONS, TALLY_ENV, RunConfig
from loadtests.tally import NO_ANSWER, PolicyTally, tally_path_for, write_tallies
from sdm_core import dp
from sdm_core.envs import ContextualVisitors, LandingPageMDP
from sdm_core.envs.landing_mdp import ACTION_NAMES, HORIZON
from sdm_core.envs.visitors import encode, sample_visitor

log = logging.getLogger("sdm.loadtest")

CONFIG = RunConfig.from_env()
TIMINGS = CONFIG.timings
VISITORS = ContextualVisitors.random(n_pages=N_PAGES, seed=ENV_SEED, link="linear")
PAGE_INDEX = {page: k for k, page in enumerate(PAGES)}
ACTION_INDEX = {action: a for a, action in enumerate(ACTION_NAMES)}
# The sessions' oracle: V*(s) and Q*(s, a) of the exact model (value iteration, gamma = 1).
MDP = LandingPageMDP()
_MODEL = MDP.model()
V_STAR = dp.value_iteration(_MODEL.P, _MODEL.R, gamma=1.0).V
Q_STAR = dp.q_values(_MODEL.P, _MODEL.R, V_STAR, 1.0)

BANDIT_KEYS = tuple(key for key in BANDITS if key in CONFIG.policies)
TALLIES = {
    key: PolicyTally(
        name=name,
        algorithm=key,
        n_arms=len(ACTION_NAMES) if key == SESSIONS else N_PAGES,
    )
    for key, name in CONFIG.policies.items()
}
#: Visitors still in flight (a reward to send, a session going on), joined at the end.
IN_FLIGHT = Group()
#: Longest a visitor can still take once the users have stopped.
DRAIN_SECONDS = HORIZON * (TIMINGS.step_delay_cap + 10.0) + TIMINGS.reward_delay_cap + 10.0
#: Attempts of a request that got one of these statuses (0: no answer), and the longest wait.
ATTEMPTS, RETRIED, MAX_BACKOFF = 4, (0, 503), 1.0
_ids = itertools.count()
_users = itertools.count()


def next_id(kind: str) -> str:
    return f"{kind}-{CONFIG.seed}-{os.getpid()}-{next(_ids)}"


def think_time() -> Any:
    return between(0.5 * TIMINGS.think_time, 1.5 * TIMINGS.think_time)


class ServiceUser(FastHttpUser):
    """What both kinds of users share: the client key, a seeded rng, tallied requests."""

    abstract = True
    network_timeout = 10.0
    connection_timeout = 10.0
    #: Connections of this user: its visitors in flight send their rewards concurrently.
    concurrency = 32

    def on_start(self) -> None:
        self.rng = np.random.default_rng([CONFIG.seed, os.getpid(), next(_users)])
        self.headers = {"X-API-Key": CONFIG.client_key} if CONFIG.client_key else {}

    def post(self, key: str, route: str, body: dict[str, Any]) -> tuple[int, dict[str, Any], int]:
        """POST to a route of policy ``key``: (HTTP status, JSON body, attempts that failed),
        status 0 when no answer came. A 503 or no answer is retried with the same body
        after the ``Retry-After`` wait (capped): by the API's contract a request with the same
        event id is safe to repeat. Every failed attempt is a Locust failure, named by route and
        policy."""
        tally = TALLIES[key]
        for attempt in range(1, ATTEMPTS + 1):
            status, data, retry_after = self.post_once(key, route, body)
            tally.no_answer += status == 0
            if status not in RETRIED:
                return status, data, attempt - 1
            if attempt == ATTEMPTS:
                tally.unanswered += status == 0
                return status, data, attempt
            tally.retries += 1
            gevent.sleep(min(retry_after or 0.2 * attempt, MAX_BACKOFF))
        raise AssertionError("unreachable")

    def post_once(
        self, key: str, route: str, body: dict[str, Any]
    ) -> tuple[int, dict[str, Any], float | None]:
        path = f"/v1/policies/{CONFIG.policies[key]}/{route}"
        with self.client.post(
            path, json=body, headers=self.headers, name=f"{route} {key}", catch_response=True
        ) as response:
            status = int(response.status_code or 0)
            if status == 0:
                response.failure(f"{NO_ANSWER}: {getattr(response, 'error', None)!r}")
                return 0, {}, None
            if status != 200:
                response.failure(f"HTTP {status}: {(response.text or '')[:200]}")
                retry_after = (response.headers or {}).get("Retry-After")
                try:
                    return status, {}, None if retry_after is None else float(retry_after)
                except ValueError:
                    return status, {}, None
            try:
                data: dict[str, Any] = response.json()
            except ValueError:
                response.failure("the answer is not JSON")
                return 0, {}, None
            return status, data, None

    def reward(
        self, key: str, body: dict[str, Any], arm: int, repeat: bool = False, first: str = ""
    ) -> str:
        """Send a reward, tally the answer (one of ``tally.ANSWERS``) and return it."""
        status, data, failed = self.post(key, "rewards", body)
        answer = "not_found" if status == 404 else data.get("status", "error")
        if answer not in ("accepted", "duplicate", "late"):
            answer = "not_found" if status == 404 else "error"
        if answer == "error":
            failed = max(failed, 1)  # a 5xx may have been applied
        reward = float(body["reward"])
        TALLIES[key].answered(arm, reward, answer, repeat=repeat, failed=failed)
        if repeat and first == "accepted" and answer != "duplicate":
            TALLIES[key].bad_repeats += 1  # learned twice, or lost: the check fails on it
        if failed and not repeat and answer == "duplicate":
            return "accepted"  # only an accepted reward makes a duplicate: a lost answer's
        return answer

    def delay(self, mean: float, cap: float) -> float:
        return float(min(self.rng.exponential(mean), cap))


class BanditVisitor(ServiceUser):
    """Visitors decided on one of the bandit policies, each rewarded later (or not at all)."""

    weight = TIMINGS.bandit_weight
    wait_time = think_time()

    @task
    def visit(self) -> None:
        key = BANDIT_KEYS[int(self.rng.integers(len(BANDIT_KEYS)))]
        tally = TALLIES[key]
        visitor = sample_visitor(self.rng)
        x = encode(visitor)
        event_id = next_id("v")
        # LinUCB learns from the visitor vector; the context-free policies get (and log) the dict.
        context: Any = x.tolist() if key == "linucb" else visitor
        body = {"context": context, "event_id": event_id}
        status, decision, _ = self.post(key, "decide", body)
        if status != 200:
            tally.decide_errors += 1
            return
        arm = PAGE_INDEX[decision["arm"]]
        tally.decided(arm)
        mu = VISITORS.expected_rewards(x)
        p = np.array([decision["probabilities"][page] for page in PAGES])
        reward = VISITORS.sample_reward(x, arm, self.rng)
        tally.record(
            t=time.time(),
            chosen=mu[arm],
            best=mu.max(),
            uniform=mu.mean(),
            expected=float(p @ mu),
            reward=reward,
        )
        fate = self.rng.random()
        if fate < TIMINGS.p_never:
            tally.never += 1
            return
        twice = fate < TIMINGS.p_never + TIMINGS.p_twice
        wait = self.delay(TIMINGS.reward_delay_mean, TIMINGS.reward_delay_cap)
        IN_FLIGHT.spawn(self.report_later, key, event_id, arm, reward, wait, twice)

    def report_later(
        self, key: str, event_id: str, arm: int, reward: float, wait: float, twice: bool
    ) -> None:
        gevent.sleep(wait)
        body = {"event_id": event_id, "reward": reward}
        first = self.reward(key, body, arm)
        if twice:
            gevent.sleep(float(self.rng.uniform(0.0, 0.5)))
            self.reward(key, body, arm, repeat=True, first=first)


class SessionVisitor(ServiceUser):
    """Visitors whose session of the landing-page MDP is decided step by step by Q-learning."""

    weight = TIMINGS.session_weight
    wait_time = think_time()

    @task
    def arrive(self) -> None:
        if SESSIONS in CONFIG.policies:
            IN_FLIGHT.spawn(self.session)

    def session(self) -> None:
        tally = TALLIES[SESSIONS]
        env = copy.copy(MDP)  # shares the outcome tables; reset(seed) gives it its own rng
        state, _ = env.reset(seed=int(self.rng.integers(2**62)))
        session_id = next_id("s")
        # Marked at arrival, before any outcome: the other sessions are an unbiased sample of
        # the policy's return.
        abandon_at = HORIZON
        if self.rng.random() < TIMINGS.p_abandon_session:
            abandon_at = int(self.rng.integers(HORIZON))
        total, regret, steps, outcome = 0.0, 0.0, 0, "open"
        while True:
            event_id = f"{session_id}-{steps}"
            body = {"session_id": session_id, "state": state, "event_id": event_id}
            status, decision, _ = self.post(SESSIONS, "decide", body)
            if status != 200:
                tally.decide_errors += 1
                if steps == 0:
                    return  # never started
                break
            if steps == 0:
                tally.sessions["started"] += 1
            arm = ACTION_INDEX[decision["arm"]]
            tally.decided(arm)
            regret += float(V_STAR[state] - Q_STAR[state, arm])
            next_state, reward, terminated, truncated, _ = env.step(arm)
            total += reward
            steps += 1
            if steps - 1 == abandon_at:
                tally.never += 1
                outcome = "abandoned"
                break
            gevent.sleep(self.delay(TIMINGS.step_delay_mean, TIMINGS.step_delay_cap))
            ended = terminated or truncated
            body = {"event_id": event_id, "reward": reward}
            body.update({"done": True} if ended else {"next_state": next_state})
            answer = self.reward(SESSIONS, body, arm)
            if answer == "accepted" and self.rng.random() < TIMINGS.p_step_twice:
                self.reward(SESSIONS, body, arm, repeat=True, first=answer)
            if answer != "accepted":
                outcome = "late" if answer == "late" else "open"
                break
            if ended:
                outcome = "done"
                break
            state = next_state
        tally.sessions[outcome] += 1
        tally.record(
            t=time.time(),
            steps=steps,
            regret=regret,
            done=outcome == "done",
            sample=abandon_at == HORIZON,
            **{"return": total},
        )


@events.test_stop.add_listener  # type: ignore[untyped-decorator]
def write_tally(environment: Environment, **kwargs: Any) -> None:
    """Let the visitors in flight finish, then write this process's tallies."""
    if isinstance(environment.runner, MasterRunner):
        return  # the users run in the workers
    IN_FLIGHT.join(timeout=DRAIN_SECONDS)
    killed = len(IN_FLIGHT)
    if killed:
        log.error("%d visitors still in flight after %.0f s; stopping them", killed, DRAIN_SECONDS)
        IN_FLIGHT.kill(block=True, timeout=5)
    target = os.environ.get(TALLY_ENV)
    if not target:
        log.error("%s is not set: the tallies are not written", TALLY_ENV)
        return
    single = not isinstance(environment.runner, WorkerRunner)
    path = tally_path_for(Path(target), os.getpid(), single)
    write_tallies(path, TALLIES, killed=killed)
    log.info("tallies written to %s", path)
