"""Episodes on a sequential environment: the MAB / CB / SDM comparison of notes §3, Table 1.

Every policy of :data:`sdm_core.policies.ALGORITHMS` runs on a tabular episodic environment (the
landing-page MDP of notes §3) and learns what its row of Table 1 lets it see:

- **SDM** (``qlearning``): tabular Q-learning (notes §9.2.1, Algorithm 13) learns from full
  steps, ``update(s, a, r, s')``, bootstrapping on ``max_a' Q(s', a')`` (Eq. 42). A step that
  ends the episode has ``next_state=None``, and so does a truncated last step: the state holds the
  step index, so nothing follows the last step;
- **CB** (``linucb``, the contextual bandit of notes §2.2.1): a contextual bandit whose context
  is the one-hot state ``e_s``, learning the immediate reward only, as if actions did not affect
  the context transition. Disjoint LinUCB on ``e_s`` is a per-state ridge mean of each page's
  reward with a UCB bonus. ``qlearning:gamma=0`` is the same myopic learner in tabular form (its
  target is ``r`` alone) and is reported as CB too;
- **MAB** (``ucb``, ``etc``, ``epsilon_greedy``, ``thompson:likelihood=gaussian``, as profits
  are not in [0, 1]): a context-free bandit, ignoring the state.

Two measures per run: the return of every episode (a sample of the objective, Eq. 7, under the
policy's own exploration), shape ``(seeds, episodes)``, and, at checkpoints, the exact value of
the policy's greedy policy, ``sum_s initial(s) V^greedy(s)`` by :func:`dp.policy_evaluation` on
the model: a learning curve without Monte Carlo noise. The greedy policy is ``argmax_a Q(s, a)``
for Q-learning, ``argmax_k theta_k[s]`` for LinUCB and the best empirical mean for a MAB. The
reference lines are the optimal return (value iteration, ``gamma = 1``) and the myopic policy
``argmax_a R[s, a]`` (what a converged CB plays, notes §3.1).

Seeds are reproducible as in :mod:`sdm_core.simulation.runner`: seed ``s`` makes one
``np.random.default_rng(s)`` spawned into two streams, for the environment (visitors and their
responses) and for the policy's own draws.

>>> from sdm_core.envs import LandingPageMDP
>>> env = LandingPageMDP()
>>> runs = compare_episodes(env, ["qlearning", "linucb", "ucb"], episodes=50, seeds=range(2))
>>> [(run.label, run.setting, run.returns.shape) for run in runs]
[('qlearning', 'SDM', (2, 50)), ('linucb', 'CB', (2, 50)), ('ucb', 'MAB', (2, 50))]
>>> references = reference_values(env.model())
>>> round(references.optimum, 3), round(references.myopic, 3)
(11.331, 7.771)
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Any, Literal, Protocol

import numpy as np

from sdm_core import dp
from sdm_core.dp import FloatArray, IntArray
from sdm_core.envs.landing_mdp import TabularModel
from sdm_core.learner import Z_95, Decision, DiscretePolicy, Transition
from sdm_core.policies import ALGORITHMS, make_policy
from sdm_core.simulation.loop import ProgressCallback, reporting, rollout, seed_streams
from sdm_core.simulation.runner import check_seeds, distinct_specs
from sdm_core.specs import ParamValue, PolicySpec, parse_policy_spec

Setting = Literal["MAB", "CB", "SDM"]


#: Hyperparameters for episodic tasks where a spec gives none. Q-learning: ``gamma = 1``, the
#: undiscounted finite-horizon objective (Eq. 7); ``alpha_t = 1 / N(s, a)^0.8`` (Robbins-Monro,
#: starting at 1 so the zero initial values are forgotten at once); epsilon = 0.2, enough to keep
#: reaching the clicked-visitor states that only browsing pages lead to. Tuned on the landing
#: MDP: the greedy policy is within 3% of the optimum after 40,000 episodes on 12 of 12 seeds.
EPISODIC_DEFAULTS: dict[str, dict[str, ParamValue]] = {
    "qlearning": {"gamma": 1.0, "alpha": 1.0, "alpha_decay": 0.8, "exploration": 0.2}
}
#: Default number of greedy-value checkpoints per run (plus one before the first episode).
CHECKPOINTS = 50
#: Episodes between two progress reports.
PROGRESS_EVERY = 100


class EpisodicEnv(Protocol):
    """What the runner needs of an environment: Gymnasium's reset/step over state ids, its
    sizes, a settable ``np_random`` and the exact model."""

    n_states: int
    n_actions: int
    horizon: int
    np_random: np.random.Generator

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[int, dict[str, Any]]: ...

    def step(self, action: int) -> tuple[int, float, bool, bool, dict[str, Any]]: ...

    def model(self) -> TabularModel: ...


@dataclass(frozen=True)
class References:
    """The exact returns a run is compared with: the optimum and the myopic policy's."""

    optimum: float
    myopic: float


