"""The landing-page example made sequential (notes §3): what we show changes what the visitor does.

A visitor of one of three segments (``hiker``, ``gifter``, ``runner``, arriving in shares 0.5,
0.3, 0.2) lands on the site. Each step the site shows one of four pages: a browsing page of one
category (``jackets``, ``watches``, ``shoes``) or the hard-sell ``offer`` page. On a browsing page
the visitor may click (their interest moves to that category and their engagement rises), rarely
buy the item outright, stay without clicking, or leave. The offer page features the visitor's
current interest (their segment's favourite while they have none) and converts with probability
``affinity * CONVERSION[engagement]``; a visitor it does not convert mostly leaves. A purchase
earns the featured category's profit (25 to 60) and ends the episode at checkout; so does leaving.
Episodes are cut off (truncated) after ``HORIZON = 6`` steps.

The state is ``(segment, interest, engagement, step)``: interest is none or a category, engagement
the clicks so far capped at 2, and a visitor has an interest exactly when they have clicked, so
there are 7 (interest, engagement) profiles and ``S = 6 steps * 3 segments * 7 = 126`` states,
numbered ``(step * 3 + segment) * 7 + profile``. Because the step index is part of the state, the
finite-horizon problem (notes §3.3) is an exact stationary MDP: every transition goes to step
``t + 1`` and every transition of the last step ends the episode, so value iteration with
``gamma = 1`` (notes §9.1.2) on :meth:`LandingPageMDP.model` gives the true optimal return.

Why a contextual bandit falls short (notes §3.1): the offer page has the best immediate expected
reward in every state, so the myopic policy ``argmax_a R[s, a]`` (what a contextual bandit with
the state as its context converges to) shows it at once and converts a new visitor with
probability 0.15 at best. The optimal policy first shows the segment's favourite category, since
a click doubles the offer's conversion; it shows the offer once the visitor has clicked (twice,
for some) or, at the last step, when nothing is left to lose (the checkout advice of notes §3.3).
Computed exactly by :mod:`sdm_core.dp`, the expected return per visitor is 11.331 for the optimal
policy against 7.771 for the myopic one: 46% more.

Example:
    >>> from sdm_core.dp import value_iteration
    >>> env = LandingPageMDP()
    >>> model = env.model()
    >>> solution = value_iteration(model.P, model.R, gamma=1.0)
    >>> round(model.expected_return(solution.V), 3)
    11.331
    >>> new_hiker = env.encode("hiker", None, 0, step=0)
    >>> clicked_hiker = env.encode("hiker", "jackets", 1, step=1)
    >>> [env.action_names[solution.actions[s]] for s in (new_hiker, clicked_hiker)]
    ['jackets', 'offer']
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium
import numpy as np
from gymnasium import spaces

from sdm_core.dp import FloatArray

SEGMENTS = ("hiker", "gifter", "runner")
SEGMENT_SHARES = (0.5, 0.3, 0.2)
CATEGORIES = ("jackets", "watches", "shoes")
ACTION_NAMES = (*CATEGORIES, "offer")
OFFER = len(CATEGORIES)
#: How much each segment (row) likes each category (column); 1 marks the segment's favourite.
AFFINITY = ((1.0, 0.3, 0.6), (0.4, 1.0, 0.3), (0.5, 0.2, 1.0))
#: Profit of a purchase in each category.
PROFIT = (40.0, 60.0, 25.0)
#: A browsing page of a category with affinity ``x``: click ``0.15 + 0.45 x``, buy ``0.02 x``.
CLICK_BASE, CLICK_PER_AFFINITY, DIRECT_BUY = 0.15, 0.45, 0.02
BROWSE_LEAVE = 0.25
#: The offer page converts ``affinity * CONVERSION[engagement]``; if not, the visitor stays 20%.
CONVERSION = (0.15, 0.30, 0.40)
OFFER_STAY = 0.2
MAX_ENGAGEMENT = 2
HORIZON = 6

OUTCOMES = ("buy", "click", "stay", "leave")
BUY, CLICK, STAY, LEAVE = range(len(OUTCOMES))
#: (interest, engagement) pairs a visitor can be in: no interest before the first click.
PROFILES: tuple[tuple[int | None, int], ...] = (
    (None, 0),
    *((c, e) for c in range(len(CATEGORIES)) for e in range(1, MAX_ENGAGEMENT + 1)),
)


@dataclass(frozen=True)
class TabularModel:
    """An MDP as arrays, in the conventions of :mod:`sdm_core.dp`.

    Parameters:
        P: ``(S, A, S)`` transition probabilities; the mass a row lacks ends the episode.
        R: ``(S, A)`` expected immediate reward.
        initial: ``(S,)`` initial-state distribution.
    """

    P: FloatArray
    R: FloatArray
    initial: FloatArray

    def expected_return(self, V: FloatArray) -> float:
        """The expected return ``sum_s initial(s) V(s)`` of a policy whose values are ``V``."""
        return float(self.initial @ V)


def visitor_response(
    segment: int, interest: int | None, engagement: int, page: int
) -> tuple[tuple[float, float, float, float], float]:
    """Probabilities of (buy, click, stay, leave) when ``page`` is shown, and a buy's profit."""
    if page != OFFER:
        affinity = AFFINITY[segment][page]
        buy, click = DIRECT_BUY * affinity, CLICK_BASE + CLICK_PER_AFFINITY * affinity
        return (buy, click, 1.0 - buy - click - BROWSE_LEAVE, BROWSE_LEAVE), PROFIT[page]
    featured = interest if interest is not None else AFFINITY[segment].index(1.0)
    buy = AFFINITY[segment][featured] * CONVERSION[engagement]
    return (buy, 0.0, (1.0 - buy) * OFFER_STAY, (1.0 - buy) * (1.0 - OFFER_STAY)), PROFIT[featured]


