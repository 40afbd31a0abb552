"""Search-database load: a cold process loading one BEAT speaker's windows (2,250) and 16x that (36,000).

Builds a synthetic warehouse (`warehouse/synthetic_lake.py:build_warehouse`): `--speakers` speakers (16 by default), each with
`--windows` train windows of 4 s (2,250: about one BEAT speaker) in takes of one minute (15 windows plus a
partial one that no database uses), one take cut in halves between train and test and one test take, and
four encoders (gesture codes, phase, audio units, text contexts) with random rows of the stored types,
committed one speaker at a time and compacted, as `encode` leaves a lake. Then, each in a fresh Python
process (`subprocess`, so nothing is warm in the interpreter; the OS file cache is), it times
`load_matching_database` for speaker 1 (1x) and for all speakers (16x):

  * old: the previous design (one temp table of windows, then one joined, ordered query per table, kept
    here as `old_load`);
  * new, no cache: `load_matching_database(..., cache=False)`, the DuckDB path a cache miss runs;
  * new, cold cache: the first load after the cache file is deleted (DuckDB path plus writing the cache);
  * new, cached: the next fresh process, which reads the cache file.

Each process also reports its wall time, imports included. The arrays of every path are compared with the
old path's, array by array. Last line: one JSON object.

    .venv/bin/python bench/search_load.py [--speakers 16] [--windows 2250] [--repeats 3] [--keep DIR]
                                          [--skip-old-at-16x] [--quick]

--quick is a seconds-long smoke run (2 speakers of 30 windows; speaker 1's cold-cache and cached loads, once
each); its figures are meaningless.
Reads nothing from ../shared (everything is synthetic).
"""
from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout, installed or not

from pipeline.contract import (
    AUDIO_GROUPS,
    CODES_PER_WINDOW,
    FRAMES_PER_WINDOW,
    STEPS_PER_WINDOW,
    WINDOW_SECONDS,
)
from warehouse.synthetic_lake import build_warehouse

BEAT_SPEAKER_WINDOWS = 2250


# ---------------------------------------------------------------- the previous design, for comparison

_OLD_WINDOWS_SQL = """
    CREATE OR REPLACE TEMP TABLE db_windows AS
    SELECT t.take_id, t.speaker_id, t.emotion, CAST(r.k AS INTEGER) AS win
    FROM takes t, range(CAST(t.n_frames // {FRAMES_PER_WINDOW} AS BIGINT)) AS r(k)
    WHERE list_contains($speakers, t.speaker_id)
      AND EXISTS (SELECT 1 FROM splits s WHERE s.take_id = t.take_id AND s.split = $split
                  AND s.start_s <= r.k * {WINDOW_SECONDS} + 1e-6 AND (r.k + 1) * {WINDOW_SECONDS} <= s.end_s + 1e-6)
""".format(FRAMES_PER_WINDOW=FRAMES_PER_WINDOW, WINDOW_SECONDS=float(WINDOW_SECONDS))


def old_load(wh, speakers: list[int], split: str = "train"):
    """load_matching_database as it was before the cache: a temp table, then one joined, ordered query per table."""
    from pipeline.search.data import PHASE_VALUES, MatchingDatabase
    from warehouse.catalog import reader
    from warehouse.search_db import LoadedDatabase, choose_encoders

    def rows(con, table, columns, window_of, order, record, expected):
        sql = (f"SELECT {columns} FROM {table} x JOIN db_windows w ON w.take_id = x.take_id AND w.win = {window_of} "
               f"WHERE x.encoder_id = $e ORDER BY x.take_id, {order}")
        t = con.sql(sql, params={"e": record.encoder_id}).to_arrow_table()
        assert t.num_rows == expected, (table, t.num_rows, expected)
        return t

    def fixed(column):
        arr = column.combine_chunks()
        flat = np.array(arr.flatten().to_numpy(), np.float32)
        return flat.reshape(len(arr), -1) if len(arr) else flat.reshape(0, 0)

    enc = choose_encoders(wh)
    con = reader(wh)
    try:
        con.execute(_OLD_WINDOWS_SQL, {"speakers": [int(s) for s in speakers], "split": split})
        windows = con.sql("SELECT take_id, win, emotion FROM db_windows ORDER BY take_id, win").fetchnumpy()
        n = len(windows["take_id"])
        codes = rows(con, "gesture_codes", "x.code", f"x.code_index // {CODES_PER_WINDOW}", "x.code_index",
                     enc.gesture, n * CODES_PER_WINDOW)
        units = rows(con, "audio_units", "x.g0, x.g1", 'x."window"', 'x."window", x.step', enc.audio,
                     n * STEPS_PER_WINDOW)
        phase = rows(con, "phase", "x.phase, x.amplitude", f"x.frame // {FRAMES_PER_WINDOW}", "x.frame",
                     enc.phase, n * FRAMES_PER_WINDOW)
        text = rows(con, "text_context", "x.embedding", f"x.code_index // {CODES_PER_WINDOW}", "x.code_index",
                    enc.text, n * CODES_PER_WINDOW)
        text = fixed(text.column("embedding")).reshape(n, CODES_PER_WINDOW, -1)
        sig = con.sql("SELECT signature FROM code_signatures WHERE encoder_id = $e ORDER BY code",
                      params={"e": enc.gesture.encoder_id}).to_arrow_table()
    finally:
        con.execute("DROP TABLE IF EXISTS db_windows")
    n_codes = int(enc.gesture.n_codes)
    code_array = codes.column("code").to_numpy().astype(np.int16).reshape(n, CODES_PER_WINDOW)
    frequency = np.bincount(code_array.ravel(), minlength=n_codes).astype(np.float64) / code_array.size
    phase16 = np.concatenate([fixed(phase.column("phase")), fixed(phase.column("amplitude"))], axis=1)
    db = MatchingDatabase(
        codes=code_array,
        audio_units=np.stack([units.column("g0").to_numpy(), units.column("g1").to_numpy()], -1)
        .astype(np.int16).reshape(n, STEPS_PER_WINDOW, AUDIO_GROUPS),
        text=text, phase=phase16.reshape(n, FRAMES_PER_WINDOW, PHASE_VALUES).astype(np.float32),
        take_ids=np.asarray(windows["take_id"], dtype=object),
        start_s=np.asarray(windows["win"], np.float64) * WINDOW_SECONDS,
        signatures=fixed(sig.column("signature")).reshape(n_codes, -1), code_frequency=frequency)
    return LoadedDatabase(db, enc, sorted(int(s) for s in speakers), split, np.asarray(windows["take_id"], object),
                          np.asarray(windows["win"], np.int64), np.asarray(windows["emotion"], object))


