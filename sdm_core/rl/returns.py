"""Credit for each step (notes §4.3-§4.4): whole returns, reward-to-go, n-step returns and GAE.

Every function takes arrays of ``T`` consecutive steps, shape ``(T,)`` for one environment or
``(T, N)`` for ``N`` environments stepped together (a rollout), with the conventions:

- ``terminated[t]``: step ``t`` ended its episode in a terminal state; nothing follows it;
- ``truncated[t]``: a time limit cut the episode after step ``t``; the state it reached still
  has a value;
- ``next_values[t]``: ``V(s_{t+1})``, the value of the observation step ``t`` reached (the final
  observation of a truncated episode, not the next episode's first). It is used wherever the
  sum stops but the episode does not end in a terminal state: at truncations and at the last
  row ``T - 1`` (the rollout stops mid-episode). ``None`` means no bootstrap (pure Monte Carlo,
  as REINFORCE without a critic).

A chain of rewards is cut after each ``terminated | truncated`` step and after the last row.

Example (one environment, ``gamma = 0.5``, an episode of two steps then one cut by the rollout):
    >>> import numpy as np
    >>> r = np.array([1.0, 2.0, 4.0])
    >>> term = np.array([False, True, False]); trunc = np.zeros(3, bool)
    >>> reward_to_go(r, term, trunc, gamma=0.5).tolist()
    [2.0, 2.0, 4.0]
    >>> whole_returns(r, term, trunc, gamma=0.5).tolist()
    [2.0, 2.0, 4.0]
    >>> reward_to_go(r, term, trunc, gamma=0.5, next_values=np.array([0, 0, 8.0])).tolist()
    [2.0, 2.0, 8.0]
"""

from __future__ import annotations

import numpy as np

from sdm_core.learner import BoolArray, FloatArray


def _cuts(terminated: BoolArray, truncated: BoolArray) -> BoolArray:
    """Where a chain of rewards stops: each episode end and the last row."""
    cut = np.logical_or(terminated, truncated)
    cut[-1] = True
    return cut


def _bootstrap(
    terminated: BoolArray, next_values: FloatArray | None, shape: tuple[int, ...]
) -> FloatArray:
    """``(1 - terminated) * V(s_{t+1})``: the value a cut chain continues with."""
    if next_values is None:
        return np.zeros(shape)
    if next_values.shape != shape:
        raise ValueError(f"next_values must have shape {shape}, got {next_values.shape}")
    bootstrap: FloatArray = np.where(terminated, 0.0, next_values)
    return bootstrap


def _check(rewards: FloatArray, *others: BoolArray) -> None:
    if rewards.ndim not in (1, 2) or len(rewards) == 0:
        raise ValueError(f"rewards must have shape (T,) or (T, N) with T >= 1, got {rewards.shape}")
    for other in others:
        if other.shape != rewards.shape:
            raise ValueError(
                f"flags must have the rewards' shape {rewards.shape}, got {other.shape}"
            )


def reward_to_go(
    rewards: FloatArray,
    terminated: BoolArray,
    truncated: BoolArray,
    gamma: float,
    next_values: FloatArray | None = None,
) -> FloatArray:
    """``R^gamma(tau_{t:T})``, the discounted sum of the rewards from step ``t`` to the end of its
    chain (notes §4.3), plus ``gamma^k V`` of where a non-terminal chain was cut::

        G_t = r_t + gamma * (G_{t+1}                        if the chain goes on
                             (1 - terminated_t) V(s_{t+1})  if it is cut after t)
    """
    _check(rewards, terminated, truncated)
    cut = _cuts(terminated, truncated)
    bootstrap = _bootstrap(terminated, next_values, rewards.shape)
    G = np.zeros(rewards.shape)
    following = np.zeros(rewards.shape[1:])
    for t in range(len(rewards) - 1, -1, -1):
        following = np.where(cut[t], bootstrap[t], following)
        G[t] = rewards[t] + gamma * following
        following = G[t]
    return G


def whole_returns(
    rewards: FloatArray,
    terminated: BoolArray,
    truncated: BoolArray,
    gamma: float,
    next_values: FloatArray | None = None,
) -> FloatArray:
    """``R^gamma(tau)`` of each step's whole trajectory, counted from its first row: the credit of
    Algorithm 4 (notes §4.2) before the reward-to-go refinement of §4.3. A trajectory starts at
    row 0 and after each cut."""
    G = reward_to_go(rewards, terminated, truncated, gamma, next_values)
    cut = _cuts(terminated, truncated)
    whole = G.copy()
    for t in range(1, len(G)):
        whole[t] = np.where(cut[t - 1], G[t], whole[t - 1])
    return whole


def gae(
    rewards: FloatArray,
    values: FloatArray,
    next_values: FloatArray,
    terminated: BoolArray,
    truncated: BoolArray,
    gamma: float,
    lam: float,
) -> FloatArray:
    """Generalized advantage estimation (notes §4.4.2; Schulman et al. 2015a, Eq. 16)::

        delta_t = r_t + gamma (1 - terminated_t) V(s_{t+1}) - V(s_t)   (the A^0 of §4.4.2)
        A_t     = delta_t + gamma lam A_{t+1}   (A_{t+1} = 0 after a cut)

    ``lam = 0`` gives the one-step TD advantage of A2C (§4.4.1), ``lam = 1`` the Monte Carlo
    advantage ``reward_to_go - V(s_t)``.
    """
    _check(rewards, terminated, truncated)
    if values.shape != rewards.shape:
        raise ValueError(f"values must have shape {rewards.shape}, got {values.shape}")
    if not 0.0 <= lam <= 1.0:
        raise ValueError(f"lam must be in [0, 1], got {lam}")
    cut = _cuts(terminated, truncated)
    delta = rewards + gamma * _bootstrap(terminated, next_values, rewards.shape) - values
    A = np.zeros(rewards.shape)
    following = np.zeros(rewards.shape[1:])
    for t in range(len(rewards) - 1, -1, -1):
        A[t] = delta[t] + gamma * lam * np.where(cut[t], 0.0, following)
        following = A[t]
    return A


def n_step_returns(
    rewards: FloatArray,
    next_values: FloatArray,
    terminated: BoolArray,
    truncated: BoolArray,
    gamma: float,
    n: int,
) -> FloatArray:
    """The n-step target ``sum_{k<m} gamma^k r_{t+k} + gamma^m V(s_{t+m})`` (notes §4.4.2, the
    ``A^{n-1} + V(s_t)`` there), with ``m = n`` or fewer steps where the chain is cut first (and
    no value after a terminal step)."""
    _check(rewards, terminated, truncated)
    if n < 1:
        raise ValueError(f"n must be at least 1, got {n}")
    T = len(rewards)
    cut = _cuts(terminated, truncated)
    bootstrap = _bootstrap(terminated, next_values, rewards.shape)
    G = np.zeros(rewards.shape)
    discount = 1.0
    alive = np.ones(rewards.shape, dtype=bool)  # the window of row t has not been cut yet
    for k in range(n):
        rows = np.minimum(np.arange(T) + k, T - 1)  # t + k, clamped where the window is dead
        G += np.where(alive, discount * rewards[rows], 0.0)
        last = alive & (cut[rows] | (k == n - 1))  # row t's window ends at t + k
        G += np.where(last, discount * gamma * bootstrap[rows], 0.0)
        alive &= ~last
        discount *= gamma
    return G
