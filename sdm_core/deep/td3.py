"""Twin delayed DDPG (notes §9.2.4, "Advanced tricks"; Fujimoto et al. 2018): DDPG's update
(:mod:`sdm_core.deep.ddpg`, Algorithm 18) with the three fixes of its overestimation::

    clipped double Q:         y = r + discount * min_{j=1,2} Q_phi_bar_j(s', a')
    target policy smoothing:  a' = clip(pi_theta_bar(s') + clip(N(0, sigma), -c, c), -1, 1)
    delayed updates:          the actor and the targets move every policy_delay = 2 critic steps

Both critics regress on the same ``y``; the actor ascends ``Q_phi_1(s, pi_theta(s))``. Defaults
are the paper's and SB3's (``sigma = 0.2``, ``c = 0.5``); :data:`PENDULUM` holds
rl-baselines3-zoo's Pendulum-v1 settings.
"""

from __future__ import annotations

from dataclasses import dataclass

from sdm_core.deep import ddpg
from sdm_core.deep.common import Progress, torch_threads
from sdm_core.deep.off_policy import OffPolicyResult
from sdm_core.rl.vec_env import EnvSource


@dataclass
class Config(ddpg.Config):
    """TD3 hyperparameters: DDPG's with the three tricks on."""

    n_critics: int = 2
    policy_delay: int = 2
    target_policy_noise: float = 0.2
    target_noise_clip: float = 0.5


#: rl-baselines3-zoo's TD3 settings for Pendulum-v1 (hyperparams/td3.yml), for 20k steps.
PENDULUM = Config(
    gamma=0.98,
    buffer_size=200_000,
    learning_starts=10_000,
    action_noise=0.1,
    learning_rate=1e-3,
    hidden_sizes=(400, 300),
)


def train(
    env: EnvSource,
    config: Config | None = None,
    steps: int = 100_000,
    seed: int = 0,
    progress: Progress | None = None,
) -> OffPolicyResult:
    """Train TD3 for ``steps`` environment steps."""
    config = config or Config()
    with torch_threads(1):
        return ddpg.train_deterministic("td3", env, config, steps, seed, progress)