# ---------------------------------------------------------------- cold processes

REPO = Path(__file__).resolve().parents[1]
_CHILD = """
import json, sys, time, zlib
t0 = time.perf_counter()
sys.path.insert(0, {repo!r}); sys.path.insert(0, {bench!r})
import numpy as np
from warehouse.store import Warehouse
from warehouse.search_db import load_matching_database
mode, root, speakers = {mode!r}, {root!r}, {speakers!r}
if mode == "old":
    from search_load import old_load
t1 = time.perf_counter()
wh = Warehouse(root)
loaded = old_load(wh, speakers) if mode == "old" else load_matching_database(wh, speakers, cache=mode != "nocache")
t2 = time.perf_counter()
db = loaded.db
digest = {{name: zlib.crc32(np.ascontiguousarray(getattr(db, name)).tobytes()) for name in
          ("codes", "audio_units", "text", "phase", "start_s", "signatures", "code_frequency")}}
digest["take_ids"] = zlib.crc32("\\n".join(map(str, db.take_ids)).encode())
digest["window_index"] = zlib.crc32(np.asarray(loaded.window_index, np.int64).tobytes())
digest["window_emotion"] = zlib.crc32("\\n".join(map(str, loaded.window_emotion)).encode())
print(json.dumps({{"import_s": t1 - t0, "load_s": t2 - t1, "windows": db.n_windows, "digest": digest}}))
"""


def cold_load(mode: str, root: Path, speakers: list[int]) -> dict:
    """One fresh Python process that imports, opens the warehouse and loads; its times and array digests."""
    code = _CHILD.format(repo=str(REPO), bench=str(REPO / "bench"), mode=mode, root=str(root), speakers=speakers)
    env = {**os.environ, "PREFECT_SERVER_ANALYTICS_ENABLED": "false", "DO_NOT_TRACK": "1"}
    t0 = time.perf_counter()
    out = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True, env=env, cwd=REPO)
    wall = time.perf_counter() - t0
    if out.returncode != 0:
        raise RuntimeError(f"{mode} load of speakers {speakers} failed:\n{out.stderr[-3000:]}")
    result = json.loads(out.stdout.strip().splitlines()[-1])
    result["wall_s"] = wall
    return result


