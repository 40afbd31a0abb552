"""numpy 1.19's default argsort, written here: the order QPGesture's released run gave equal values.

The released search ranks by `x.argsort().argsort()` and takes codes in `np.argsort(score)` order, with
numpy's default sort, and its README pins numpy 1.19.5. For float64 that sort is `aquicksort_double` of
numpy/core/src/npysort/quicksort.c.src (numpy 1.19.x), an introsort; its heapsort fallback is
`aheapsort_double` of heapsort.c.src and its depth limit uses `npy_get_msb` of npy_sort.h. This module
follows that algorithm step by step (written from its description and source, not copied):

- `cdepth = 2 * floor(log2(n))`. While a part holds more than 16 values (`hi - lo > 15`): median of three
  with the indices at lo, mid = lo + (hi - lo) // 2 and hi, in that order (mid<lo: swap; hi<mid: swap;
  mid<lo: swap); the pivot value is the one at mid, whose index is swapped to hi - 1; i scans up from
  lo + 1 while its value is below the pivot, j down from hi - 2 while the pivot is below its value, the
  two swap until they cross, and the pivot's index is swapped to i. The larger side is pushed on a stack
  with the depth left (`--cdepth`), the loop goes on with the smaller side (whose depth is not checked).
- A part of at most 16 values is finished by a (stable) insertion sort; a part popped from the stack with
  a depth below 0 is heap-sorted instead (1-based sift-down heap, built from n // 2 down to 1).
- "Below" is DOUBLE_LT: `a < b or (b is NaN and a is not)`: NaN sorts last and NaNs are equal, -0.0 equals
  0.0. The released arrays are all float64 (Levenshtein ints and L2 / cosine floats mixed with Python
  floats such as 1e3 and inf; int64 ranks plus float64 rarity terms), so one comparison serves them all.

numpy >= 2.0 sends the default argsort to SIMD kernels (x86-simd-sort: AVX2, AVX-512) whose order among
equal values differs between kernels, so `np.argsort` cannot stand for the released order: it changes
with the CPU and with NPY_DISABLE_CPU_FEATURES.

How it runs, and why. The algorithm only compares, so it runs on each value's tie class (an int, 0 for
the smallest class; every NaN one class, after all others) taken from one vectorised stable argsort, in
plain Python on lists. Without equal values any correct sort gives the one sorted order, so rows without
ties take numpy's stable argsort (two NaNs count as a tie); `released_first` likewise sorts the whole
array only when equal values reach the head it returns. Measured: one tie-heavy 512-value row takes
~0.26 ms, and a one-minute released search (120 steps, 512 codes: ~240 tie-heavy audio and text rank
rows) ~70 ms more than with numpy's own argsort; the default search never comes here. numba runs a row
in ~11 us, but importing it and loading its cached kernel costs ~1.7 s per process, far more than these
sorts, so plain loops it is. Checked against numpy 1.24.4's argsort (a numpy whose default
argsort was still this algorithm, with no SIMD kernel) on tie-heavy, NaN and adversarial arrays, and
against numpy 2.4 with NPY_DISABLE_CPU_FEATURES=X86_V3 (whose scalar fallback is this sort): identical.
"""
from __future__ import annotations

import numpy as np

# Names this order in a generation's params (so a generation id made under the CPU-dependent numpy order
# before this module existed never names an output of this one).
ORDER_NAME = "numpy-1.19-introsort"
# numpy's SMALL_QUICKSORT: a part with hi - lo above this is partitioned, one at most this long is
# insertion-sorted (so a part of 16 values or fewer)
SMALL_QUICKSORT = 15


