"""Motion-matching search speed: a 24 s query against one BEAT speaker's worth of database.

The database is synthetic (pipeline.demo.synthetic_search) with 2,250 windows of 4 s, about
one BEAT speaker (2,250 x 30 = 67,500 code positions, 58,500 of them searchable). Times the
vectorised `search` (best of several runs), the slow reference (pipeline/search/reference.py) in
the same run, and the search as the database grows 1x, 4x, 16x. The reference takes seconds per
step at this size, so unless --reference-budget allows the whole query it runs the first few
steps only and is extrapolated linearly in steps (said so in the output); its codes are checked
against the fast search's first steps. It also counts, per tie rule (SearchOptions.tie_rank) and for
all released options at once, how many of the query's steps a tie rule decided (pipeline.search.ties,
over the full search and the audio-only ablation). Last line: one JSON object (its query_24s_* keys
hold the --query-seconds query's times).

    .venv/bin/python bench/search.py [--repeats 7] [--scales 1 4 16] [--reference-budget 60]
                                     [--windows 2250] [--query-seconds 24] [--quick]

--quick is a seconds-long smoke run (20 windows, a 6 s query, 1x only); its figures are meaningless.
Reads nothing from ../shared (everything is synthetic), so GESTUREDB_SHARED, which points the other
benchmarks at a shared folder, changes nothing here.
"""
from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # the repository root: the reference lives in tests/

from pipeline.demo.synthetic_search import synthetic_database, synthetic_query  # noqa: E402
from pipeline.search import qpgesture as S  # noqa: E402
from pipeline.search.options import TIE_RULES  # noqa: E402
from pipeline.search.ties import tie_summary  # noqa: E402
from pipeline.search.reference import reference_search  # noqa: E402

BEAT_SPEAKER_WINDOWS = 2250
QUERY_SECONDS = 24.0


def _timed(fn, repeats: int) -> tuple[list[float], object]:
    times, out = [], None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return times, out


def _reference(db: S.MatchingDatabase, query: S.SearchQuery, fast: S.SearchResult, n_steps: int,
               budget_s: float) -> dict:
    """Reference time for the whole query, measured or extrapolated from its first steps."""
    def run(steps: int) -> tuple[float, S.SearchResult]:
        n = min(query.n_codes, steps * S.SearchOptions().step_codes)
        part = replace(query, n_codes=n, text=None if query.text is None else query.text[:n])
        t0 = time.perf_counter()
        out = reference_search(db, part)
        return time.perf_counter() - t0, out

    one, out = run(1)
    steps_run = 1
    if one * n_steps <= budget_s:
        seconds, out = run(n_steps)
        steps_run = n_steps
    else:  # a few more steps so the per-step estimate is not just the first, cheapest step
        steps_run = max(1, min(n_steps, int(budget_s / 6 / one)))
        if steps_run > 1:
            one, out = run(steps_run)
        seconds = one * n_steps / steps_run
    n = len(out.codes)
    agree = bool(np.array_equal(out.codes, fast.codes[:n]) and np.array_equal(out.window, fast.window[:n])
                 and np.array_equal(out.position, fast.position[:n]))
    return {"seconds": seconds, "steps_run": steps_run, "extrapolated": steps_run < n_steps,
            "agrees": agree}