def reference_values(model: TabularModel) -> References:
    """Value iteration's optimal return and the exact return of ``argmax_a R[s, a]``."""
    optimal = dp.value_iteration(model.P, model.R, gamma=1.0)
    myopic = dp.one_hot(dp.greedy(model.R), model.R.shape[1])
    V_myopic = dp.policy_evaluation(model.P, model.R, myopic, gamma=1.0)
    return References(model.expected_return(optimal.V), model.expected_return(V_myopic))


def greedy_value(model: TabularModel, actions: IntArray) -> float:
    """The exact expected return of the deterministic policy ``actions[s]``."""
    pi = dp.one_hot(actions, model.R.shape[1])
    return model.expected_return(dp.policy_evaluation(model.P, model.R, pi, gamma=1.0))


@dataclass
class Learner:
    """A policy and what it sees of a step: its Table 1 row decides (see the module docstring),
    read from what the policy observes (a state id, a context, nothing)."""

    policy: DiscretePolicy
    n_states: int
    setting: Setting = field(init=False)
    #: What the policy observes in each state: the state ids, the one-hot ``e_s``, or nothing.
    observations: Any = field(init=False, repr=False)

    def __post_init__(self) -> None:
        observes = self.policy.observes
        if observes == "state":
            self.setting = "SDM" if self.policy.bootstraps else "CB"
            self.observations = range(self.n_states)
        elif observes == "context":
            self.setting, self.observations = "CB", np.eye(self.n_states)
        else:
            self.setting, self.observations = "MAB", None

    def context(self, state: int) -> Any:
        """The state id for Q-learning, ``e_s`` for a contextual bandit, nothing for a MAB."""
        return None if self.observations is None else self.observations[state]

    def select(self, state: int, rng: np.random.Generator) -> Decision:
        return self.policy.select(self.context(state), rng)  # Algorithm 13, line 4: pi_b(s)

    def learn(self, step: Transition) -> None:
        """A full step for a learner that bootstraps (line 5, Eq. 42); a bandit learns the
        reward alone."""
        self.policy.learn(dataclasses.replace(step, obs=self.context(step.obs)))

    def greedy_actions(self) -> IntArray:
        """The action the learned estimates rank first in every state, ties to the lowest."""
        return self.policy.greedy_actions(self.observations, self.n_states)


LearnerFactory = Callable[[np.random.Generator], Learner]
"""A fresh learner for one seed, given that seed's stream for the policy's own draws."""


