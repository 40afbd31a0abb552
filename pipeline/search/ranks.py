"""Ranks under a tie rule, the span of ranks equal values could take, and the order equal scores are taken in.

QPGesture adds ranks, not distances, so the rule that ranks equal distances decides many steps: Levenshtein
over 11 taps takes only 12 values, so among 512 codes most audio ranks are shared. 'min' and 'average'
give equal distances equal ranks, so the other term decides between them; 'argsort' is the released
argsort(argsort(x)) with numpy 1.19's default (unstable) sort, the version of the released run
(pipeline.search.released_argsort: numpy's own default argsort now depends on the CPU); 'stable' ranks
equal values by code id. Every other sort here is stable or orders values only (np.sort, searchsorted,
argmin: the first index), so no tie order but the released one's reaches the output.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.search.released_argsort import released_argsort, released_first


@dataclass
class Ranks:
    """Ranks along the last axis, and the smallest and largest rank any order of equal values could give."""

    value: np.ndarray  # float64, the rank the rule gives
    low: np.ndarray  # float64; for 'min' and 'average' the same array as value (no order is involved)
    high: np.ndarray


def _inverse(order: np.ndarray) -> np.ndarray:
    """The rank of each element given the sorting permutation (argsort of a permutation, without a sort)."""
    n = order.shape[-1]
    out = np.empty(order.shape, dtype=np.float64)
    if order.ndim == 1:
        out[order] = np.arange(n)
    else:
        np.put_along_axis(out, order, np.broadcast_to(np.arange(n, dtype=np.float64), order.shape), axis=-1)
    return out


def rank(x: np.ndarray, rule: str) -> Ranks:
    """Rank `x` along its last axis (0 = smallest) under `rule`: 'min' | 'average' | 'argsort' | 'stable'."""
    x = np.asarray(x, dtype=np.float64)
    if rule not in ("min", "average", "argsort", "stable"):
        raise ValueError(f"unknown tie rule {rule!r}")
    low, high = _bounds(x, need_high=rule != "min")
    if rule == "min":
        return Ranks(low, low, low)
    if rule == "average":
        mid = (low + high) / 2
        return Ranks(mid, mid, mid)
    # 'argsort': the released ranks, the order numpy 1.19's introsort gives equal values; 'stable': by index
    order = released_argsort(x) if rule == "argsort" else np.argsort(x, axis=-1, kind="stable")
    return Ranks(_inverse(order), low, high)


def _bounds(x: np.ndarray, need_high: bool = True) -> tuple[np.ndarray, np.ndarray | None]:
    """(smallest, largest) rank of each value: the first and last sorted position of its group of equals."""
    if x.ndim == 1:  # one step's pose term: two binary searches are cheaper than the group scan below
        ordered = np.sort(x)
        low = np.searchsorted(ordered, x, side="left").astype(np.float64)
        high = np.searchsorted(ordered, x, side="right") - 1.0 if need_high else None
        return low, high
    order = np.argsort(x, axis=-1, kind="stable")
    xs = np.take_along_axis(x, order, axis=-1)
    n = x.shape[-1]
    pos = np.broadcast_to(np.arange(n), x.shape)
    starts = np.ones(x.shape, dtype=bool)
    starts[..., 1:] = xs[..., 1:] != xs[..., :-1]  # inf == inf: codes without a position share the last ranks
    ends = np.ones(x.shape, dtype=bool)
    ends[..., :-1] = starts[..., 1:]
    low = np.maximum.accumulate(np.where(starts, pos, 0), axis=-1)
    high = np.flip(np.minimum.accumulate(np.flip(np.where(ends, pos, n - 1), axis=-1), axis=-1), axis=-1)
    out_low = np.empty(x.shape, dtype=np.float64)
    np.put_along_axis(out_low, order, low.astype(np.float64), axis=-1)
    if not need_high:
        return out_low, None
    out_high = np.empty(x.shape, dtype=np.float64)
    np.put_along_axis(out_high, order, high.astype(np.float64), axis=-1)
    return out_low, out_high


def best(score: np.ndarray, allowed: np.ndarray, pose: np.ndarray, rule: str, k: int = 1) -> np.ndarray:
    """Up to k allowed codes with the lowest `score`, in order; how equal scores are ordered depends on `rule`.

    'argsort': the released order, numpy 1.19's default argsort of the whole score array (codes not
    allowed are skipped afterwards, so the order of the others is the one the released code sees). 'stable':
    lower code id first. 'min' / 'average': the lower pose score (the smoother continuation), then the
    lower code id.
    """
    if rule == "argsort":
        return released_first(score, allowed, k)
    masked = np.where(allowed, score, np.inf)
    if k == 1:
        first = int(np.argmin(masked))
        if rule != "stable" and masked[first] != np.inf:
            equal = np.flatnonzero(masked == masked[first])
            if len(equal) > 1:
                first = int(equal[np.argmin(pose[equal])])
        return np.array([first]) if allowed[first] else np.array([], dtype=np.int64)
    idx = np.flatnonzero(allowed)
    keys = (score[idx],) if rule == "stable" else (pose[idx], score[idx])
    return idx[np.lexsort(keys)[:k]]  # lexsort is stable: the lower code id last of all
