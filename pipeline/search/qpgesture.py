"""QPGesture's quantization-based motion-matching search (Algorithm 1), vectorised.

The search walks the query in steps of `step_codes` gesture codes. At each step every code of
the codebook gets three scores: a pose rank (L2 between code signatures, against the last
emitted code, plus a rarity penalty), an audio rank (Levenshtein distance between 11-tap
vq-wav2vec-style unit strings, best database position per code) and a text rank (cosine
distance between context embeddings, best database position per code). The minimum of
pose + audio and of pose + text give an audio and a text candidate (a database position with
its `step_codes`-code continuation); phase guidance picks the one that joins the previous
output more smoothly.

The audio and text terms do not depend on earlier choices, so they are computed for all
steps at once (one rapidfuzz Levenshtein matrix, one matrix product); only the pose term and
phase guidance run step by step, over `n_codes`-sized arrays.

Where this follows QPGesture's released code (GestureKNN.py, CodeKNN) and where it differs. Each
difference is one SearchOptions field, with the released behaviour one value away;
`SearchOptions.released()` sets them all (tests/search/test_released.py checks it against a port of
the released loop):
- Taps: offsets int(i * 398 / 30), i = -5..5 (0, +-13, +-26, +-39, +-53, +-66), zero padded,
  symbol g0 * 320 + g1 ("combine" mode), as in load_db_codebook / wavvq_distances. Same.
- Pose term: rank(L2) + 0.05 * rank(1 - frequency), not re-ranked, as the released code adds
  the two ranks. Same.
- Ties (`tie_rank`): Levenshtein over 11 taps takes 12 values, so most audio ranks are ties. Default
  'min': equal distances share the smallest rank, so the other term decides between them ('average':
  their mean rank). The released code ranks by argsort(argsort(x)) with numpy's default (unstable)
  sort: 'argsort', which runs numpy 1.19's introsort as written out in pipeline.search.released_argsort
  (the released run's numpy; numpy's own default argsort now orders equal values by whichever SIMD
  kernel the CPU has). 'stable' ranks equal values by code id (our earlier default; it favours low ids).
  The rule applies to the pose, audio, text and rarity ranks. Equal combined scores: under 'min' /
  'average' the lower pose score (the smoother continuation), then the lower code id; under 'argsort'
  the first in numpy 1.19's default argsort of the combined scores (released); under 'stable' the lower
  id. No other sort's order of equal values reaches the output: the rest are stable (position index,
  lexsort) or order values only (np.unique, np.sort, argmin's first index).
  Per code the best database position is the first in database order (window, then position) among
  equal distances, as the released strict `<` scan does. SearchResult.audio_tied / text_tied /
  step_tied say where a tie rule decided (pipeline.search.ties).
- Previous code (`previous_code`): excluded outright here (chosen only when no other code has a
  usable database position); the released code ranks it last (L2 = inf) and it can still win:
  'ranked_last'.
- First step (`first_step`): here there is no previous code: the L2 rank is 0 for every code, the
  rarity penalty still applies, phase guidance is skipped and the candidate with the smaller combined
  score is emitted (ties: audio); `step_choice` says 'first'. Released ('random_seed'): a random
  database window and unit j in [0, 390), code j // 30 and phase frames j .. j + 7 stand in for a
  previous output (a draw with fewer than 5 such frames, where the released code fails, is redrawn);
  numpy.random.RandomState(seed), as the released script seeds numpy's global generator (123456).
- Step grid (`step_grid`): one global grid q = 0, 4, 8, ... over the whole query here; the released
  code restarts it in every 4 s query window, 8 steps of 4 codes with the last cut to 2
  ('per_window'). The previous code and phase carry over into the next window either way.
- Short queries and the tail (`tail`): kept here (the last window is padded, a partial last step emits
  the codes still needed); the released code searches whole 4 s windows only ('drop': the tail is not
  generated, a query under 4 s is refused).
- Phase lookup (`phase_index`): here both candidates use their true frames 8p .. 8p + 31. The released
  code reads a text candidate's phase at int(8p / 398 * 240), about 0.6x its frame (a frame index
  treated as a unit index), and an audio candidate found at unit u = int(p * 398 / 30) at
  int(u / 398 * 240), 8p - 1 for most p: 'released'. Either way the previous output's phase is the
  last frames of the emitted candidate's 8 * step_codes frames from where its phase was read.
- Ablations: 'audio_only' and 'text_only' take the two best codes by pose + audio (or pose + text) and
  phase guidance picks between their continuations, as the released 'w/o text' / 'w/o audio'
  (`use_phase=False` emits the best one). A 'full' search without query text runs exactly that
  audio-only search and says so (SearchResult.ran_as = 'audio_only').
- No-phase baseline (`no_phase_rule`): here 'no_phase' emits the audio or the text candidate, whichever
  has the smaller combined score (ties: audio), which is deterministic. The released code takes the code
  minimising pose + audio + text and flips a coin between its audio and its text continuation ('coin',
  drawn from the same generator as the seed).
- Audio: the released code reads WavLM features by default; here it is always the units.
- Codes without a usable database position rank last and are never chosen (the released code would
  emit nothing for them). Where the selection rule would have put one first (or in the top 2 that phase
  picks from), the step says so: SearchResult.skipped_unpositioned, where the released code fails.

Exactness: the Levenshtein distances are integers. Text similarities are screened in float32
and every position within `_TEXT_SCREEN_TOL` of its code's best is recomputed in float64, so
the per-code best and the ranks are those of float64 cosine distances (float32 rounding alone
would swap near-equal codes). All float distances (pose L2, text cosine, phase junction) are
then rounded to a 2**-30 grid (`snap`) before they are compared, so summation-order noise of a
few ulps cannot split equal contexts or signatures: equal values tie, and ties follow the tie rule.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

try:  # rapidfuzz's bit-parallel Levenshtein is ~10x faster than the numpy DP fallback
    from rapidfuzz import process as _rf_process
    from rapidfuzz.distance import Levenshtein as _rf_levenshtein
except ImportError:  # pragma: no cover - exercised only where rapidfuzz is missing
    _rf_process = None
    _rf_levenshtein = None

from pipeline.contract import CODES_PER_WINDOW, N_TAPS, UNITS_PER_GROUP
from pipeline.search.data import PHASE_VALUES, MatchingDatabase, SearchQuery, SearchResult, normalise_rows
from pipeline.search.options import MODES, TIE_RULES, SearchOptions
from pipeline.search.ranks import Ranks, best, rank
from pipeline.search.steps import (
    JUNCTION_LONG,
    JUNCTION_SHORT,
    Seed,
    continuation_tail,
    phase_start,
    released_seed,
    step_grid,
)
from pipeline.search.taps import positions_per_window, query_taps
from pipeline.search.ties import decided_by_tie

__all__ = [
    "MODES", "PHASE_VALUES", "TIE_RULES", "MatchingDatabase", "SearchOptions", "SearchQuery", "SearchResult",
    "database_taps", "levenshtein_matrix", "normalise_rows", "positions_per_window", "query_taps", "search", "snap",
]

N_SYMBOLS = UNITS_PER_GROUP * UNITS_PER_GROUP

# float32 dot products of unit vectors of 384 values are off by at most ~384 * 2**-24 ~ 2.3e-5;
# anything this close to a code's best is recomputed in float64.
_TEXT_SCREEN_TOL = 1e-4
# Elements per (steps x positions) block, bounding the temporary matrices at 16x database size.
_BLOCK_ELEMENTS = 1 << 23
# Database text rows per matrix product: big blocks keep sgemm efficient (small ones cost ~40%).
_TEXT_ROWS_PER_MATMUL = 1 << 18
# Symbols below this are relabelled through a lookup table (unit symbols stop at 320 * 320).
_LUT_LIMIT = 1 << 22
# rapidfuzz threads; 1 is as fast as 2 on a busy 2-core machine and leaves BLAS its cores.
_RAPIDFUZZ_WORKERS = 1
# Float distances are compared on a 2**-30 grid, so that float64 rounding noise (different
# summation orders) cannot reorder equal contexts or signatures; far finer than any real gap.
_GRID = float(2 ** 30)


# ---------------------------------------------------------------------------------------------
# Taps


def database_taps(db: MatchingDatabase, step_codes: int = 4) -> np.ndarray:
    """(W * n_pos, 11) int32 tap symbols of every database position a search scans, row w * n_pos + p."""
    return db.position_taps[:, :positions_per_window(step_codes)].reshape(-1, N_TAPS)


# ---------------------------------------------------------------------------------------------
# Levenshtein


def _as_strings(symbols: np.ndarray) -> list[str]:
    # One code point per symbol; numpy's U dtype strips trailing NULs, so symbols must be >= 1.
    s = np.ascontiguousarray(symbols, dtype="<u4")
    return s.view(f"<U{s.shape[1]}").ravel().tolist()


def _remap(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Relabel symbols 1..m by `a`'s alphabet; every `b` symbol absent from `a` becomes m + 1."""
    # Only equality between an `a` symbol and a `b` symbol matters, so the symbols `a` lacks can
    # share one code point: strings stay short-alphabet (faster in rapidfuzz) and NUL-free.
    alphabet, a_idx = np.unique(a, return_inverse=True)
    a_map = a_idx.reshape(a.shape) + 1
    lo, hi = int(min(a.min(), b.min())), int(max(a.max(), b.max()))
    if lo >= 0 and hi < _LUT_LIMIT:  # unit symbols: a table lookup beats a binary search
        lut = np.full(hi + 1, len(alphabet) + 1, dtype=np.int64)
        lut[alphabet] = np.arange(1, len(alphabet) + 1)
        return a_map, lut[b]
    pos = np.searchsorted(alphabet, b)
    hit = alphabet[np.minimum(pos, len(alphabet) - 1)] == b
    return a_map, np.where(hit, pos + 1, len(alphabet) + 1)


