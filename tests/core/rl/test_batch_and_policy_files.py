"""The one experience format and the saved-policy format: shape checks, npz round trips without
pickle, and a saved MLP policy answering the decision API of every sdm policy without torch."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from sdm_core.learner import sample_index
from sdm_core.policies import ALGORITHMS, policy_from_dict
from sdm_core.rl.batch import Transitions
from sdm_core.rl.mlp_policy import (
    MLP,
    CategoricalMLPPolicy,
    load_policy,
    read_policy_files,
    save_policy,
)
from sdm_core.rl.normalization import ObsNormalizer
from sdm_core.rl.spaces import ActionSpec, ObsEncoding


def batch(n: int = 5) -> Transitions:
    rng = np.random.default_rng(0)
    done = np.zeros(n, bool)
    done[2] = True
    return Transitions(
        obs=rng.normal(size=(n, 3)),
        actions=rng.integers(2, size=n),
        rewards=rng.normal(size=n),
        next_obs=rng.normal(size=(n, 3)),
        terminated=done,
        truncated=np.zeros(n, bool),
    )


def test_transitions_round_trip_through_npz(tmp_path: Path) -> None:
    original = batch()
    loaded = Transitions.load(original.save(tmp_path / "batch.npz"))
    for name in ("obs", "actions", "rewards", "next_obs", "terminated", "truncated"):
        np.testing.assert_array_equal(getattr(loaded, name), getattr(original, name))
    assert [len(e) for e in loaded.episodes()] == [3, 2]


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"rewards": np.zeros(4)}, "one row per step"),
        ({"next_obs": np.zeros((5, 2))}, "same shape"),
        ({"rewards": np.array([0, 0, np.nan, 0, 0])}, "finite"),
        ({"actions": np.zeros((5, 2, 2))}, "actions must be"),
    ],
)
def test_transitions_reject_inconsistent_arrays(
    change: dict[str, np.ndarray], message: str
) -> None:
    b = batch()
    fields = {
        n: getattr(b, n)
        for n in ("obs", "actions", "rewards", "next_obs", "terminated", "truncated")
    }
    with pytest.raises(ValueError, match=message):
        Transitions(**{**fields, **change})


def test_loading_refuses_pickled_object_arrays(tmp_path: Path) -> None:
    path = tmp_path / "evil.npz"
    b = batch()
    np.savez(
        path,
        obs=np.array([object()] * 5, dtype=object),
        actions=b.actions,
        rewards=b.rewards,
        next_obs=b.next_obs,
        terminated=b.terminated,
        truncated=b.truncated,
    )
    with pytest.raises(ValueError, match="pickle"):
        Transitions.load(path)


def small_policy(tmp_path: Path, n_states: int = 6, n_actions: int = 3) -> Path:
    """A one-hot, one-hidden-layer policy saved as a trained one would be."""
    rng = np.random.default_rng(1)
    net = MLP(
        [
            rng.normal(size=(4, n_states)).astype(np.float32),
            rng.normal(size=(n_actions, 4)).astype(np.float32),
        ],
        [rng.normal(size=4).astype(np.float32), rng.normal(size=n_actions).astype(np.float32)],
    )
    return save_policy(
        tmp_path / "policy",
        algorithm="ppo",
        env="custom",
        encoding=ObsEncoding("one_hot", n_states),
        action_spec=ActionSpec("discrete", n_actions),
        hidden_sizes=[4],
        activation="tanh",
        normalizer=ObsNormalizer(n_states, enabled=False),
        arrays=net.arrays("actor"),
        config={"gamma": 0.99},
    )


def test_a_saved_policy_answers_the_decision_api(tmp_path: Path) -> None:
    policy = load_policy(small_policy(tmp_path), exploration=0.1)
    assert isinstance(policy, CategoricalMLPPolicy)
    p = policy.probabilities(2)
    assert p.shape == (3,) and p.sum() == pytest.approx(1.0) and p.min() >= 0.1 / 3
    masked = policy.probabilities(2, eligible=[True, False, True])
    assert masked[1] == 0.0 and masked.sum() == pytest.approx(1.0)
    eligible = np.ones((6, 3), bool)
    eligible[0, 0] = False
    rows = policy.batch_probabilities(np.arange(6), eligible)
    for s in range(6):
        np.testing.assert_allclose(rows[s], policy.probabilities(s, eligible[s]), atol=1e-12)
    decision = policy.select(4, np.random.default_rng(3))
    assert decision.propensity == pytest.approx(policy.probabilities(4)[decision.arm])
    assert decision.arm == sample_index(policy.probabilities(4), np.random.default_rng(3))


def test_to_dict_survives_json_and_rebuilds_the_same_policy(tmp_path: Path) -> None:
    policy = load_policy(small_policy(tmp_path))
    assert isinstance(policy, CategoricalMLPPolicy)
    data = json.loads(json.dumps(policy.to_dict()))
    rebuilt = policy_from_dict(data)  # the registry knows trained policies, as any loader needs
    assert "mlp_categorical" not in ALGORITHMS  # but never offers them to learn online
    eligible = np.ones((6, 3), bool)
    np.testing.assert_array_equal(
        rebuilt.batch_probabilities(np.arange(6), eligible),
        policy.batch_probabilities(np.arange(6), eligible),
    )


def test_bad_observations_and_newer_formats_get_clear_errors(tmp_path: Path) -> None:
    path = small_policy(tmp_path)
    policy = load_policy(path)
    assert isinstance(policy, CategoricalMLPPolicy)
    with pytest.raises(ValueError, match=r"state ids in \[0, 6\)"):
        policy.probabilities(6)
    description = json.loads((path / "policy.json").read_text())
    description["format_version"] = 99
    (path / "policy.json").write_text(json.dumps(description))
    with pytest.raises(ValueError, match="upgrade sdm"):
        read_policy_files(path)


def test_sdm_core_the_rl_core_and_the_service_work_without_torch(tmp_path: Path) -> None:
    """torch is made unimportable; the library, the RL core, a saved policy and the service's
    app still import and run."""
    path = small_policy(tmp_path)
    code = f"""
import importlib.abc, sys

class NoTorch(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path, target=None):
        if name.partition(".")[0] == "torch":
            raise ModuleNotFoundError("No module named " + name, name=name)

sys.meta_path.insert(0, NoTorch())  # any import of torch now fails, as where it is missing
import sdm_core, sdm_core.rl.batch, sdm_core.rl.returns, sdm_core.rl.rollout
import sdm_core.rl.vec_env, sdm_core.rl.evaluation, sdm_core.rl.algorithms, sdm_core.rl.cli
import sdm_core.rl.mlp_policy
from sdm_core.rl.mlp_policy import load_policy
policy = load_policy({str(path)!r})
assert isinstance(policy, sdm_core.rl.mlp_policy.CategoricalMLPPolicy)
assert abs(policy.probabilities(1).sum() - 1) < 1e-9
import app.main
assert "torch" not in sys.modules
try:
    sdm_core.rl.algorithms.load("ppo")
except ImportError as error:
    assert "sdm[deep]" in str(error), error
print("ok")
"""
    result = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, check=False
    )
    assert result.returncode == 0, result.stderr
    assert result.stdout.strip() == "ok"