def tie_classes(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(stable order, tie class of each value, whether each row has a tie) along the last axis of float64 x.

    Classes count up from 0 in sorted order, so comparing classes with `<` is numpy's DOUBLE_LT on the
    values: NaNs (sorted last by numpy) share one class, and -0.0 and 0.0 share one.
    """
    x = np.asarray(x, dtype=np.float64)
    order = np.argsort(x, axis=-1, kind="stable")
    xs = np.take_along_axis(x, order, axis=-1)
    nan = np.isnan(xs)
    same = (xs[..., 1:] == xs[..., :-1]) | (nan[..., 1:] & nan[..., :-1])
    starts = np.ones(x.shape, dtype=np.int64)
    starts[..., 1:] = ~same
    classes = np.empty(x.shape, dtype=np.int64)
    np.put_along_axis(classes, order, np.cumsum(starts, axis=-1) - 1, axis=-1)
    return order, classes, same.any(axis=-1)


def _sift_down(key: list[int], idx: list[int], b: int, i: int, n: int, item: int) -> None:
    """Put `item` at a[i] of the 1-based max-heap a[1..n] (a[k] is idx[b + k]), moving larger children up."""
    k, j = key[item], i << 1
    while j <= n:
        if j < n and key[idx[b + j]] < key[idx[b + j + 1]]:
            j += 1
        if k < key[idx[b + j]]:
            idx[b + i] = idx[b + j]
            i, j = j, j + j
        else:
            break
    idx[b + i] = item


def _aheapsort(key: list[int], idx: list[int], lo: int, n: int) -> None:
    """Heap-sort idx[lo:lo + n] by key, as aheapsort_double: a 1-based max-heap a[1..n] = idx[lo..lo+n-1]."""
    b = lo - 1  # a[k] is idx[b + k]
    for top in range(n >> 1, 0, -1):  # build: sift a[top] down, top = n // 2 .. 1
        _sift_down(key, idx, b, top, n, idx[b + top])
    while n > 1:  # take the root to a[n], sift the old a[n] down from the root of a[1..n-1]
        item = idx[b + n]
        idx[b + n] = idx[b + 1]
        n -= 1
        _sift_down(key, idx, b, 1, n, item)


def _aquicksort(key: list[int]) -> list[int]:
    """The permutation aquicksort_double gives values whose tie classes are `key`."""
    n = len(key)
    idx = list(range(n))
    stack: list[tuple[int, int, int]] = []  # (lo, hi, depth left) of the larger parts
    lo, hi = 0, n - 1
    depth = 2 * (n.bit_length() - 1) if n else 0  # npy_get_msb(n) * 2
    while True:
        if depth < 0:
            _aheapsort(key, idx, lo, hi - lo + 1)
        else:
            while hi - lo > SMALL_QUICKSORT:
                mid = lo + ((hi - lo) >> 1)
                first, middle, last = idx[lo], idx[mid], idx[hi]
                if key[middle] < key[first]:
                    first, middle = middle, first
                if key[last] < key[middle]:
                    middle, last = last, middle
                if key[middle] < key[first]:
                    first, middle = middle, first
                idx[lo], idx[hi] = first, last
                pivot = key[middle]
                j = hi - 1
                idx[mid], idx[j] = idx[j], middle  # the pivot's index waits at hi - 1
                i = lo
                while True:
                    i += 1
                    while key[idx[i]] < pivot:
                        i += 1
                    j -= 1
                    while pivot < key[idx[j]]:
                        j -= 1
                    if i >= j:
                        break
                    idx[i], idx[j] = idx[j], idx[i]
                idx[i], idx[hi - 1] = idx[hi - 1], idx[i]
                depth -= 1
                if i - lo < hi - i:  # push the larger part, go on with the smaller one
                    stack.append((i + 1, hi, depth))
                    hi = i - 1
                else:
                    stack.append((lo, i - 1, depth))
                    lo = i + 1
            for p in range(lo + 1, hi + 1):  # insertion sort: equal values keep their order
                item = idx[p]
                k = key[item]
                q = p
                while q > lo and k < key[idx[q - 1]]:
                    idx[q] = idx[q - 1]
                    q -= 1
                idx[q] = item
        if not stack:
            return idx
        lo, hi, depth = stack.pop()


def released_argsort(x: np.ndarray) -> np.ndarray:
    """numpy 1.19's `np.argsort(x)` (default kind, last axis) of float64 x, as int64; the same on every CPU."""
    x = np.asarray(x, dtype=np.float64)
    if x.ndim == 0:
        raise ValueError("released_argsort needs at least one axis")
    order, classes, tied = tie_classes(x)
    if not tied.any():
        return order
    rows_order = order.reshape(-1, x.shape[-1])
    rows_classes = classes.reshape(-1, x.shape[-1])
    for r in np.flatnonzero(tied.reshape(-1)):  # rows without ties keep the stable order: the only one
        rows_order[r] = _aquicksort(rows_classes[r].tolist())
    return order


def released_first(score: np.ndarray, allowed: np.ndarray, k: int) -> np.ndarray:
    """The first k allowed indices of `released_argsort(score)` (1-D), as the released code takes codes.

    The whole array is sorted, allowed or not, as the released code sorts it and skips afterwards. Where
    no equal values reach the first k allowed places (the k + 1 smallest allowed values all differ, or
    all allowed values do when there are at most k), every sort gives them in one order and the stable
    one is taken.
    """
    score = np.asarray(score, dtype=np.float64)
    idx = np.flatnonzero(allowed)
    if len(idx) == 0 or k <= 0:
        return np.array([], dtype=np.int64)
    vals = score[idx]
    m = min(k + 1, len(vals))
    if not np.isnan(vals).any():  # (with NaN the whole sort decides)
        head = np.argpartition(vals, m - 1)[:m] if m < len(vals) else np.arange(m)  # the m smallest
        head = head[np.argsort(vals[head], kind="stable")]
        if (vals[head[1:]] > vals[head[:-1]]).all():
            return idx[head[:k]]
    full = released_argsort(score)
    return full[np.asarray(allowed, dtype=bool)[full]][:k]
