"""Trust region policy optimization (notes §4.6.3, Eq. 18; Schulman et al. 2015b).

Each update solves, on a rollout of ``pi_old``::

    max_d  J-hat(theta, d) = E[ pi_{theta + d}(a|s) / pi_old(a|s) A(s, a) ]
    s.t.   E_s[ D_KL(pi_old(. | s) || pi_{theta + d}(. | s)) ] <= epsilon              (Eq. 18)

by the natural step of NPG (§4.6.2: ``d = beta F^{-1} g``, ``beta`` initialized to
``sqrt(2 epsilon / g^T F^{-1} g)``) followed by the backtracking line search of §4.6.3: ``beta``
shrinks by ``backtrack_factor`` until the step both keeps the mean KL within ``epsilon`` and
improves ``J-hat``; if no step of ``max_backtracks`` does, ``theta`` stays. Every accepted update
thus satisfies the constraint and improves the surrogate, measured on the batch, not
approximated. The rest of the loop (GAE, critic regression) is NPG's
(:func:`sdm_core.deep.npg.train_natural`).

Defaults: Schulman et al. (2015b) for the step (``epsilon = 0.01``, CG damping 0.1) with SB3's
line search (factor 0.8, 10 steps) and critic settings.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch

from sdm_core.deep import npg
from sdm_core.deep.common import Progress, TrainResult, check_positive, torch_threads
from sdm_core.deep.natural import set_flat
from sdm_core.deep.npg import PolicyUpdate, Surrogate, natural_step_of, policy_parameters
from sdm_core.rl.vec_env import EnvSource


@dataclass
class Config(npg.Config):
    """TRPO hyperparameters: NPG's and the line search's."""

    cg_iterations: int = 15
    backtrack_factor: float = 0.8
    max_backtracks: int = 10

    def __post_init__(self) -> None:
        super().__post_init__()
        check_positive(self, "max_backtracks")
        if not 0.0 < self.backtrack_factor < 1.0:
            raise ValueError(f"backtrack_factor must be in (0, 1), got {self.backtrack_factor}")


def trust_region_step(surrogate: Surrogate, config: npg.Config) -> PolicyUpdate:
    """The natural step, shrunk until it satisfies the KL bound and improves ``J-hat``."""
    assert isinstance(config, Config)
    params = policy_parameters(surrogate.actor)
    step, theta_old, L_old = natural_step_of(surrogate, config)
    fraction = 1.0
    for _ in range(config.max_backtracks):
        set_flat(params, theta_old + fraction * step.full_step)
        with torch.no_grad():
            L_new, kl = surrogate.value_and_kl()
        if float(kl) <= config.max_kl and float(L_new) > L_old:
            return PolicyUpdate(
                kl=float(kl),
                improvement=float(L_new) - L_old,
                accepted=True,
                step_fraction=fraction,
            )
        fraction *= config.backtrack_factor
    set_flat(params, theta_old)  # no step passed: keep pi_old
    return PolicyUpdate(kl=0.0, improvement=0.0, accepted=False, step_fraction=0.0)


def train(
    env: EnvSource,
    config: Config | None = None,
    steps: int = 100_000,
    seed: int = 0,
    progress: Progress | None = None,
) -> TrainResult:
    """Train TRPO for ``steps`` environment steps (rounded up to whole rollouts)."""
    config = config or Config()
    with torch_threads(1):
        return npg.train_natural("trpo", trust_region_step, env, config, steps, seed, progress)
