"""Tie-heavy float64 arrays for checking numpy 1.19's argsort order, made without numpy's random generators.

A 64-bit linear congruential generator in Python ints makes the same arrays under any numpy version, so
the permutations numpy's own introsort gave them (numpy 1.24.4, whose default argsort
still ran numpy 1.19's aquicksort_double, on x86-64; its SHA-256 is in test_released_argsort.py) can be
compared with ours by a hash. This module needs numpy only, so an old numpy can import it too.
"""
from __future__ import annotations

import hashlib

import numpy as np

SIZES = (17, 18, 31, 33, 64, 100, 257, 512, 513, 1000, 2048)
CLASSES = (2, 3, 12, 40)


def _lcg(seed: int):
    state = seed
    while True:
        state = (6364136223846793005 * state + 1442695040888963407) % (1 << 64)
        yield state >> 33


def tie_heavy_arrays() -> list[np.ndarray]:
    """One array per (size, number of distinct values), and one more per size with NaN, inf and -0.0."""
    draw = _lcg(20240519)
    out = []
    for n in SIZES:
        for k in CLASSES:
            out.append(np.array([next(draw) % k for _ in range(n)], dtype=np.float64))
        special = np.array([next(draw) % 5 for _ in range(n)], dtype=np.float64)
        special[special == 4] = np.nan
        special[special == 3] = np.inf
        special[special == 0] = -0.0
        special[::7] = 0.0  # 0.0 and -0.0 are equal
        out.append(special)
    return out


def digest(orders: list[np.ndarray]) -> str:
    """SHA-256 of the permutations, as little-endian int64."""
    h = hashlib.sha256()
    for o in orders:
        h.update(np.asarray(o, dtype="<i8").tobytes())
    return h.hexdigest()


if __name__ == "__main__":  # run under the old numpy: prints its argsort's digest
    print(np.__version__, digest([np.argsort(a) for a in tie_heavy_arrays()]))