@dataclass(frozen=True)
class EpisodeCurves:
    """One policy's episode returns and greedy values on every seed.

    Attributes:
        label: the policy's name in tables and plots.
        setting: its row of Table 1, ``"MAB"``, ``"CB"`` or ``"SDM"``.
        seeds: the seeds run, one row each.
        returns: the return of every episode, shape ``(N, E)``.
        checkpoints: episodes learned before each greedy evaluation, shape ``(C,)``, from 0.
        greedy_value: the exact return of the greedy policy at each checkpoint, ``(N, C)``.
    """

    label: str
    setting: Setting
    seeds: tuple[int, ...]
    returns: FloatArray
    checkpoints: IntArray
    greedy_value: FloatArray

    @property
    def n_seeds(self) -> int:
        return len(self.seeds)

    @property
    def episodes(self) -> int:
        return int(self.returns.shape[1])

    @cached_property
    def final_returns(self) -> FloatArray:
        """Each seed's mean return over the last 10% of its episodes, shape ``(N,)``."""
        window = max(1, self.episodes // 10)
        return np.asarray(self.returns[:, -window:].mean(axis=1))

    @property
    def final_return(self) -> float:
        """The mean over seeds of :attr:`final_returns`."""
        return float(self.final_returns.mean())

    @property
    def final_return_half_width(self) -> float:
        """``1.96 sd / sqrt(N)`` of :attr:`final_return` over seeds; NaN with one seed."""
        if self.n_seeds < 2:
            return float("nan")
        return float(Z_95 * self.final_returns.std(ddof=1) / np.sqrt(self.n_seeds))

    @property
    def final_greedy_value(self) -> float:
        """The mean over seeds of the greedy policy's exact return after the last episode."""
        return float(self.greedy_value[:, -1].mean())


def checkpoint_schedule(episodes: int, n: int = CHECKPOINTS) -> IntArray:
    """``n + 1`` (or fewer, distinct) episode counts from 0 to ``episodes``."""
    schedule: IntArray = np.unique(np.linspace(0, episodes, n + 1).round().astype(np.int64))
    return schedule


def check_episodes(episodes: int) -> None:
    """Reject a run of fewer than one episode."""
    if isinstance(episodes, bool) or not isinstance(episodes, int) or episodes < 1:
        raise ValueError(f"episodes must be a whole number >= 1, got {episodes!r}")


def build_learner(
    spec: PolicySpec | str,
    env: EpisodicEnv,
    episodes: int,
    rng: np.random.Generator | None = None,
) -> Learner:
    """A new learner for ``spec``, completed with what the environment and the run know.

    ``n_arms`` is the number of actions; Q-learning's ``n_states`` and LinUCB's ``context_dim``
    the number of states; ETC's ``horizon`` the most decisions a run can take
    (``episodes * env.horizon``); Thompson sampling's ``seed`` comes from ``rng``; Q-learning
    starts from :data:`EPISODIC_DEFAULTS`. Values given in the spec win.
    """
    spec = parse_policy_spec(spec) if isinstance(spec, str) else spec
    if "n_states" in spec.params:
        raise ValueError(
            f"policy {spec.label!r}: n_states is taken from the environment; leave it out"
        )
    accepted = {f.name for f in dataclasses.fields(ALGORITHMS[spec.algorithm]) if f.init}
    params: dict[str, Any] = {
        "n_arms": env.n_actions,
        **EPISODIC_DEFAULTS.get(spec.algorithm, {}),
        **spec.params,
    }
    for name in ("n_states", "context_dim"):
        if name in accepted:
            params[name] = env.n_states
    if "horizon" in accepted and params.get("horizon") is None:
        params["horizon"] = episodes * env.horizon
    if "seed" in accepted and "seed" not in params and rng is not None:
        params["seed"] = int(rng.integers(2**32))
    try:
        return Learner(make_policy(spec.algorithm, **params), env.n_states)
    except ValueError as error:
        raise ValueError(f"policy {spec.label!r}: {error}") from None


class Sessions:
    """A tabular episodic environment for the loop: each step's regret is
    ``V*(s) - Q*(s, a)``, from the exact model."""

    streams = 1

    def __init__(self, env: EpisodicEnv, model: TabularModel) -> None:
        self.env = env
        self.truncation_is_terminal = bool(getattr(env, "truncation_is_terminal", False))
        V_star = dp.value_iteration(model.P, model.R, gamma=1.0).V
        self.gap = V_star[:, None] - dp.q_values(model.P, model.R, V_star, 1.0)
        self.state = 0

    def reset(self) -> int:
        self.state, _ = self.env.reset()
        return self.state

    def step(self, action: int) -> tuple[int, float, bool, bool, float]:
        regret = float(self.gap[self.state, action])
        self.state, reward, terminated, truncated, _ = self.env.step(action)
        return self.state, reward, terminated, truncated, regret


def run_episodes(
    env: EpisodicEnv,
    new_learner: LearnerFactory,
    episodes: int,
    seeds: Iterable[int],
    *,
    label: str,
    n_checkpoints: int = CHECKPOINTS,
    progress: ProgressCallback | None = None,
) -> EpisodeCurves:
    """Run a fresh ``new_learner(rng)`` for ``episodes`` episodes on each seed."""
    check_episodes(episodes)
    seed_tuple = check_seeds(seeds)
    model = env.model()
    sessions = Sessions(env, model)
    checkpoints = checkpoint_schedule(episodes, n_checkpoints)
    returns = np.empty((len(seed_tuple), episodes))
    values = np.empty((len(seed_tuple), len(checkpoints)))
    setting: Setting = "MAB"
    report = reporting(progress, PROGRESS_EVERY, episodes)
    for i, seed in enumerate(seed_tuple):
        (env_rng,), policy_rng = seed_streams(seed, Sessions.streams)
        env.np_random = env_rng
        learner = new_learner(policy_rng)
        setting = learner.setting
        values[i, 0] = greedy_value(model, learner.greedy_actions())
        row = values[i]

        def after_episode(done: int, learner: Learner = learner, row: FloatArray = row) -> None:
            index = np.searchsorted(checkpoints, done)
            if index < len(checkpoints) and checkpoints[index] == done:
                row[index] = greedy_value(model, learner.greedy_actions())
            if report is not None:
                report(done)

        steps = rollout(sessions, learner, episodes, policy_rng, after_episode)
        returns[i] = steps.returns(episodes)
    return EpisodeCurves(
        label=label,
        setting=setting,
        seeds=seed_tuple,
        returns=returns,
        checkpoints=checkpoints,
        greedy_value=values,
    )


def simulate_episodes(
    env: EpisodicEnv,
    spec: PolicySpec | str,
    episodes: int,
    seeds: Iterable[int],
    *,
    n_checkpoints: int = CHECKPOINTS,
    progress: ProgressCallback | None = None,
) -> EpisodeCurves:
    """The episode returns and greedy values of the policy ``spec`` on ``env``."""
    spec = parse_policy_spec(spec) if isinstance(spec, str) else spec
    check_episodes(episodes)
    seed_tuple = check_seeds(seeds)
    build_learner(spec, env, episodes)  # a bad spec fails now, not after the first seed

    def new_learner(rng: np.random.Generator) -> Learner:
        return build_learner(spec, env, episodes, rng)

    try:
        return run_episodes(
            env,
            new_learner,
            episodes,
            seed_tuple,
            label=spec.label,
            n_checkpoints=n_checkpoints,
            progress=progress,
        )
    except ValueError as error:  # e.g. a reward the policy cannot learn from
        raise ValueError(f"policy {spec.label!r}: {error}") from None


def compare_episodes(
    env: EpisodicEnv,
    specs: Sequence[PolicySpec | str],
    episodes: int,
    seeds: Iterable[int],
    *,
    n_checkpoints: int = CHECKPOINTS,
    progress: ProgressCallback | None = None,
) -> list[EpisodeCurves]:
    """Several policies on the same seeds; every spec is checked before any is run."""
    parsed = check_episode_specs(env, specs, episodes)
    seed_tuple = check_seeds(seeds)
    return [
        simulate_episodes(
            env, spec, episodes, seed_tuple, n_checkpoints=n_checkpoints, progress=progress
        )
        for spec in parsed
    ]


def check_episode_specs(
    env: EpisodicEnv, specs: Sequence[PolicySpec | str], episodes: int
) -> list[PolicySpec]:
    """The parsed specs, if each builds a learner for ``env`` and their labels are distinct."""
    parsed = distinct_specs(specs)
    check_episodes(episodes)
    for spec in parsed:
        build_learner(spec, env, episodes)
    return parsed
