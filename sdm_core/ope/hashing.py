"""Hashes that every process and every pass over a log agree on: of event ids (cross-fitting
folds) and of integer keys (the Poisson bootstrap's weights).

>>> hash_ids(np.array(["e1", "e2"])).tolist() == hash_ids(np.array(["e2", "e1"]))[::-1].tolist()
True
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

U64Array = NDArray[np.uint64]

#: Multiplier of the polynomial hash of event ids (the 32-bit FNV prime).
_HASH_BASE = 0x01000193


def hash_ids(ids: NDArray[np.str_]) -> U64Array:
    """A 32-bit hash of each id, as ``uint64``: its code points ``c_j`` hashed as
    ``sum_j c_j B^j mod 2^32`` (one integer matrix-vector product). Unlike Python's ``hash`` it is
    the same in every process, and it does not depend on how wide an array's strings are
    (padding adds zeros), so a chunk of any width gives an id the same hash."""
    strings = np.ascontiguousarray(np.asarray(ids).astype(np.str_, copy=False))
    n, width = strings.shape[0], strings.dtype.itemsize // 4
    if not (n and width):
        return np.zeros(n, dtype=np.uint64)
    codes = strings.view(np.uint32).reshape(n, width)
    powers = np.cumprod(np.full(width, _HASH_BASE, dtype=np.uint32), dtype=np.uint32)
    hashed: U64Array = (codes @ powers).astype(np.uint64)  # wraps mod 2^32, as intended
    return hashed


def splitmix64(z: U64Array) -> U64Array:
    """SplitMix64's finaliser (Steele, Lea and Flood 2014), in place on ``z``: a bijection of
    64-bit words in which every output bit depends on every input bit; it maps 0 to 0."""
    z ^= z >> np.uint64(30)
    z *= np.uint64(0xBF58476D1CE4E5B9)
    z ^= z >> np.uint64(27)
    z *= np.uint64(0x94D049BB133111EB)
    z ^= z >> np.uint64(31)
    return z


def seeded(keys: U64Array, seed: int) -> U64Array:
    """``splitmix64(keys ^ splitmix64(seed))``, a new array: well-mixed words that change with
    the seed (seed 0 mixes the keys alone, since ``splitmix64(0) == 0``)."""
    seed_word = splitmix64(np.array([seed % 2**64], dtype=np.uint64))
    return splitmix64(np.asarray(keys, dtype=np.uint64) ^ seed_word)
