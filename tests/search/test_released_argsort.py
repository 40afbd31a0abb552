"""numpy 1.19's argsort (pipeline.search.released_argsort): hand-worked orders, numpy's own, and CPU independence."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import pipeline.search.released_argsort as ra
from pipeline.search.released_argsort import released_argsort, released_first, tie_classes
from tests.search.argsort_cases import digest, tie_heavy_arrays
from tests.search.cpu_probe import cpu_features, probe

ROOT = Path(__file__).resolve().parents[2]
# digest(np.argsort(a) for a in tie_heavy_arrays()) under numpy 1.24.4 on x86-64 (AVX2, no AVX-512): its
# default argsort was still numpy 1.19's aquicksort_double, with no SIMD kernel for argsort. The same
# digest comes from numpy 2.4 with NPY_DISABLE_CPU_FEATURES=X86_V3 (its scalar fallback is that sort).
NUMPY_1_24_DIGEST = "4d025a4a23be151af1bc99f709e2e2eb3ca7cbbbb4b228d9c321e0118a841fbe"

# A McIlroy "antiqsort" adversary for this introsort (64 values), with the values from 20 up merged in
# pairs: the quicksort exhausts its depth limit (2 * floor(log2 64) = 12) and heap-sorts the part at
# positions 26 .. 63, which holds equal values. ORDER_64 is numpy 1.24.4's np.argsort of it.
ADVERSARY_64 = [0, 38, 2, 38, 4, 37, 6, 37, 8, 36, 10, 36, 12, 35, 14, 35, 16, 34, 18, 34, 20, 33, 21, 33, 22, 23,
                42, 40, 41, 40, 39, 1, 3, 5, 7, 9, 11, 13, 15, 17, 19, 20, 21, 22, 32, 32, 31, 31, 30, 30, 29, 29,
                28, 28, 27, 27, 26, 26, 25, 25, 24, 24, 39, 23]
ORDER_64 = [0, 31, 2, 32, 4, 33, 6, 34, 8, 35, 10, 36, 12, 37, 14, 38, 16, 39, 18, 40, 20, 41, 22, 42, 24, 43, 25,
            63, 60, 61, 59, 58, 56, 57, 55, 54, 53, 52, 51, 50, 49, 48, 47, 46, 45, 44, 23, 21, 17, 19, 15, 13, 11,
            9, 7, 5, 1, 3, 62, 30, 29, 27, 28, 26]


def test_sixteen_values_or_fewer_are_insertion_sorted_so_stable():
    # hi - lo = 4 <= 15: no partition; the insertion sort moves a value left only past larger ones
    x = np.array([2.0, 1.0, 2.0, 1.0, 0.0])
    assert released_argsort(x).tolist() == [4, 1, 3, 0, 2]
    rng = np.random.default_rng(0)
    for _ in range(20):
        y = rng.integers(0, 3, size=16).astype(float)
        np.testing.assert_array_equal(released_argsort(y), np.argsort(y, kind="stable"))


def test_seventeen_values_take_one_partition_by_hand():
    # x = 1 0 1 0 ... 1 (17 values, x[i] = 1 for even i). idx = 0..16, lo = 0, hi = 16 (16 > 15: partition).
    # Median of three at 0, 8, 16: all 1, no swaps; pivot 1 (index 8), swapped with idx[15]: idx[8] = 15,
    # idx[15] = 8. Scans (i up while x < 1, j down while 1 < x, which never holds):
    #   i stops at 2 (x2 = 1), j at 14: swap -> idx[2] = 14, idx[14] = 2
    #   i at 4, j at 13: swap -> idx[4] = 13, idx[13] = 4;  i at 6, j at 12: idx[6] = 12, idx[12] = 6
    #   i passes 7, 8 (idx 15, x = 0), 9, stops at 10; j at 11: swap -> idx[10] = 11, idx[11] = 10
    #   i stops at 11 (idx 10, x = 1), j at 10: crossed. Pivot index to i: idx[11] = 8, idx[15] = 10.
    # idx = 0 1 14 3 13 5 12 7 15 9 11 | 8 | 6 4 2 10 16. i - lo = 11 >= hi - i = 5: push 0..10, go on with
    # 12..16 (five 1s, insertion sort keeps 6 4 2 10 16). Pop 0..10 (10 <= 15): insertion sort of the values
    # 1 0 1 0 0 0 1 0 0 0 0 keeps each value's order: 0s 1 3 13 5 7 15 9 11, then 1s 0 14 12.
    x = np.array([1.0, 0.0] * 8 + [1.0])
    expected = [1, 3, 13, 5, 7, 15, 9, 11, 0, 14, 12, 8, 6, 4, 2, 10, 16]
    assert released_argsort(x).tolist() == expected  # numpy 1.24.4's np.argsort(x) gives this too
    assert expected != np.argsort(x, kind="stable").tolist()


def test_heapsort_of_a_part_by_hand():
    # keys 1 0 1 0 1 at idx 0..4 as the heap a[1..5] = 0 1 2 3 4.
    # Build, top = 2: a[2] = 1 (key 0); children a[4] (0) < a[5] (1): j = 5; 0 < 1: a[2] = 4, a[5] = 1.
    #   top = 1: a[1] = 0 (key 1); children a[2] = 4 (1), a[3] = 2 (1): not <, j = 2; 1 < 1 no: stays.
    #   heap 0 4 2 3 1.
    # n = 5: item a[5] = 1 (0), a[5] = 0; sift from 1: j = 2 (a[2] = 4, a[3] = 2 equal), 0 < 1: a[1] = 4,
    #   i = 2, j = 4 = n: 0 < key(a[4] = 3) = 0 no: a[2] = 1.            heap 4 1 2 3 | 0
    # n = 4: item a[4] = 3 (0), a[4] = 4; j: key(a[2] = 1) 0 < key(a[3] = 2) 1: j = 3, 0 < 1: a[1] = 2,
    #   i = 3: a[3] = 3.                                                  heap 2 1 3 | 4 0
    # n = 3: item 3 (0), a[3] = 2; j = 2 (n = 2, one child): 0 < 0 no: a[1] = 3.   3 1 | 2 4 0
    # n = 2: item 1, a[2] = 3; a[1] = 1.                                           1 | 3 2 4 0
    idx = [0, 1, 2, 3, 4]
    ra._aheapsort([1, 0, 1, 0, 1], idx, 0, 5)
    assert idx == [1, 3, 2, 4, 0]


def test_the_depth_limit_hands_a_part_with_ties_to_heapsort(monkeypatch):
    calls = []
    heapsort = ra._aheapsort

    def spy(key, idx, lo, n):
        calls.append((lo, n, len({key[i] for i in idx[lo:lo + n]})))
        heapsort(key, idx, lo, n)

    monkeypatch.setattr(ra, "_aheapsort", spy)
    x = np.array(ADVERSARY_64, dtype=np.float64)
    assert released_argsort(x).tolist() == ORDER_64
    assert calls == [(26, 38, 20)]  # 38 values of 20 distinct ones
    assert ORDER_64 != np.argsort(x, kind="stable").tolist()


def test_it_sorts_with_nan_last():
    rng = np.random.default_rng(1)
    for n in (0, 1, 2, 17, 100, 600):
        x = rng.integers(0, 6, size=n).astype(float)
        x[x == 5] = np.nan
        x[x == 4] = -np.inf
        x[x == 0] = rng.choice([0.0, -0.0], size=int((x == 0).sum()))
        order = released_argsort(x)
        assert order.dtype == np.int64 and sorted(order.tolist()) == list(range(n))
        s = x[order]
        finite = s[~np.isnan(s)]
        assert (finite[1:] >= finite[:-1]).all() and np.isnan(s[len(finite):]).all()
    rows = rng.integers(0, 4, size=(5, 40)).astype(float)
    rows[1] = np.arange(40)  # a row without ties takes the stable order
    table = released_argsort(rows)
    for row, order in zip(rows, table):
        np.testing.assert_array_equal(order, released_argsort(row))
    with pytest.raises(ValueError, match="axis"):
        released_argsort(np.float64(1.0))


def test_tie_classes_compare_as_numpy_does():
    _, classes, tied = tie_classes(np.array([np.nan, 2.0, -0.0, 0.0, np.nan, 1.0]))
    assert classes.tolist() == [3, 2, 0, 0, 3, 1] and bool(tied)
    assert not tie_classes(np.array([3.0, np.nan, 1.0]))[2]


def test_numpy_1_24_gave_these_orders():
    arrays = tie_heavy_arrays()
    ours = [released_argsort(a) for a in arrays]
    assert digest(ours) == NUMPY_1_24_DIGEST
    # the equal values are really ordered by the introsort: almost none of these match a stable sort
    assert sum(not np.array_equal(o, np.argsort(a, kind="stable")) for o, a in zip(ours, arrays)) >= 50


def test_released_first_is_the_head_of_the_whole_order():
    rng = np.random.default_rng(2)
    for _ in range(300):
        n = int(rng.integers(1, 80))
        score = rng.integers(0, int(rng.integers(1, 3 * n + 2)), size=n).astype(float)
        allowed = rng.random(n) < rng.uniform(0.2, 1.0)
        full = released_argsort(score)
        for k in (1, 2, 5):
            assert released_first(score, allowed, k).tolist() == full[allowed[full]][:k].tolist()
    assert released_first(np.array([1.0, 0.0]), np.zeros(2, bool), 1).tolist() == []


def _other_cpus() -> list[str]:
    """NPY_DISABLE_CPU_FEATURES values that change numpy's sort kernels here: AVX2 off, and AVX-512 off if present."""
    on = {name for name, enabled in cpu_features().items() if enabled}
    settings = []
    avx512 = sorted(name for name in on if name.startswith("AVX512") or name == "X86_V4")
    if avx512:  # the AVX2 kernels instead of the AVX-512 ones
        settings.append(" ".join(avx512))
    avx2 = "X86_V3" if "X86_V3" in on else ("AVX2" if "AVX2" in on else None)
    if avx2:  # numpy's scalar sorts
        settings.append(" ".join([avx2, *avx512]))
    return settings


