"""Dict contexts become the same vector in every process (feature hashing with a fixed seed)."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from app.errors import ProblemError
from app.featurize import context_vector
from app.policy_config import PolicyConfig
from sdm_core.features import hash_features

VISITOR: dict[str, float | int | bool | str] = {
    "age": 31,
    "country": "fr",
    "device": "mobile",
    "returning": True,
    "bias": 1,
}


def test_a_dict_hashes_to_the_same_vector_in_another_process() -> None:
    script = (
        "import json, sys; from sdm_core.features import hash_features; "
        "print(json.dumps(hash_features(json.loads(sys.argv[1]), 64).tolist()))"
    )
    other = subprocess.run(
        [sys.executable, "-c", script, json.dumps(VISITOR)],
        capture_output=True,
        text=True,
        check=True,
        env={"PYTHONHASHSEED": "123"},
    )
    assert json.loads(other.stdout) == hash_features(VISITOR, 64).tolist()


def test_hashing_puts_strings_as_one_hot_and_numbers_as_values() -> None:
    x = hash_features({"age": 31.0}, 1024)
    assert np.count_nonzero(x) == 1 and abs(x).max() == 31.0
    fr, us = hash_features({"country": "fr"}, 1024), hash_features({"country": "us"}, 1024)
    assert abs(fr).sum() == abs(us).sum() == 1.0 and not np.array_equal(fr, us)
    both = hash_features({"age": 31.0, "country": "fr"}, 1024)
    np.testing.assert_array_equal(both, x + fr)


def test_vectors_are_checked_against_the_policy_dimension() -> None:
    config = PolicyConfig(name="p", algorithm="linucb", arms=("a", "b"), context_dim=3)
    np.testing.assert_array_equal(context_vector([1.0, 2.0, 3.0], config), [1.0, 2.0, 3.0])
    assert context_vector([[1.0, 2.0, 3.0]] * 2, config).shape == (2, 3)  # type: ignore[union-attr]
    with pytest.raises(ProblemError) as error:
        context_vector([1.0, 2.0], config)
    assert error.value.field == "context" and error.value.status == 422
    free = PolicyConfig(name="q", algorithm="ucb", arms=("a",))
    assert context_vector({"anything": "goes"}, free) is None
