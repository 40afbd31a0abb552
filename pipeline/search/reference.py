"""Slow, obviously correct reference of pipeline.search.qpgesture: plain Python loops, its own DP and ranks.

It shares only the dataclasses with pipeline/search/, and for the 'argsort' rule numpy 1.19's argsort
(pipeline.search.released_argsort), which that rule is defined by. Every step scans every database position;
nothing is precomputed across steps. Use it on small databases (or a few steps). It implements our
definition with every SearchOptions switch; tests/search/released_gestureknn.py is the released code.

The tests check the fast search against it (tests/search/test_qpgesture.py) and bench/search.py times both;
it lives here, not in tests/, so that nothing outside tests/ imports from tests/.
"""
from __future__ import annotations

import bisect
import math

import numpy as np

from pipeline.search.qpgesture import (
    MatchingDatabase,
    SearchOptions,
    SearchQuery,
    SearchResult,
)
from pipeline.search.released_argsort import released_argsort

WINDOW_CODES = 30
WINDOW_UNITS = 398
WINDOW_FRAMES = 240
FRAMES_PER_CODE = 8
GRID = 2 ** 30  # the search compares float distances rounded to multiples of 2**-30


def tap_offsets() -> list[int]:
    """i * 398 / 30 truncated toward zero, i = -5 .. 5."""
    return [int(i * WINDOW_UNITS / WINDOW_CODES) for i in range(-5, 6)]


def snap(x: float) -> float:
    """Round a float distance to the 2**-30 grid (inf stays inf)."""
    if math.isinf(x):
        return x
    return round(x * GRID) / GRID


def levenshtein(a: list[int], b: list[int]) -> int:
    """Edit distance (insert, delete, substitute, all cost 1) by the textbook DP table."""
    table = [[0] * (len(b) + 1) for _ in range(len(a) + 1)]
    for i in range(len(a) + 1):
        table[i][0] = i
    for j in range(len(b) + 1):
        table[0][j] = j
    for i in range(1, len(a) + 1):
        for j in range(1, len(b) + 1):
            substitute = table[i - 1][j - 1] + (0 if a[i - 1] == b[j - 1] else 1)
            table[i][j] = min(table[i - 1][j] + 1, table[i][j - 1] + 1, substitute)
    return table[len(a)][len(b)]


def ranks(values: list[float]) -> list[int]:
    """Rank of each value, ties ordered by index (what a stable argsort of argsort gives)."""
    order = sorted(range(len(values)), key=lambda i: (values[i], i))
    out = [0] * len(values)
    for r, i in enumerate(order):
        out[i] = r
    return out


def rank_span(values: list[float]) -> tuple[list[int], list[int]]:
    """(number of values strictly smaller, number of values smaller or equal minus 1) for each value."""
    ordered = sorted(values)
    return ([bisect.bisect_left(ordered, v) for v in values],
            [bisect.bisect_right(ordered, v) - 1 for v in values])


def ranks_by_rule(values: list[float], rule: str) -> tuple[list[float], list[float], list[float]]:
    """(rank, smallest possible, largest possible rank) of each value under a tie rule."""
    low, high = rank_span(values)
    if rule == "min":
        return low, low, low
    if rule == "average":
        mid = [(a + b) / 2 for a, b in zip(low, high)]
        return mid, mid, mid
    if rule == "stable":
        return ranks(values), low, high
    if rule == "argsort":  # the released definition: argsort().argsort() under numpy 1.19's default sort
        out = [0] * len(values)
        for r, i in enumerate(released_argsort(values).tolist()):
            out[i] = r
        return out, low, high
    raise ValueError(rule)


def taps(window_units: list[list[int]], code_position: int) -> list[int]:
    """11 tap symbols g0 * 320 + g1 around the code's unit index, 0 outside the window."""
    centre = int(code_position * WINDOW_UNITS / WINDOW_CODES)
    out = []
    for offset in tap_offsets():
        u = centre + offset
        if 0 <= u < WINDOW_UNITS:
            out.append(window_units[u][0] * 320 + window_units[u][1])
        else:
            out.append(0)
    return out


def cosine_distance(a: list[float], b: list[float]) -> float:
    """1 - cos(a, b); 1 when either vector is zero."""
    dot = sum(x * y for x, y in zip(a, b))
    na = math.sqrt(sum(x * x for x in a))
    nb = math.sqrt(sum(y * y for y in b))
    if na == 0 or nb == 0:
        return 1.0
    return 1.0 - dot / (na * nb)