def _tie_statistics(db: S.MatchingDatabase, query: S.SearchQuery, repeats: int) -> dict:
    """Per tie rule, and for all released options: steps a tie decided, full and audio-only, and the time."""
    out = {}
    runs = {rule: S.SearchOptions(tie_rank=rule) for rule in TIE_RULES}
    runs["released"] = S.SearchOptions.released()
    for name, options in runs.items():
        times, full = _timed(lambda options=options: S.search(db, query, options), max(2, repeats // 3))
        audio = S.search(db, query, replace(options, mode="audio_only"))
        f, a = tie_summary(full), tie_summary(audio)
        print(f"{name:>8}: full: {f.line()}; audio_only: {a.decided}/{a.steps} steps; best {min(times) * 1000:.1f} ms")
        out[name] = {"full_decided": f.decided, "full_steps": f.steps, "audio_tied": f.audio_tied,
                     "text_tied": f.text_tied, "audio_only_decided": a.decided, "audio_only_steps": a.steps,
                     "seconds": round(min(times), 4)}
    return out


def main() -> None:
    """Run the benchmark and print its lines and the JSON summary."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=7)
    parser.add_argument("--scales", type=int, nargs="*", default=[1, 4, 16])
    parser.add_argument("--reference-budget", type=float, default=60.0,
                        help="seconds the reference may take before it is run on a few steps and extrapolated")
    parser.add_argument("--windows", type=int, default=BEAT_SPEAKER_WINDOWS,
                        help="4 s windows in the 1x database (one BEAT speaker: 2250)")
    parser.add_argument("--query-seconds", type=float, default=QUERY_SECONDS)
    parser.add_argument("--quick", action="store_true",
                        help="tiny smoke run: 20 windows, a 6 s query, 1 repeat, 1x only, 5 s reference budget")
    args = parser.parse_args()
    if args.quick:
        args.windows, args.query_seconds, args.repeats, args.scales, args.reference_budget = 20, 6.0, 1, [1], 5.0

    load_before = os.getloadavg()
    t0 = time.perf_counter()
    db = synthetic_database(args.windows, seed=0)
    query = synthetic_query(args.query_seconds, seed=1)
    build_s = time.perf_counter() - t0
    n_steps = len(range(0, query.n_codes, 4))
    print(f"database: {db.n_windows} windows ({db.n_windows * 30} code positions, "
          f"{db.n_windows * 26} searchable), {db.n_codes} codes; built in {build_s:.1f} s")
    print(f"query: {args.query_seconds:.0f} s, {query.n_codes} codes, {n_steps} steps; "
          f"Levenshtein backend: {'rapidfuzz' if S._rf_process is not None else 'numpy'}; "
          f"load average {load_before[0]:.2f} on {os.cpu_count()} CPUs")

    cold_t, _ = _timed(lambda: S.search(db, query), 1)  # includes the cached database taps
    times, fast = _timed(lambda: S.search(db, query), args.repeats)
    best, median = min(times), statistics.median(times)
    print(f"search ({args.query_seconds:.0f} s query): best {best * 1000:.1f} ms, median {median * 1000:.1f} ms, "
          f"worst {max(times) * 1000:.1f} ms over {args.repeats} runs; first call {cold_t[0] * 1000:.1f} ms; "
          f"{'meets' if best < 0.25 else 'misses'} the 0.25 s goal")
    modes = {}
    for mode in ("audio_only", "no_phase", "random"):
        t, _ = _timed(lambda mode=mode: S.search(db, query, S.SearchOptions(mode=mode)), max(3, args.repeats // 2))
        modes[mode] = min(t)
    print("other modes (best): " + ", ".join(f"{m} {t * 1000:.1f} ms" for m, t in modes.items()))
    ties = _tie_statistics(db, query, args.repeats)

    ref = _reference(db, query, fast, n_steps, args.reference_budget)
    how = (f"extrapolated from its first {ref['steps_run']} of {n_steps} steps" if ref["extrapolated"]
           else "whole query")
    print(f"reference: {ref['seconds']:.1f} s ({how}); {ref['seconds'] / best:.0f}x the fast search; "
          f"{'same' if ref['agrees'] else 'DIFFERENT'} codes and positions on the steps it ran")

    scaling = {}
    for scale in args.scales:
        big = db if scale == 1 else synthetic_database(args.windows * scale, seed=scale)
        S.search(big, query)  # taps cache
        t, _ = _timed(lambda big=big: S.search(big, query), max(2, args.repeats // 2) if scale > 1 else args.repeats)
        scaling[f"{scale}x"] = min(t)
        base = scaling.get("1x", min(t))
        print(f"scale {scale:>2}x: {big.n_windows} windows, best {min(t) * 1000:.1f} ms "
              f"({min(t) / base:.1f}x the 1x time for {scale}x the data)")
        del big
    load_after = os.getloadavg()
    print(f"load average after: {load_after[0]:.2f} (timings on a shared machine are noisy)")

    print(json.dumps({
        "query_24s_seconds": round(best, 4),
        "query_24s_median_seconds": round(median, 4),
        "query_24s_first_call_seconds": round(cold_t[0], 4),
        "reference_seconds": round(ref["seconds"], 2),
        "reference_ratio": round(ref["seconds"] / best, 1),
        "reference_extrapolated": ref["extrapolated"],
        "reference_steps_run": ref["steps_run"],
        "reference_agrees": ref["agrees"],
        "scaling_seconds": {k: round(v, 4) for k, v in scaling.items()},
        "mode_seconds": {k: round(v, 4) for k, v in modes.items()},
        "ties": ties,
        "db_windows": db.n_windows, "query_codes": query.n_codes, "steps": n_steps,
        "levenshtein_backend": "rapidfuzz" if S._rf_process is not None else "numpy",
        "load_average": [round(load_before[0], 2), round(load_after[0], 2)],
        "cpus": os.cpu_count(),
    }))


if __name__ == "__main__":
    main()