def _lookup(value: int | str, names: tuple[str, ...]) -> int:
    """``value`` as an index into ``names``: a name's position, an index itself, -1 if unknown."""
    if isinstance(value, str):
        return names.index(value) if value in names else -1
    return int(value)


class LandingPageMDP(gymnasium.Env[int, int]):
    """The sequential landing-page problem of notes §3 as a Gymnasium environment.

    Observations are state ids in ``Discrete(126)`` (see :meth:`encode`), actions page ids in
    ``Discrete(4)`` named by :attr:`action_names`. ``step`` samples from the same outcome table
    that :meth:`model` turns into ``(P, R)``. ``reset(options={"state": s})`` starts in state
    ``s`` instead of a new visitor. An episode that ends returns its last state again.
    """

    metadata = {"render_modes": ["ansi"], "render_fps": 4}  # noqa: RUF012 (as Env declares it)

    #: The step index is part of the state, so the last step has no successor: its cut-off
    #: (reported as truncated, a time limit) is the end of the MDP, and learners take it so.
    truncation_is_terminal = True

    def __init__(self, render_mode: str | None = None) -> None:
        if render_mode not in (None, *self.metadata["render_modes"]):
            raise ValueError(f"render_mode must be None or 'ansi', got {render_mode!r}")
        self.render_mode = render_mode
        self.horizon = HORIZON
        self.action_names = ACTION_NAMES
        self.n_actions = len(ACTION_NAMES)
        self.n_states = HORIZON * len(SEGMENTS) * len(PROFILES)
        self.observation_space = spaces.Discrete(self.n_states)  # type: ignore[assignment]
        self.action_space = spaces.Discrete(self.n_actions)  # type: ignore[assignment]
        # One outcome table: probabilities, next states (-1: the episode ends) and buy profits.
        shape = (self.n_states, self.n_actions, len(OUTCOMES))
        self._outcome_p, self._next = np.zeros(shape), np.full(shape, -1, dtype=np.int64)
        self._profit = np.zeros(shape[:2])
        for s in range(self.n_states):
            step, rest = divmod(s, len(SEGMENTS) * len(PROFILES))
            segment, profile = divmod(rest, len(PROFILES))
            interest, engagement = PROFILES[profile]
            for a in range(self.n_actions):
                self._outcome_p[s, a], self._profit[s, a] = visitor_response(
                    segment, interest, engagement, a
                )
                if step + 1 < HORIZON:
                    self._next[s, a, STAY] = self.encode(segment, interest, engagement, step + 1)
                if step + 1 < HORIZON and a != OFFER:  # a click moves the interest to page a
                    clicks = min(engagement + 1, MAX_ENGAGEMENT)
                    self._next[s, a, CLICK] = self.encode(segment, a, clicks, step + 1)
        self._state = 0
        self._last = "not started"

    def model(self) -> TabularModel:
        """The exact ``(P, R, initial)`` that :meth:`step` and :meth:`reset` sample from."""
        P = np.zeros((self.n_states, self.n_actions, self.n_states))
        s, a, o = np.nonzero(self._next >= 0)
        np.add.at(P, (s, a, self._next[s, a, o]), self._outcome_p[s, a, o])
        R = self._outcome_p[..., BUY] * self._profit  # a purchase is the only paid outcome
        initial = np.zeros(self.n_states)
        initial[[self.encode(g, None, 0, 0) for g in range(len(SEGMENTS))]] = SEGMENT_SHARES
        return TabularModel(P=P, R=R, initial=initial)

    def reset(
        self, *, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[int, dict[str, Any]]:
        super().reset(seed=seed)
        if options is not None and "state" in options:
            self._state = int(options["state"])
            if not 0 <= self._state < self.n_states:
                raise ValueError(f"state must be in [0, {self.n_states}), got {options['state']}")
        else:
            segment = int(self.np_random.choice(len(SEGMENTS), p=SEGMENT_SHARES))
            self._state = self.encode(segment, None, 0, 0)
        self._last = f"arrived: {self.describe(self._state)}"
        return self._state, self.decode(self._state)

    def step(self, action: int) -> tuple[int, float, bool, bool, dict[str, Any]]:
        if not self.action_space.contains(action):
            raise ValueError(f"action must be in [0, {self.n_actions}), got {action!r}")
        s, a = self._state, int(action)
        outcome = int(self.np_random.choice(len(OUTCOMES), p=self._outcome_p[s, a]))
        reward = float(self._profit[s, a]) if outcome == BUY else 0.0
        terminated = outcome in (BUY, LEAVE)
        truncated = not terminated and self._next[s, a, outcome] < 0  # the last step
        if not (terminated or truncated):
            self._state = int(self._next[s, a, outcome])
        shown = f"showed {ACTION_NAMES[a]} -> {OUTCOMES[outcome]}"
        self._last = f"{shown}; {self.describe(self._state)}"
        return self._state, reward, terminated, bool(truncated), {"outcome": OUTCOMES[outcome]}

    def encode(
        self, segment: int | str, interest: int | str | None, engagement: int, step: int
    ) -> int:
        """The state id of a visitor; names or indices, interest ``None`` (or "none") before a
        click, engagement the clicks so far (0, 1 or 2 for two or more)."""
        g = _lookup(segment, SEGMENTS)
        i = None if interest is None or interest == "none" else _lookup(interest, CATEGORIES)
        if not (0 <= g < len(SEGMENTS) and 0 <= step < HORIZON and (i, engagement) in PROFILES):
            raise ValueError(f"no such state: {segment!r}, {interest!r}, {engagement!r}, {step!r}")
        return (step * len(SEGMENTS) + g) * len(PROFILES) + PROFILES.index((i, engagement))

    def decode(self, state: int) -> dict[str, int | str]:
        """The fields of ``state``: segment and interest by name, engagement and step as numbers."""
        step, rest = divmod(int(state), len(SEGMENTS) * len(PROFILES))
        segment, profile = divmod(rest, len(PROFILES))
        interest, engagement = PROFILES[profile]
        return {
            "segment": SEGMENTS[segment],
            "interest": "none" if interest is None else CATEGORIES[interest],
            "engagement": engagement,
            "step": step,
        }

    def describe(self, state: int) -> str:
        """A short label, e.g. ``"hiker, likes watches, 1 click, step 2"``."""
        fields = self.decode(state)
        if fields["interest"] == "none":
            return f"{fields['segment']}, new visitor, step {fields['step']}"
        clicks = "1 click" if fields["engagement"] == 1 else "2+ clicks"
        return f"{fields['segment']}, likes {fields['interest']}, {clicks}, step {fields['step']}"

    def render(self) -> str | None:
        """The last transition as text in ``"ansi"`` mode; nothing otherwise."""
        return self._last if self.render_mode == "ansi" else None