def l2(a: list[float], b: list[float]) -> float:
    """Euclidean distance."""
    return math.sqrt(sum((x - y) ** 2 for x, y in zip(a, b)))


def phase_frame(position: int, modality: str, rule: str) -> int:
    """First phase frame read for a candidate at code `position`: 8p, or the released lookups."""
    if rule == "true_frame":
        return FRAMES_PER_CODE * position
    if modality == "audio":  # the unit index of the code, read as a fraction of 398 frames
        return int(int(position * WINDOW_UNITS / WINDOW_CODES) / WINDOW_UNITS * WINDOW_FRAMES)
    return int(FRAMES_PER_CODE * position / WINDOW_UNITS * WINDOW_FRAMES)


def _best_per_code(db, usable, n_pos, distance_of):
    """code -> (distance, window, position) of its first minimum-distance position."""
    best = {}
    for w in range(db.n_windows):
        if not usable[w]:
            continue
        for p in range(n_pos):
            code = int(db.codes[w, p])
            d = distance_of(w, p)
            if code not in best or d < best[code][0]:
                best[code] = (d, w, p)
    return best


def _order(allowed, score, pose, rule):
    """Allowed codes best first: by score, then (min/average) pose score, then code id; argsort: numpy 1.19's."""
    if rule == "argsort":
        return [c for c in released_argsort(score).tolist() if c in allowed]
    if rule == "stable":
        return sorted(allowed, key=lambda c: (score[c], c))
    return sorted(allowed, key=lambda c: (score[c], pose[c], c))


def _tied(allowed, low, high, chosen):
    """A code outside `chosen` could have scored at most what a chosen one could."""
    worst = max(high[c] for c in chosen)
    return any(low[c] <= worst for c in allowed if c not in chosen)


def _junction(db, tail, w, start):
    before = [row.tolist() for row in tail]
    after = [db.phase[w, f].tolist() for f in range(start, start + 5)]
    a = [x for frame in before + after[:3] for x in frame]
    b = [x for frame in before[2:] + after for x in frame]
    return snap(cosine_distance(a, b))


def _tail(db, w, start, step):
    end = start + FRAMES_PER_CODE * step
    return [db.phase[w, f] for f in range(end - 5, end)]