def _levenshtein_rapidfuzz(a: np.ndarray, b: np.ndarray, block_rows: int | None = None):
    """Yield (first row, distances) over blocks of `a`, the `b` strings built once."""
    a_map, b_map = _remap(a, b)
    a_str, b_str = _as_strings(a_map), _as_strings(b_map)
    step = block_rows or max(1, len(a_str))
    for r in range(0, len(a_str), step):
        yield r, _rf_process.cdist(a_str[r:r + step], b_str, scorer=_rf_levenshtein.distance,
                                   dtype=np.int32, workers=_RAPIDFUZZ_WORKERS)


def _levenshtein_numpy(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    # Row-by-row DP over all (a, b) pairs at once; prev[j] = distance(a[:i], b[:j]).
    la, lb = a.shape[1], b.shape[1]
    shape = (a.shape[0], b.shape[0])
    dtype = np.int16 if max(la, lb) < 2 ** 15 else np.int32
    prev = [np.full(shape, j, dtype=dtype) for j in range(lb + 1)]
    for i in range(1, la + 1):
        cur = [np.full(shape, i, dtype=dtype)]
        for j in range(1, lb + 1):
            sub = prev[j - 1] + (a[:, None, i - 1] != b[None, :, j - 1]).astype(dtype)
            cur.append(np.minimum(np.minimum(prev[j], cur[j - 1]) + 1, sub))
        prev = cur
    return prev[lb].astype(np.int32)


def levenshtein_matrix(a: np.ndarray, b: np.ndarray, backend: str = "auto") -> np.ndarray:
    """(len(a), len(b)) int32 edit distances between symbol rows; backend 'auto'|'rapidfuzz'|'numpy'."""
    a = np.atleast_2d(np.asarray(a, dtype=np.int64))
    b = np.atleast_2d(np.asarray(b, dtype=np.int64))
    if a.size == 0 or b.size == 0:  # no rows, or rows of empty strings
        return np.full((len(a), len(b)), max(a.shape[1], b.shape[1]), dtype=np.int32)
    return np.concatenate([d for _, d in _levenshtein_blocks(a, b, backend)], axis=0)


def _levenshtein_blocks(a: np.ndarray, b: np.ndarray, backend: str = "auto", block_rows: int | None = None):
    """Yield (first row, int32 distances) for blocks of `block_rows` rows of `a` against all of `b`."""
    if backend == "auto":
        backend = "rapidfuzz" if _rf_process is not None else "numpy"
    if backend == "rapidfuzz":
        if _rf_process is None:
            raise ImportError("rapidfuzz is not installed")
        yield from _levenshtein_rapidfuzz(a, b, block_rows)
    elif backend == "numpy":
        # the DP keeps (len(b_row) + 1) arrays of a block's shape alive: keep blocks ~1M pairs
        step = max(1, min(block_rows or len(a), (1 << 20) // max(1, len(b))))
        for r in range(0, len(a), step):
            yield r, _levenshtein_numpy(a[r:r + step], b)
    else:
        raise ValueError(f"unknown Levenshtein backend {backend!r}")


# ---------------------------------------------------------------------------------------------
# Per-code best positions for all steps at once


@dataclass
class _PositionIndex:
    """Usable database positions sorted by code (stable, so database order within a code)."""

    flat: np.ndarray  # (N,) flat position ids w * n_pos + p, grouped by code
    starts: np.ndarray  # (C_present,) segment starts in `flat`
    counts: np.ndarray  # (C_present,)
    present: np.ndarray  # (C_present,) code ids having at least one usable position
    n_pos: int


def _position_index(db: MatchingDatabase, usable: np.ndarray, step_codes: int) -> _PositionIndex:
    n_pos = positions_per_window(step_codes)
    flat = (np.flatnonzero(usable)[:, None] * n_pos + np.arange(n_pos)).ravel()
    codes = db.codes[:, :n_pos].ravel()[flat]
    order = np.argsort(codes, kind="stable")
    flat, codes = flat[order], codes[order]
    starts = np.flatnonzero(np.r_[True, codes[1:] != codes[:-1]])
    counts = np.diff(np.r_[starts, len(codes)])
    return _PositionIndex(flat, starts, counts, codes[starts].astype(np.int64), n_pos)


@dataclass
class _TermTable:
    """Per step and code: best distance (inf where the code has no position), its flat position, its rank."""

    distance: np.ndarray  # (n_steps, n_codes) float64
    position: np.ndarray  # (n_steps, n_codes) int64, -1 where none
    rank: Ranks  # (n_steps, n_codes) under the search's tie rule


def _table(
    dist: np.ndarray, idx: np.ndarray, inverse: np.ndarray, index: _PositionIndex, n_codes: int, tie_rank: str
) -> _TermTable:
    distance = np.full((len(dist), n_codes), np.inf)
    position = np.full((len(dist), n_codes), -1, dtype=np.int64)
    distance[:, index.present] = dist
    position[:, index.present] = index.flat[idx]
    r = rank(distance, tie_rank)  # once per distinct step row (the released sort is slow): equal rows rank alike
    value = r.value[inverse]
    ranks = Ranks(value, value, value) if r.low is r.value else Ranks(value, r.low[inverse], r.high[inverse])
    return _TermTable(distance[inverse], position[inverse], ranks)


def _row_blocks(n_rows: int, n_cols: int) -> range:
    step = max(1, _BLOCK_ELEMENTS // max(1, n_cols))
    return range(0, n_rows, step)


def _audio_table(
    db: MatchingDatabase, query: SearchQuery, steps: np.ndarray, index: _PositionIndex, tie_rank: str = "min"
) -> _TermTable:
    q_taps = query_taps(query.audio_units, query.n_codes)[steps]
    unique, inverse = np.unique(q_taps, axis=0, return_inverse=True)  # silence repeats one row
    window, position = np.divmod(index.flat, index.n_pos)
    db_taps = db.position_taps[window, position]  # the taps of every usable position, in code-sorted order
    n = len(index.flat)
    best_key = np.empty((len(unique), len(index.starts)), dtype=np.int64)
    # int32 keys (4x less memory traffic) unless (N_TAPS + 1) * n could overflow them
    key_type = np.int32 if (N_TAPS + 1) * n < 2 ** 31 else np.int64
    ramp = np.arange(n, dtype=key_type)
    for r, d in _levenshtein_blocks(unique, db_taps, block_rows=_row_blocks(len(unique), n).step):
        # distance-major key: its minimum is the smallest distance at its first position
        key = d.astype(key_type, copy=False) * key_type(n)
        key += ramp
        best_key[r:r + len(d)] = np.minimum.reduceat(key, index.starts, axis=1)
    return _table(best_key // n, best_key % n, inverse.ravel(), index, db.n_codes, tie_rank)


def snap(x: np.ndarray | float) -> np.ndarray:
    """Round float distances to the 2**-30 grid on which the search compares them."""
    return np.rint(np.asarray(x, dtype=np.float64) * _GRID) / _GRID


def _unit_queries(text: np.ndarray) -> np.ndarray:
    q64 = text.astype(np.float64)
    qn = np.sqrt(np.einsum("sd,sd->s", q64, q64))
    return q64 * np.divide(1.0, qn, out=np.zeros_like(qn), where=qn > 0)[:, None]


def _screen_text(q32: np.ndarray, flat_text: np.ndarray, rows: np.ndarray, index: _PositionIndex):
    """float32 similarities (S, N) in code-sorted order and the (step, column) pairs near each code's best."""
    full = np.empty((len(q32), flat_text.shape[0]), dtype=np.float32)
    chunk = _TEXT_ROWS_PER_MATMUL
    for a in range(0, flat_text.shape[0], chunk):  # database blocks: the text is read once
        np.matmul(q32, flat_text[a:a + chunk].T, out=full[:, a:a + chunk])
    sims = np.take(full, rows, axis=1)
    del full
    floor = np.maximum.reduceat(sims, index.starts, axis=1) - np.float32(_TEXT_SCREEN_TOL)
    return np.nonzero(sims >= np.repeat(floor, index.counts, axis=1))


def _text_table(
    db: MatchingDatabase, query: SearchQuery, steps: np.ndarray, index: _PositionIndex, tie_rank: str = "min"
) -> _TermTable:
    unique, inverse = np.unique(query.text[steps], axis=0, return_inverse=True)
    q64 = _unit_queries(unique)
    flat_text = db.text.reshape(-1, db.text_dim)  # row w * 30 + p
    w, p = np.divmod(index.flat, index.n_pos)
    rows = w * CODES_PER_WINDOW + p
    step_idx, col = _screen_text(q64.astype(np.float32), flat_text, rows, index)
    dist = snap(1.0 - _exact_similarity(q64, flat_text, rows[col], step_idx))
    # pairs come out step-major and, within a step, in code-sorted column order: so each
    # (step, code) group is contiguous and ordered by database position
    seg = np.searchsorted(index.starts, col, side="right") - 1
    group = step_idx * len(index.starts) + seg
    g_starts = np.flatnonzero(np.r_[True, group[1:] != group[:-1]])
    g_counts = np.diff(np.r_[g_starts, len(group)])
    g_best = np.minimum.reduceat(dist, g_starts)
    is_best = dist == np.repeat(g_best, g_counts)
    first = np.minimum.reduceat(np.where(is_best, np.arange(len(col)), len(col)), g_starts)
    shape = (len(unique), len(index.starts))
    return _table(g_best.reshape(shape), col[first].reshape(shape), inverse.ravel(), index, db.n_codes,
                  tie_rank)


def _exact_similarity(
    q64: np.ndarray, flat_text: np.ndarray, rows: np.ndarray, step_idx: np.ndarray
) -> np.ndarray:
    """float64 cosine similarity of query step_idx[i] with database text row rows[i]."""
    out = np.empty(len(rows))
    bounds = np.searchsorted(step_idx, np.arange(len(q64) + 1))
    for s in range(len(q64)):  # a block per query step keeps the float64 copy small
        lo, hi = bounds[s], bounds[s + 1]
        d = np.take(flat_text, rows[lo:hi], axis=0).astype(np.float64)
        norm = np.sqrt(np.einsum("nd,nd->n", d, d))
        dot = d @ q64[s]
        out[lo:hi] = np.divide(dot, norm, out=np.zeros_like(dot), where=norm > 0)
    return out



# ---------------------------------------------------------------------------------------------
# Step loop


@dataclass(frozen=True)
class _Plan:
    """What a search runs: its terms, and how a step chooses among their candidates."""

    ran_as: str  # 'full' | 'audio_only' | 'text_only' | 'no_phase' | '<modality>_only_no_phase' | 'random'
    audio: bool
    text: bool
    phase: bool  # phase guidance picks between candidates
    top2: str | None  # 'audio' | 'text': phase picks between the two best codes of this modality


def _plan(db: MatchingDatabase, query: SearchQuery, options: SearchOptions) -> _Plan:
    if options.mode == "random":
        return _Plan("random", False, False, False, None)
    text = _text_enabled(db, query, options)
    phase = options.use_phase and options.mode != "no_phase"
    if options.mode == "text_only":
        return _Plan("text_only" if phase else "text_only_no_phase", False, True, phase, "text" if phase else None)
    if not text:  # 'audio_only', and 'full' / 'no_phase' without query text: the audio term is all that is left
        return _Plan("audio_only" if phase else "audio_only_no_phase", True, False, phase, "audio" if phase else None)
    return _Plan("full" if phase else "no_phase", True, True, phase, None)


@dataclass
class _Candidate:
    """A database position with its continuation, the code there and the combined score that chose it."""

    modality: str  # 'audio' | 'text'
    code: int
    window: int
    position: int
    score: float
    phase_start: int  # first phase frame read for it (true frame or the released lookup)


@dataclass
class _StepState:
    """What the next step needs from the last emitted continuation (or the released seed)."""

    code: int | None = None  # last emitted code (before substitution)
    tail: np.ndarray | None = None  # (5, 16) its last phase frames; None before the first step


def _scaled(r: Ranks, weight: float) -> Ranks:
    value = weight * r.value
    if r.low is r.value:
        return Ranks(value, value, value)
    return Ranks(value, weight * r.low, weight * r.high)


def _plus(a: Ranks, b: Ranks) -> Ranks:
    value = a.value + b.value
    if a.low is a.value and b.low is b.value:  # no order involved: one array serves as all three
        return Ranks(value, value, value)
    return Ranks(value, a.low + b.low, a.high + b.high)


def _pose_scores(signatures: np.ndarray, rarity: Ranks, prev_code: int | None, tie_rank: str) -> Ranks:
    """rank(L2 to the previous code, which gets inf) + rarity term; the L2 rank is 0 for all codes at the start."""
    if prev_code is None:
        return rarity
    diff = signatures - signatures[prev_code]
    dist = snap(np.sqrt((diff * diff).sum(axis=1)))
    dist[prev_code] = np.inf
    return _plus(rank(dist, tie_rank), rarity)


def _allowed(available: np.ndarray, prev_code: int | None, previous_code: str) -> np.ndarray:
    """Codes a step may choose: those with a database position, less the previous one unless 'ranked_last'."""
    if prev_code is None or previous_code == "ranked_last":
        return available
    allowed = available.copy()
    allowed[prev_code] = False
    # the previous code is chosen only when it is the one code left with a database position
    return allowed if allowed.any() else available


def _row_of(table: _TermTable, s: int) -> Ranks:
    r = table.rank
    if r.low is r.value:
        row = r.value[s]
        return Ranks(row, row, row)
    return Ranks(r.value[s], r.low[s], r.high[s])


def _top(
    terms: list[Ranks], pose: Ranks, allowed: np.ndarray, tie_rank: str, k: int, available: np.ndarray
) -> tuple[np.ndarray, np.ndarray, bool, bool]:
    """(up to k best codes, their combined scores, whether a tie rule decided them, whether a code with no
    usable database position would have been among them) for pose + sum(terms)."""
    total = pose
    for t in terms:
        total = _plus(total, t)
    top = best(total.value, allowed, pose.value, tie_rank, k)
    skipped = False
    if not available.all():  # the released code ranks every code and emits nothing for one without a position
        unskipped = best(total.value, allowed | ~available, pose.value, tie_rank, k)
        skipped = bool((~available[unskipped]).any())
    return top, total.value, decided_by_tie(total.low, total.high, allowed, top), skipped


def _candidates(
    table: _TermTable, modality: str, s: int, top: np.ndarray, score: np.ndarray, n_pos: int, phase_index: str
) -> list[_Candidate]:
    out = []
    for code in top:
        window, position = divmod(int(table.position[s, code]), n_pos)
        out.append(_Candidate(modality, int(code), window, position, float(score[code]),
                              phase_start(position, modality, phase_index)))
    return out


def _junction_distance(phase: np.ndarray, tail: np.ndarray, cand: _Candidate) -> float:
    """Cosine distance of (prev last 5 + cand first 3) vs (prev last 3 + cand first 5) phase frames."""
    after = phase[cand.window, cand.phase_start:cand.phase_start + JUNCTION_LONG]
    a = np.concatenate([tail[-JUNCTION_LONG:], after[:JUNCTION_SHORT]])
    b = np.concatenate([tail[-JUNCTION_SHORT:], after[:JUNCTION_LONG]])
    a, b = a.astype(np.float64).ravel(), b.astype(np.float64).ravel()
    na, nb = np.sqrt((a * a).sum()), np.sqrt((b * b).sum())
    if na == 0 or nb == 0:
        return 1.0
    return float(snap(1.0 - (a * b).sum() / (na * nb)))


@dataclass
class _Step:
    """One step's outcome."""

    chosen: _Candidate
    label: str  # 'audio' | 'text' | 'first'
    audio: _Candidate | None = None
    text: _Candidate | None = None
    runner_up: _Candidate | None = None
    picked_runner_up: bool = False
    audio_tied: bool = False
    text_tied: bool = False
    skipped_unpositioned: bool = False  # a code without a database position ranked first (or in the top 2)

    @property
    def tied(self) -> bool:
        """Whether a tie rule decided the emitted candidate."""
        return self.audio_tied if self.chosen.modality == "audio" else self.text_tied


class _Stepper:
    """Runs the per-step part of the search: pose term, candidates, phase guidance."""

    def __init__(self, db: MatchingDatabase, options: SearchOptions, plan: _Plan, index: _PositionIndex,
                 audio: _TermTable | None, text: _TermTable | None, rs: np.random.RandomState | None):
        self.db, self.options, self.plan, self.n_pos = db, options, plan, index.n_pos
        self.audio, self.text, self.rs = audio, text, rs
        self.available = np.zeros(db.n_codes, dtype=bool)
        self.available[index.present] = True
        freq_rank = rank(1.0 - db.code_frequency, options.tie_rank)
        self.rarity = _scaled(freq_rank, options.rarity_weight)
        self.signatures = db.signatures.astype(np.float64)
        self._pose: dict[int | None, Ranks] = {}  # the pose term depends on the previous code only

    def pose(self, prev_code: int | None) -> Ranks:
        """Pose scores after `prev_code` (cached: a search often returns to a code)."""
        if prev_code not in self._pose:
            self._pose[prev_code] = _pose_scores(self.signatures, self.rarity, prev_code, self.options.tie_rank)
        return self._pose[prev_code]

    def step(self, s: int, state: _StepState) -> _Step:
        """Choose step s's continuation after `state`."""
        o = self.options
        pose = self.pose(state.code)
        allowed = _allowed(self.available, state.code, o.previous_code)
        if self.plan.ran_as == "no_phase" and o.no_phase_rule == "coin":
            return self._coin(s, pose, allowed)
        k = 2 if self.plan.top2 else 1
        out, skipped = {}, False
        for name, table in (("audio", self.audio), ("text", self.text)):
            if table is not None:
                top, score, tied, passed = _top([_row_of(table, s)], pose, allowed, o.tie_rank, k, self.available)
                out[name] = (_candidates(table, name, s, top, score, self.n_pos, o.phase_index), tied)
                skipped |= passed
        if self.plan.top2:
            step = self._pick_of_two(self.plan.top2, *out[self.plan.top2], state)
            step.skipped_unpositioned = skipped
            return step
        a, a_tied = out.get("audio", ([None], False))
        t, t_tied = out.get("text", ([None], False))
        chosen, label = self._pick(a[0], t[0], state)
        return _Step(chosen, label, a[0], t[0], audio_tied=a_tied, text_tied=t_tied, skipped_unpositioned=skipped)

    def _pick(self, a: _Candidate | None, t: _Candidate | None, state: _StepState) -> tuple[_Candidate, str]:
        if t is None:
            return a, "audio"
        if a is None:
            return t, "text"
        by_score = t if t.score < a.score else a
        if not self.plan.phase:
            return by_score, by_score.modality
        if state.tail is None:
            return by_score, "first"
        d_audio = _junction_distance(self.db.phase, state.tail, a)
        d_text = _junction_distance(self.db.phase, state.tail, t)
        pick = t if d_text < d_audio else a
        return pick, pick.modality

    def _pick_of_two(self, modality: str, cands: list[_Candidate], tied: bool, state: _StepState) -> _Step:
        first, second = cands[0], (cands[1] if len(cands) > 1 else None)
        runner = False
        if second is not None and state.tail is not None:
            d_first = _junction_distance(self.db.phase, state.tail, first)
            runner = _junction_distance(self.db.phase, state.tail, second) < d_first
        return _Step(second if runner else first, modality, runner_up=second, picked_runner_up=runner,
                     **{modality: first, f"{modality}_tied": tied})

    def _coin(self, s: int, pose: Ranks, allowed: np.ndarray) -> _Step:
        """Released no-phase step: the best code by pose + audio + text, a coin picks its audio or text position."""
        o = self.options
        top, score, tied, skipped = _top([_row_of(self.audio, s), _row_of(self.text, s)], pose, allowed,
                                         o.tie_rank, 1, self.available)
        a = _candidates(self.audio, "audio", s, top, score, self.n_pos, o.phase_index)[0]
        t = _candidates(self.text, "text", s, top, score, self.n_pos, o.phase_index)[0]
        chosen = a if self.rs.rand() > 0.5 else t
        return _Step(chosen, chosen.modality, a, t, audio_tied=tied, text_tied=tied, skipped_unpositioned=skipped)


# ---------------------------------------------------------------------------------------------
# Entry point


def _usable_windows(db: MatchingDatabase, mask: np.ndarray | None) -> np.ndarray:
    if mask is None:
        return np.ones(db.n_windows, dtype=bool)
    mask = np.asarray(mask)
    if mask.shape != (db.n_windows,) or mask.dtype != bool:
        raise ValueError(f"window_mask must be a ({db.n_windows},) bool array, got {mask.dtype} {mask.shape}")
    if not mask.any():
        raise ValueError("window_mask leaves no usable database window")
    return mask


def _text_enabled(db: MatchingDatabase, query: SearchQuery, options: SearchOptions) -> bool:
    if options.mode == "text_only" and query.text is None:
        raise ValueError("mode='text_only' needs query text contexts")
    on = options.mode == "text_only" or (
        options.mode in ("full", "no_phase") and options.use_text and query.text is not None
    )
    if on and query.text.shape[1] != db.text_dim:
        raise ValueError(f"query text dim {query.text.shape[1]} != database text dim {db.text_dim}")
    return on


def _apply_substitutions(codes: np.ndarray, subs: dict[int, int], n_codes: int) -> np.ndarray:
    out = codes.copy()
    for src, dst in subs.items():
        if not (0 <= int(src) < n_codes and 0 <= int(dst) < n_codes):
            raise ValueError(f"substitution {src} -> {dst} outside [0, {n_codes})")
        out[codes == int(src)] = int(dst)  # from the original codes, so substitutions never chain
    return out


def _pair(c: _Candidate | None) -> tuple[int, int]:
    return (c.window, c.position) if c is not None else (-1, -1)


@dataclass
class _Output:
    """Result arrays filled step by step."""

    codes: np.ndarray
    window: np.ndarray
    position: np.ndarray
    steps: list[_Step | None] = field(default_factory=list)  # None: a random step

    @classmethod
    def empty(cls, n: int) -> _Output:
        """Arrays for n output codes."""
        return cls(np.zeros(n, np.int64), np.zeros(n, np.int64), np.zeros(n, np.int64))

    def emit(self, db: MatchingDatabase, q: int, k: int, window: int, position: int) -> None:
        """Write the k-code continuation at (window, position) to output codes q .. q + k - 1."""
        self.codes[q:q + k] = db.codes[window, position:position + k]
        self.window[q:q + k] = window
        self.position[q:q + k] = position + np.arange(k)

    def result(self, db: MatchingDatabase, options: SearchOptions, q: np.ndarray, plan: _Plan,
               seed: Seed | None = None) -> SearchResult:
        """Freeze into a SearchResult, substitutions applied."""
        st = self.steps

        def pairs(get) -> np.ndarray:
            return np.asarray([_pair(get(x)) if x else (-1, -1) for x in st], dtype=np.int64).reshape(len(q), 2)

        def flags(get) -> np.ndarray:
            return np.asarray([bool(get(x)) if x else False for x in st], dtype=bool)

        return SearchResult(
            codes=_apply_substitutions(self.codes, options.substitutions, db.n_codes),
            window=self.window, position=self.position,
            step_choice=np.asarray([x.label if x else "random" for x in st], dtype="<U6"),
            audio_candidates=pairs(lambda x: x.audio), text_candidates=pairs(lambda x: x.text),
            step_query_position=q, ran_as=plan.ran_as, tie_rank=options.tie_rank,
            runner_up=pairs(lambda x: x.runner_up), picked_runner_up=flags(lambda x: x.picked_runner_up),
            audio_tied=flags(lambda x: x.audio_tied), text_tied=flags(lambda x: x.text_tied),
            step_tied=flags(lambda x: x.tied), seed=None if seed is None else (seed.window, seed.unit),
            skipped_unpositioned=flags(lambda x: x.skipped_unpositioned),
        )


def _random_search(
    db: MatchingDatabase, usable: np.ndarray, q: np.ndarray, k: np.ndarray, options: SearchOptions,
    n_out: int, plan: _Plan,
) -> SearchResult:
    rng = np.random.default_rng(options.seed)
    windows = np.flatnonzero(usable)[rng.integers(0, int(usable.sum()), size=len(q))]
    positions = rng.integers(0, positions_per_window(options.step_codes), size=len(q))
    out = _Output.empty(n_out)
    for s in range(len(q)):
        out.emit(db, int(q[s]), int(k[s]), int(windows[s]), int(positions[s]))
        out.steps.append(None)
    return out.result(db, options, q, plan)


def search(
    db: MatchingDatabase, query: SearchQuery, options: SearchOptions | None = None
) -> SearchResult:
    """Run the motion-matching search of `query` against `db` (audio/text terms for all steps at once)."""
    options = SearchOptions() if options is None else options
    usable = _usable_windows(db, options.window_mask)
    plan = _plan(db, query, options)
    q, k, n_out = step_grid(query.n_codes, options.step_codes, options.step_grid, options.tail)
    if len(q) == 0:  # under 8/60 s of speech: nothing to emit
        return _Output.empty(0).result(db, options, q, plan)
    if plan.ran_as == "random":
        return _random_search(db, usable, q, k, options, n_out, plan)
    index = _position_index(db, usable, options.step_codes)
    audio = _audio_table(db, query, q, index, options.tie_rank) if plan.audio else None
    text = _text_table(db, query, q, index, options.tie_rank) if plan.text else None
    coin = plan.ran_as == "no_phase" and options.no_phase_rule == "coin"
    seeded = options.first_step == "random_seed"
    # One generator for the seed and then the coins, in the released script's order of draws.
    rs = np.random.RandomState(options.seed) if seeded or coin else None
    stepper = _Stepper(db, options, plan, index, audio, text, rs)
    seed = released_seed(db.codes, db.phase, usable, rs, plan.phase) if seeded else None
    state = _StepState() if seed is None else _StepState(seed.code, seed.tail)
    out = _Output.empty(n_out)
    for s in range(len(q)):
        step = stepper.step(s, state)
        c = step.chosen
        out.emit(db, int(q[s]), int(k[s]), c.window, c.position)
        out.steps.append(step)
        tail = continuation_tail(db.phase, c.window, c.phase_start, options.step_codes) if plan.phase else None
        state = _StepState(int(db.codes[c.window, c.position + k[s] - 1]), tail)
    return out.result(db, options, q, plan, seed)