def measure(root: Path, speakers: list[int], repeats: int, with_old: bool, nocache: bool = True) -> dict:
    """Median cold-process times of each path for one database; whether every path read the old path's arrays."""
    cache = root / "cache" / "search_db"
    runs: dict[str, list[dict]] = {}
    for _ in range(repeats):
        if nocache:
            runs.setdefault("nocache", []).append(cold_load("nocache", root, speakers))
        shutil.rmtree(cache, ignore_errors=True)
        runs.setdefault("cold_cache", []).append(cold_load("cache", root, speakers))
        runs.setdefault("cached", []).append(cold_load("cache", root, speakers))
    if with_old:
        runs["old"] = [cold_load("old", root, speakers)]
    out: dict = {"windows": runs["cached"][0]["windows"]}
    reference = runs["old"][0]["digest"] if with_old else runs["cold_cache"][0]["digest"]
    out["same_arrays"] = all(r["digest"] == reference for rs in runs.values() for r in rs)
    for mode, rs in runs.items():
        out[mode] = {"load_s": round(statistics.median(r["load_s"] for r in rs), 3),
                     "wall_s": round(statistics.median(r["wall_s"] for r in rs), 3),
                     "import_s": round(statistics.median(r["import_s"] for r in rs), 3), "runs": len(rs)}
    if with_old:
        for mode in (m for m in ("nocache", "cold_cache", "cached") if m in out):
            out[f"old_over_{mode}"] = round(out["old"]["load_s"] / out[mode]["load_s"], 1)
    files = list(cache.glob("*.sdb"))
    out["cache_bytes"] = sum(p.stat().st_size for p in files)
    return out


def _line(label: str, r: dict) -> str:
    parts = [f"{label}: {r['windows']} windows"]
    for mode in ("old", "nocache", "cold_cache", "cached"):
        if mode in r:
            parts.append(f"{mode} {r[mode]['load_s']:.2f} s (process {r[mode]['wall_s']:.1f} s)")
    ratios = ", ".join(f"old/{m} {r[f'old_over_{m}']}x" for m in ("nocache", "cold_cache", "cached")
                       if f"old_over_{m}" in r)
    return "; ".join(parts) + (f"; {ratios}" if ratios else "") + \
        f"; cache file {r['cache_bytes'] / 2**20:.0f} MiB; same arrays as {'old' if 'old' in r else 'cold_cache'}: " \
        f"{r['same_arrays']}"


def main() -> None:
    """Build (or reuse with --keep) the warehouse, time every path at 1x and 16x, print the JSON summary."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--speakers", type=int, default=16, help="speakers in the warehouse; the large load takes all")
    ap.add_argument("--windows", type=int, default=BEAT_SPEAKER_WINDOWS, help="train windows per speaker")
    ap.add_argument("--repeats", type=int, default=3, help="cold processes per path (median); the old path runs once")
    ap.add_argument("--keep", type=Path, help="build the warehouse in DIR and keep it (a later run reuses it)")
    ap.add_argument("--skip-old-at-16x", action="store_true",
                    help="leave out the old path's large load (minutes: it grows with the rows it joins)")
    ap.add_argument("--quick", action="store_true", help="smoke run: 2 speakers of 30 windows, one repeat")
    args = ap.parse_args()
    if args.quick:
        args.speakers, args.windows, args.repeats = 2, 30, 1
    load_before = os.getloadavg()
    tmp_ctx = tempfile.TemporaryDirectory() if args.keep is None else None
    root = (Path(tmp_ctx.name) if tmp_ctx else args.keep.resolve()) / f"wh_{args.speakers}x{args.windows}"
    try:
        marker = root / "synthetic.json"
        if marker.is_file():
            built = json.loads(marker.read_text())
            print(f"reusing {root}")
        else:
            shutil.rmtree(root, ignore_errors=True)
            built = build_warehouse(root, args.speakers, args.windows)
            marker.write_text(json.dumps(built))
        print(f"warehouse: {args.speakers} speakers x {args.windows} train windows, {built['rows']:,} rows, "
              f"{built['data_bytes'] / 2**20:.0f} MiB of Parquet, built in {built['build_seconds']:.0f} s; "
              f"{os.cpu_count()} CPUs, load average {load_before[0]:.2f}", flush=True)
        small = measure(root, [1], args.repeats, with_old=not args.quick, nocache=not args.quick)
        print(_line("1x (speaker 1)", small), flush=True)
        big = None
        if not args.quick:  # the smoke run: speaker 1's cold-cache and cached loads only
            big = measure(root, list(range(1, args.speakers + 1)), args.repeats, with_old=not args.skip_old_at_16x)
            print(_line(f"{args.speakers}x (all speakers)", big), flush=True)
    finally:
        if tmp_ctx:
            tmp_ctx.cleanup()
    load_after = os.getloadavg()
    goals = {"1x_cached_under_1s": small["cached"]["load_s"] <= 1.0,
             "large_cached_under_5s": big["cached"]["load_s"] <= 5.0 if big else None}
    print(f"goals: 1x cached load <= 1 s: {goals['1x_cached_under_1s']}; {args.speakers}x cached load <= 5 s: "
          f"{goals['large_cached_under_5s']}; load average {load_before[0]:.2f} -> {load_after[0]:.2f} "
          "(timings on a shared machine are noisy)")
    print(json.dumps({"quick": args.quick, "speakers": args.speakers, "windows_per_speaker": args.windows,
                      "build": built, "small": small, "large": big, "goals": goals,
                      "load_average": [round(load_before[0], 2), round(load_after[0], 2)], "cpus": os.cpu_count()}))


if __name__ == "__main__":
    main()