def _steps(n_codes, step, options):
    """(q, k) of every step, and the number of output codes."""
    n_out = n_codes
    if options.tail == "drop":
        n_out = WINDOW_CODES * (n_codes // WINDOW_CODES)
        if n_out == 0:
            raise ValueError("tail='drop' searches whole 4 s windows only")
    out = []
    if options.step_grid == "global":
        for q in range(0, n_out, step):
            out.append((q, min(step, n_out - q)))
    else:
        for window_start in range(0, n_out, WINDOW_CODES):
            for q in range(window_start, min(window_start + WINDOW_CODES, n_out), step):
                out.append((q, min(step, window_start + WINDOW_CODES - q, n_out - q)))
    return out, n_out


def _ran_as(options, use_text):
    phase = options.use_phase and options.mode != "no_phase"
    if options.mode == "text_only":
        return "text_only" if phase else "text_only_no_phase"
    if not use_text:
        return "audio_only" if phase else "audio_only_no_phase"
    return "full" if phase else "no_phase"


def reference_search(
    db: MatchingDatabase, query: SearchQuery, options: SearchOptions | None = None
) -> SearchResult:
    """The same search as pipeline.search.qpgesture.search, computed the slow and plain way."""
    options = options or SearchOptions()
    step = options.step_codes
    rule = options.tie_rank
    n_pos = WINDOW_CODES - step
    usable = [True] * db.n_windows if options.window_mask is None else [bool(x) for x in options.window_mask]
    if not any(usable):
        raise ValueError("window_mask leaves no usable database window")
    plan, n_out = _steps(query.n_codes, step, options)
    rec = _Record(n_out)

    if options.mode == "random":
        rng = np.random.default_rng(options.seed)
        windows = [w for w in range(db.n_windows) if usable[w]]
        wi = rng.integers(0, len(windows), size=len(plan))
        pi = rng.integers(0, n_pos, size=len(plan))
        for s, (q, k) in enumerate(plan):
            rec.emit(db, q, k, windows[int(wi[s])], int(pi[s]))
            rec.step("random", None, None)
        return rec.result(options, plan, "random", None)

    if options.mode == "text_only" and query.text is None:
        raise ValueError("mode='text_only' needs query text contexts")
    use_text = options.mode == "text_only" or (
        options.mode in ("full", "no_phase") and options.use_text and query.text is not None
    )
    use_audio = options.mode != "text_only"
    ran_as = _ran_as(options, use_text)
    use_phase = ran_as in ("full", "audio_only", "text_only")
    signatures = db.signatures.tolist()
    w_rar = options.rarity_weight
    rar = ranks_by_rule([1.0 - float(f) for f in db.code_frequency], rule)
    n_codes = db.n_codes
    rs = None
    if options.first_step == "random_seed" or (ran_as == "no_phase" and options.no_phase_rule == "coin"):
        rs = np.random.RandomState(options.seed)
    prev_code, tail, seed = None, None, None
    if options.first_step == "random_seed":
        windows = [w for w in range(db.n_windows) if usable[w]]
        while True:
            w = windows[rs.randint(0, len(windows))]
            j = rs.randint(0, WINDOW_UNITS - 8)
            frames = [db.phase[w, f] for f in range(j, min(j + 8, WINDOW_FRAMES))]
            if not use_phase or len(frames) >= 5:
                break
        seed = (int(w), int(j))
        prev_code = int(db.codes[w, j // WINDOW_CODES])
        tail = frames[-5:] if use_phase else None

    for q, k in plan:
        if prev_code is None:
            l2_rank = ([0] * n_codes,) * 3
        else:
            dist = [snap(l2(signatures[prev_code], signatures[c])) for c in range(n_codes)]
            dist[prev_code] = math.inf
            l2_rank = ranks_by_rule(dist, rule)
        pose = [[l2_rank[i][c] + w_rar * rar[i][c] for c in range(n_codes)] for i in range(3)]  # value, low, high
        tables = _tables(db, query, q, usable, n_pos, use_audio, use_text)
        allowed = sorted(set().union(*[set(t) for t in tables.values()]))
        if prev_code is not None and options.previous_code == "excluded":
            allowed = [c for c in allowed if c != prev_code] or [prev_code]
        term = {m: ranks_by_rule([t[c][0] if c in t else math.inf for c in range(n_codes)], rule)
                for m, t in tables.items()}
        step = _Step(db, options, tables, term, pose, allowed, tail)
        if ran_as == "no_phase" and options.no_phase_rule == "coin":
            step.coin(rec, rs)
        elif ran_as in ("audio_only", "text_only"):
            step.top_two(rec, ran_as.split("_")[0])
        else:
            step.both(rec, use_phase)
        _, _, w, p, _, start = rec.chosen
        prev_code = rec.emit(db, q, k, w, p)
        tail = _tail(db, w, start, options.step_codes) if use_phase else None
    return rec.result(options, plan, ran_as, seed)


def _tables(db, query, q, usable, n_pos, use_audio, use_text):
    """modality -> {code: (best distance, window, position)} for query code q."""
    tables = {}
    if use_audio:
        q_taps = taps(query.audio_units[q // WINDOW_CODES].tolist(), q % WINDOW_CODES)
        db_units = [db.audio_units[w].tolist() for w in range(db.n_windows)]
        tables["audio"] = _best_per_code(db, usable, n_pos, lambda w, p: levenshtein(q_taps, taps(db_units[w], p)))
    if use_text:
        q_text = query.text[q].tolist()
        tables["text"] = _best_per_code(
            db, usable, n_pos, lambda w, p: snap(cosine_distance(q_text, db.text[w, p].tolist())))
    return tables


class _Step:
    """One step's candidates and choice, written out case by case."""

    def __init__(self, db, options, tables, term, pose, allowed, tail):
        self.db, self.options, self.tables, self.term = db, options, tables, term
        self.pose, self.allowed, self.tail, self.rule = pose, allowed, tail, options.tie_rank

    def scored(self, modalities):
        """(value, low, high) of pose + each modality's rank, added in that order (the order sums round in)."""
        out = [list(self.pose[i]) for i in range(3)]
        for m in modalities:
            out = [[out[i][c] + self.term[m][i][c] for c in range(len(out[i]))] for i in range(3)]
        return out

    def cand(self, m, c, score):
        """(modality, code, window, position, score, first phase frame)."""
        _, w, p = self.tables[m][c]
        return (m, c, w, p, score, phase_frame(p, m, self.options.phase_index))

    def junction(self, c):
        return _junction(self.db, self.tail, c[2], c[5])

    def coin(self, rec, rs):
        """Released no-phase rule: best code by pose + audio + text; a coin picks its audio or text position."""
        value, low, high = self.scored(["audio", "text"])
        c = _order(self.allowed, value, self.pose[0], self.rule)[0]
        a, t = self.cand("audio", c, value[c]), self.cand("text", c, value[c])
        chosen = a if rs.rand() > 0.5 else t
        tied = _tied(self.allowed, low, high, [c])
        rec.step(chosen[0], a, t, audio_tied=tied, text_tied=tied, chosen=chosen)

    def top_two(self, rec, m):
        """Ablation: the two best codes of modality m; phase picks the smoother (the first on a tie)."""
        value, low, high = self.scored([m])
        top = _order(self.allowed, value, self.pose[0], self.rule)[:2]
        first = self.cand(m, top[0], value[top[0]])
        second = self.cand(m, top[1], value[top[1]]) if len(top) > 1 else None
        runner = second is not None and self.tail is not None and self.junction(second) < self.junction(first)
        tied = _tied(self.allowed, low, high, top)
        rec.step(m, first if m == "audio" else None, first if m == "text" else None,
                 audio_tied=m == "audio" and tied, text_tied=m == "text" and tied,
                 chosen=second if runner else first, runner_up=second, picked_runner_up=runner)

    def both(self, rec, use_phase):
        """Full search (and the score rule without phase): best audio and best text candidate."""
        got, flags = {}, {}
        for m in self.tables:
            value, low, high = self.scored([m])
            c = _order(self.allowed, value, self.pose[0], self.rule)[0]
            got[m] = self.cand(m, c, value[c])
            flags[m] = _tied(self.allowed, low, high, [c])
        a, t = got.get("audio"), got.get("text")
        if t is None or a is None:
            chosen = a or t
            label = chosen[0]
        else:
            chosen = t if t[4] < a[4] else a  # smaller combined score; audio on a tie
            label = chosen[0]
            if use_phase and self.tail is None:
                label = "first"
            elif use_phase:
                chosen = t if self.junction(t) < self.junction(a) else a
                label = chosen[0]
        rec.step(label, a, t, audio_tied=flags.get("audio", False), text_tied=flags.get("text", False),
                 chosen=chosen)

class _Record:
    """Output codes and per-step fields, filled step by step."""

    def __init__(self, n_out):
        self.codes, self.window, self.position = [0] * n_out, [0] * n_out, [0] * n_out
        self.labels, self.audio, self.text, self.runner, self.picked = [], [], [], [], []
        self.audio_tied, self.text_tied, self.step_tied = [], [], []
        self.chosen = None

    def emit(self, db, q, k, w, p):
        for j in range(k):
            self.codes[q + j] = int(db.codes[w, p + j])
            self.window[q + j] = w
            self.position[q + j] = p + j
        return int(db.codes[w, p + k - 1])

    def step(self, label, audio, text, audio_tied=False, text_tied=False, chosen=None, runner_up=None,
             picked_runner_up=False):
        def pair(c):
            return (c[2], c[3]) if c else (-1, -1)

        self.chosen = chosen
        self.labels.append(label)
        self.audio.append(pair(audio))
        self.text.append(pair(text))
        self.runner.append(pair(runner_up))
        self.picked.append(picked_runner_up)
        self.audio_tied.append(bool(audio_tied))
        self.text_tied.append(bool(text_tied))
        self.step_tied.append(bool(chosen is not None and (audio_tied if chosen[0] == "audio" else text_tied)))

    def result(self, options, plan, ran_as, seed):
        n = len(plan)
        substituted = [options.substitutions.get(c, c) for c in self.codes]
        return SearchResult(
            codes=np.array(substituted, dtype=np.int64),
            window=np.array(self.window, dtype=np.int64),
            position=np.array(self.position, dtype=np.int64),
            step_choice=np.array(self.labels, dtype="<U6"),
            audio_candidates=np.array(self.audio, dtype=np.int64).reshape(n, 2),
            text_candidates=np.array(self.text, dtype=np.int64).reshape(n, 2),
            step_query_position=np.array([q for q, _ in plan], dtype=np.int64),
            ran_as=ran_as, tie_rank=options.tie_rank,
            runner_up=np.array(self.runner, dtype=np.int64).reshape(n, 2),
            picked_runner_up=np.array(self.picked, dtype=bool),
            audio_tied=np.array(self.audio_tied, dtype=bool), text_tied=np.array(self.text_tied, dtype=bool),
            step_tied=np.array(self.step_tied, dtype=bool), seed=seed,
        )