def test_the_search_gives_the_same_codes_on_every_cpu():
    settings = _other_cpus()
    if not settings:
        pytest.skip("no AVX2 or AVX-512 to switch off: numpy has one sort kernel here")
    runs = [probe()]
    for setting in settings:  # one process per setting: numpy reads the variable when it is imported
        env = {**os.environ, "NPY_DISABLE_CPU_FEATURES": setting}
        out = subprocess.run([sys.executable, "-m", "tests.search.cpu_probe"], cwd=ROOT, env=env,
                             capture_output=True, text=True, timeout=120, check=True)
        runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
    assert len({tuple(r["features"]) for r in runs}) == len(runs), "NPY_DISABLE_CPU_FEATURES changed nothing"
    first = runs[0]
    for r in runs:
        assert r["released_codes"] == first["released_codes"]
        assert r["default_codes"] == first["default_codes"]
        assert r["released_argsort"] == NUMPY_1_24_DIGEST
        if r["numpy_argsort"] == NUMPY_1_24_DIGEST:  # numpy's scalar introsort: the same search
            assert r["numpy_argsort_codes"] == r["released_codes"]
        else:  # a SIMD kernel, ordering ties its own way: the database is tie-heavy enough to show it
            assert r["numpy_argsort_codes"] != r["released_codes"]
