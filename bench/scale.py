"""Warehouse at scale: ingest, code-statistics views, maintain and search-database load at 1x..100x the demo corpus.

One run builds a fresh warehouse per scale from N copies of the demo corpus (9 one-minute takes of speakers 2
and 10). The copies are symlinks to the demo's files under new BEAT take names (`2_scott_0_9_9` -> copy k is
`2_scott_0_9_<9+k>`: the split and emotion come from the start id, so every copy keeps its original's), each
under its speaker's folder. Per scale it measures:

  * the real ingest flow (`run_ingest`) in takes/s with `threads`, and with `dask-local:2` at --dask-scales;
  * the derived rows of the code-statistics views: at 1x the encoders are trained (`run_train`) and the takes
    encoded (`run_encode`); a larger warehouse gets the trained encoders (rows, code signatures, checkpoints)
    and every copy the 1x rows of the take it copies (new take_id and take_commit_id), committed one take and
    encoder at a time through `Warehouse.commit_derived` as the encode flow's task does, then `compact` once.
    Running the models on every copy would take most of the run (the 1x encode's per-take time, printed,
    projects it); the copies are what `encode` would store: a real `run_encode` on the first copied scale
    finds every (encoder, take) done and skips it (checked and printed);
  * the median warm latency of each ready query (split_minutes, speaker_minutes, top_codes(2, 15),
    codebook_usage, audio_unit_usage, phase_amplitude) through `warehouse.catalog.connect`, right after the
    ingest and encode, and again after `maintain(keep_days=0)`; data files before and after maintain;
  * `load_matching_database(wh, [2], "train")`, against a peer in the same run: the same tables exported to
    plain Parquet (DuckDB COPY) and the same rows and columns read back by the same SQL into the same arrays.

Goals (the project's scale issue): 100x ingest at least as many takes/s as 1x; every query under 100 ms at
50x right after the ingest and at 100x after maintain. Growth from 10x to 100x (or between the two largest
scales run) is printed as an exponent, log(t_b / t_a) / log(b / a): 1 linear, below 1 better than linear.
Takes/s use the flow's own seconds (its summary: discovery to compaction, including for dask-local the
workers' start, which happens inside the flow), not the process's one-off Prefect start; wall-clock takes/s
are printed beside them. Last stdout line: one JSON object.

    .venv/bin/python bench/scale.py [--scales 1,10,50,100] [--dask-scales 1,10] [--steps 20]
                                    [--repeats 5] [--load-repeats 3] [--keep DIR] [--quick] [--full-beat]

--full-beat adds the scale of full BEAT, 76 h of one-minute takes (507x: 4,563 takes, about 18 GB of lake), and
every run prints the projection of its largest scale to 76 h (ingest and maintain, grown by the exponent
between its two largest scales, or linearly where that exponent is below 1: fixed costs amortising between
small scales say nothing of larger ones). The derived rows of a copied scale are committed 64 (take, encoder) pairs
per transaction: copying them is set-up, not a figure of the issue.

--scales picks the scales (1x is always built: the others copy its encoders and rows). --dask-scales names
the scales also ingested with dask-local:2; by default 1x and 10x only: on 2 cores dask-local:2 ingests about
half as many takes/s as threads, so 50x and 100x would add some 25 minutes. --keep DIR builds in DIR and
keeps the warehouses and source trees there. --quick is a smoke run well under a minute: 2 takes of 5 s at
1x and 2x, 1 training step, each query timed once, no dask-local run, OpenMP threads that sleep when
idle (OMP_WAIT_POLICY=PASSIVE unless set); its figures are meaningless. Reads nothing from
../shared (all takes are synthetic), so GESTUREDB_SHARED changes nothing here.
"""
from __future__ import annotations

import os
import sys

os.environ.setdefault("PREFECT_LOGGING_LEVEL", "WARNING")
os.environ.setdefault("PREFECT_SERVER_ANALYTICS_ENABLED", "false")
os.environ.setdefault("DO_NOT_TRACK", "1")
if "--quick" in sys.argv[1:]:
    # Read by OpenMP when torch loads, before the arguments are parsed: idle torch threads of the smoke run sleep
    # instead of spinning, which on a busy machine made its 1-step training and encoding several times slower.
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")

import argparse
import json
import math
import shutil
import statistics
import tempfile
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import duckdb
import numpy as np
import pyarrow as pa
import pyarrow.compute as pc

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout, installed or not

from flows.demo import demo_takes
from flows.encode import run_encode
from flows.ingest import run_ingest
from flows.train import run_train
from pipeline.contract import (
    AUDIO_GROUPS,
    CODES_PER_WINDOW,
    FRAMES_PER_WINDOW,
    STEPS_PER_WINDOW,
    TEXT_DIM,
    WINDOW_SECONDS,
)
from pipeline.datasets.beat.names import parse_take_name
from pipeline.demo.corpus import DemoTake, write_demo_corpus
from pipeline.search.qpgesture import MatchingDatabase
from schemas import table_spec
from schemas.tables import DERIVED_TABLES
from warehouse.catalog import connect
from warehouse.features import list_takes
from warehouse.lake import current_snapshot
from warehouse.maintenance import compact, data_file_count, maintain
from warehouse.search_db import load_matching_database
from warehouse.store import Warehouse

QUERIES = {
    "split_minutes": "SELECT * FROM split_minutes",
    "speaker_minutes": "SELECT * FROM speaker_minutes",
    "top_codes(2, 15)": "SELECT * FROM top_codes(2, 15)",
    "codebook_usage": "SELECT * FROM codebook_usage",
    "audio_unit_usage": "SELECT * FROM audio_unit_usage",
    "phase_amplitude": "SELECT * FROM phase_amplitude",
}
QUERY_GOAL_MS = 100.0
SEARCH_SPEAKERS, SEARCH_SPLIT = [2], "train"
THREADS, DASK = "threads", "dask-local:2"
DERIVED_GROUP = 64  # (take, encoder) pairs per commit when derived rows are copied
FULL_BEAT_HOURS = 76  # BEAT's size: 76 h of mocap (60 h English)
# What the matching database reads, exported as they are for the plain-Parquet peer.
PEER_TABLES = ("takes", "splits", "gesture_codes", "audio_units", "phase", "text_context", "code_signatures")


# ---------------------------------------------------------------- corpus

def copy_name(take_id: str, k: int) -> str:
    """Copy k of a take: its end id plus k, so start id (split, emotion), speaker and type stay the same."""
    n = parse_take_name(take_id)
    return f"{n.speaker_id}_{n.speaker_name}_{n.recording_type}_{n.start_id}_{n.end_id + k}"


def make_sources(base: Path, out: Path, copies: int) -> dict[str, str]:
    """A BEAT tree of `copies` symlinked copies of every take under `base`; returns copy -> original take_id."""
    origin: dict[str, str] = {}
    for path in sorted(base.glob("*/*")):  # a handful of files per take, looped over takes only
        take_id, speaker_dir = path.stem, path.parent.name
        (out / speaker_dir).mkdir(parents=True, exist_ok=True)
        for k in range(copies):
            name = copy_name(take_id, k)
            (out / speaker_dir / f"{name}{path.suffix}").symlink_to(path.resolve())
            origin[name] = take_id
    return origin


# ---------------------------------------------------------------- ingest

@dataclass
class IngestRun:
    """One ingest of one scale with one runner."""

    runner: str
    takes: int
    flow_s: float
    wall_s: float

    @property
    def takes_per_s(self) -> float:
        return self.takes / self.flow_s

    def summary(self) -> dict:
        return {"takes": self.takes, "flow_seconds": round(self.flow_s, 3), "wall_seconds": round(self.wall_s, 3),
                "takes_per_s": round(self.takes_per_s, 3), "wall_takes_per_s": round(self.takes / self.wall_s, 3)}


def ingest(source: Path, warehouse: Path, runner: str, expected: int) -> IngestRun:
    """The real ingest flow into a fresh warehouse; every take must commit."""
    t0 = time.perf_counter()
    summary = run_ingest(source, warehouse, runner=runner, quiet=True)
    wall = time.perf_counter() - t0
    if summary.count("ok") != expected:
        raise RuntimeError(f"{runner} ingest of {source}: {summary.line}")
    return IngestRun(runner, expected, summary.seconds, wall)


# ---------------------------------------------------------------- derived rows

@dataclass
class BaseRows:
    """What the 1x warehouse's train and encode stored, to give a larger warehouse."""

    root: Path
    encoders: pa.Table
    signatures: pa.Table
    # original take_id -> encoder_id -> table -> rows in the spec's schema
    derived: dict[str, dict[str, dict[str, pa.Table]]] = field(default_factory=dict)


def _as_spec(name: str, rows: pa.Table) -> pa.Table:
    """Rows read back from the lake in the schema `Warehouse` writes (fixed-size lists, no partition column)."""
    spec = table_spec(name)
    return rows.select(spec.column_names).cast(spec.schema)


def read_base(wh: Warehouse) -> BaseRows:
    """The encoders, their code signatures and every take's derived rows of a trained, encoded warehouse."""
    base = BaseRows(wh.root, _as_spec("encoders", wh.read("encoders")),
                    _as_spec("code_signatures", wh.read("code_signatures")))
    for name in DERIVED_TABLES:
        rows = _as_spec(name, wh.read(name))
        keys = pc.binary_join_element_wise(rows["take_id"], rows["encoder_id"], "\x00")
        for key in pc.unique(keys).to_pylist():  # one (take, encoder) pair at a time: a few dozen at 1x
            take_id, encoder_id = key.split("\x00")
            part = rows.filter(pc.equal(keys, key))
            base.derived.setdefault(take_id, {}).setdefault(encoder_id, {})[name] = part
    return base


def _retarget(rows: pa.Table, take_id: str, take_commit_id: str) -> pa.Table:
    """The same rows for another take commit."""
    n = rows.num_rows
    for col, value in (("take_id", take_id), ("take_commit_id", take_commit_id)):
        rows = rows.set_column(rows.schema.get_field_index(col), rows.schema.field(col), pa.repeat(value, n))
    return rows


def copy_derived(base: BaseRows, wh: Warehouse, origin: dict[str, str]) -> dict:
    """Give `wh` the base's encoders and each take the base rows of the take it copies, as `encode` stores them."""
    t0 = time.perf_counter()
    shutil.copytree(base.root / "models", wh.root / "models", dirs_exist_ok=True)
    # As if trained on this lake now (the 1x lake's snapshot ids mean nothing here): maintain then keeps the
    # training snapshot, as after a real train. Registered encoders (text) have none and keep none.
    trained_on = base.encoders["train_snapshot"]
    now = pa.scalar(current_snapshot(wh.connection()), pa.int64())
    encoders = base.encoders.set_column(base.encoders.schema.get_field_index("train_snapshot"),
                                        base.encoders.schema.field("train_snapshot"),
                                        pc.if_else(pc.is_null(trained_on), trained_on, now))
    for eid in encoders["encoder_id"].to_pylist():
        wh.write_global("encoders", eid, encoders.filter(pc.equal(encoders["encoder_id"], eid)))
        sigs = base.signatures.filter(pc.equal(base.signatures["encoder_id"], eid))
        if sigs.num_rows:
            wh.write_global("code_signatures", eid, sigs)
    commits = rows = 0
    group: list = []
    for take in list_takes(wh):  # a group commit per DERIVED_GROUP (take, encoder) pairs: the copy is set-up
        for eid, tables in base.derived[origin[take.take_id]].items():
            out = {name: _retarget(t, take.take_id, take.commit_id) for name, t in tables.items()}
            group.append((take.speaker_id, take.take_id, eid, out))
            rows += sum(t.num_rows for t in out.values())
            if len(group) == DERIVED_GROUP:
                wh.commit_derived_many(group)
                commits, group = commits + 1, []
    if group:
        wh.commit_derived_many(group)
        commits += 1
    commit_s = time.perf_counter() - t0
    t1 = time.perf_counter()
    compact(wh)  # as the encode flow ends
    compact_s = time.perf_counter() - t1
    return {"how": "copied", "seconds": round(commit_s + compact_s, 3), "commit_seconds": round(commit_s, 3),
            "compact_seconds": round(compact_s, 3), "commits": commits, "rows": rows,
            "commits_per_s": round(commits / commit_s, 2)}


def train_and_encode(wh: Warehouse, steps: int) -> dict:
    """The real train and encode flows on the 1x warehouse."""
    t0 = time.perf_counter()
    encoders = run_train(wh.root, profile="small", steps=steps, quiet=True)
    train_s = time.perf_counter() - t0
    t0 = time.perf_counter()
    summary = run_encode(wh.root, quiet=True)
    encode_s = time.perf_counter() - t0
    if summary.count("failed") or not summary.count("ok"):
        raise RuntimeError(summary.line)
    task_s = sum(o.seconds for o in summary.outcomes)
    rows = sum(o.rows for o in summary.outcomes)
    return {"how": "run_train + run_encode", "train_seconds": round(train_s, 3), "seconds": round(encode_s, 3),
            "encoders": encoders, "commits": summary.count("ok"), "rows": rows,
            "encode_task_seconds": round(task_s, 3)}


def encode_skips_all(wh: Warehouse) -> tuple[bool, float]:
    """True when the real encode flow finds every (encoder, take) of `wh` already stored."""
    t0 = time.perf_counter()
    summary = run_encode(wh.root, quiet=True)
    return summary.count("skipped") == len(summary.outcomes) > 0, time.perf_counter() - t0


# ---------------------------------------------------------------- reads

def _median_s(fn: Callable[[], object], repeats: int, warm_up: bool = True) -> float:
    """Median seconds of `repeats` calls, after one unmeasured call unless the caller has just made one."""
    if warm_up:
        fn()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times)


def query_latencies(wh: Warehouse, repeats: int) -> dict[str, float]:
    """Median warm ms of each ready query on one read-only connection (views and macros ready)."""
    con = connect(wh)
    try:
        return {name: round(_median_s(lambda sql=sql: con.sql(sql).to_arrow_table(), repeats) * 1000, 2)
                for name, sql in QUERIES.items()}
    finally:
        con.close()


def export_parquet(wh: Warehouse, out: Path) -> None:
    """The tables the matching database reads, each as one plain Parquet file."""
    out.mkdir(parents=True, exist_ok=True)
    con = connect(wh)
    try:
        for table in PEER_TABLES:
            con.execute(f"COPY (SELECT * FROM \"{table}\") TO '{out / table}.parquet' (FORMAT parquet)")
    finally:
        con.close()


def _floats(column: pa.ChunkedArray) -> np.ndarray:
    """(rows, width) float32 of a list column."""
    arr = column.combine_chunks()
    return np.asarray(arr.flatten().to_numpy(), np.float32).reshape(len(arr), -1)


def peer_load(folder: Path, ids: dict[str, str | None], n_codes: int, speakers: list[int],
              split: str) -> MatchingDatabase:
    """The matching database from plain Parquet: the same windows, rows, columns, order and arrays."""
    con = duckdb.connect()
    try:
        for table in PEER_TABLES:
            con.execute(f"CREATE VIEW \"{table}\" AS SELECT * FROM read_parquet('{folder / table}.parquet')")
        con.execute(f"""
            CREATE TEMP TABLE db_windows AS
            SELECT t.take_id, t.speaker_id, t.emotion, CAST(r.k AS INTEGER) AS win
            FROM takes t, range(CAST(t.n_frames // {FRAMES_PER_WINDOW} AS BIGINT)) AS r(k)
            WHERE list_contains($speakers, t.speaker_id)
              AND EXISTS (SELECT 1 FROM splits s WHERE s.take_id = t.take_id AND s.split = $split
                          AND s.start_s <= r.k * {float(WINDOW_SECONDS)} + 1e-6
                          AND (r.k + 1) * {float(WINDOW_SECONDS)} <= s.end_s + 1e-6)""",
                    {"speakers": speakers, "split": split})
        windows = con.sql("SELECT take_id, win, emotion FROM db_windows ORDER BY take_id, win").fetchnumpy()
        n = len(windows["take_id"])

        def rows(table: str, columns: str, window_of: str, order: str, encoder: str) -> pa.Table:
            return con.sql(f"SELECT {columns} FROM {table} x JOIN db_windows w ON w.take_id = x.take_id "
                           f"AND w.win = {window_of} WHERE x.encoder_id = $e ORDER BY x.take_id, {order}",
                           params={"e": encoder}).to_arrow_table()

        codes = rows("gesture_codes", "x.code", f"x.code_index // {CODES_PER_WINDOW}", "x.code_index", ids["gesture"])
        units = rows("audio_units", "x.g0, x.g1", 'x."window"', 'x."window", x.step', ids["audio"])
        phase = rows("phase", "x.phase, x.amplitude", f"x.frame // {FRAMES_PER_WINDOW}", "x.frame", ids["phase"])
        if ids.get("text"):
            text = _floats(rows("text_context", "x.embedding", f"x.code_index // {CODES_PER_WINDOW}",
                                "x.code_index", ids["text"])["embedding"]).reshape(n, CODES_PER_WINDOW, -1)
        else:
            text = np.zeros((n, CODES_PER_WINDOW, TEXT_DIM), np.float32)
        sig = con.sql("SELECT signature FROM code_signatures WHERE encoder_id = $e ORDER BY code",
                      params={"e": ids["gesture"]}).to_arrow_table()
    finally:
        con.close()
    code_array = codes["code"].to_numpy().reshape(n, CODES_PER_WINDOW)
    # rarity counts the database's own codes: those of its windows
    frequency = np.bincount(code_array.ravel().astype(np.int64), minlength=n_codes).astype(np.float64)
    return MatchingDatabase(
        codes=code_array,
        audio_units=np.stack([units["g0"].to_numpy(), units["g1"].to_numpy()], -1)
        .reshape(n, STEPS_PER_WINDOW, AUDIO_GROUPS),
        text=text, phase=np.concatenate([_floats(phase["phase"]), _floats(phase["amplitude"])], 1)
        .reshape(n, FRAMES_PER_WINDOW, -1),
        take_ids=np.asarray(windows["take_id"], object), start_s=np.asarray(windows["win"], np.float64) * WINDOW_SECONDS,
        signatures=_floats(sig["signature"]), code_frequency=frequency / max(code_array.size, 1))


def _same_database(a: MatchingDatabase, b: MatchingDatabase) -> bool:
    """The peer read the same rows: every array of the two databases is equal."""
    names = ("codes", "audio_units", "text", "phase", "take_ids", "start_s", "signatures", "code_frequency")
    return all(np.array_equal(getattr(a, k), getattr(b, k)) for k in names)


def search_load(wh: Warehouse, folder: Path, repeats: int) -> dict:
    """Median load time of the matching database from the lake and from the plain-Parquet peer."""
    loaded = load_matching_database(wh, SEARCH_SPEAKERS, SEARCH_SPLIT, cache=False)
    ids = loaded.encoders.ids()
    t0 = time.perf_counter()
    export_parquet(wh, folder)
    export_s = time.perf_counter() - t0
    n_codes = int(loaded.encoders.gesture.n_codes)
    same = _same_database(loaded.db, peer_load(folder, ids, n_codes, SEARCH_SPEAKERS, SEARCH_SPLIT))
    # The loads above warmed both (each load opens its own connection: only the OS file cache stays warm);
    # at 100x one load takes tens of seconds, so no further warm-up.
    lake_s = _median_s(lambda: load_matching_database(wh, SEARCH_SPEAKERS, SEARCH_SPLIT, cache=False), repeats, warm_up=False)
    peer_s = _median_s(lambda: peer_load(folder, ids, n_codes, SEARCH_SPEAKERS, SEARCH_SPLIT), repeats,
                       warm_up=False)
    shutil.rmtree(folder)
    return {"windows": int(loaded.db.codes.shape[0]), "lake_seconds": round(lake_s, 4),
            "parquet_seconds": round(peer_s, 4), "ratio_lake_vs_parquet": round(lake_s / peer_s, 2),
            "peer_same_arrays": same, "export_seconds": round(export_s, 3)}


def disk_files(wh: Warehouse) -> int:
    """Parquet files under the lake's data folder: the current ones plus those no cleanup has deleted yet."""
    return sum(1 for _ in (wh.root / "data").rglob("*.parquet"))


# ---------------------------------------------------------------- one scale

def run_scale(scale: int, corpus: Path, tmp: Path, args: argparse.Namespace, base: BaseRows | None,
              n_base: int, check_skip: bool) -> tuple[dict, BaseRows | None, Warehouse]:
    """Everything measured at one scale; at 1x also the base rows the larger scales copy."""
    out: dict = {"scale": scale}
    src = tmp / f"src_{scale}x"
    origin = make_sources(corpus, src, scale)
    out["takes"] = len(origin)
    runs = {THREADS: ingest(src, tmp / f"wh_{scale}x", THREADS, len(origin))}
    if scale in args.dask_scales:
        runs[DASK] = ingest(src, tmp / f"wh_{scale}x_dask", DASK, len(origin))
        Warehouse(tmp / f"wh_{scale}x_dask").close()  # the flow's own connection, in this thread
        if not args.keep:
            shutil.rmtree(tmp / f"wh_{scale}x_dask")
    out["ingest"] = {r: run.summary() for r, run in runs.items()}
    wh = Warehouse(tmp / f"wh_{scale}x")
    out["files_after_ingest"] = data_file_count(wh)

    if base is None:
        out["derived"] = train_and_encode(wh, args.steps)
        base = read_base(wh)
        per_take = out["derived"]["encode_task_seconds"] / n_base
        out["derived"]["encode_task_seconds_per_take"] = round(per_take, 3)
    else:
        out["derived"] = copy_derived(base, wh, origin)
        if check_skip:
            skipped, seconds = encode_skips_all(wh)
            out["derived"]["real_encode_skips_all"] = skipped
            out["derived"]["real_encode_check_seconds"] = round(seconds, 3)
            if not skipped:
                raise RuntimeError(f"{scale}x: run_encode re-encoded copied rows: they differ from what it stores")

    out["files_before_maintain"] = data_file_count(wh)
    out["disk_files_before_maintain"] = disk_files(wh)
    out["query_ms_before_maintain"] = query_latencies(wh, args.repeats)
    out["search_db"] = search_load(wh, tmp / f"peer_{scale}x", args.load_repeats)
    t0 = time.perf_counter()
    report = maintain(wh, keep_days=0)
    out["maintain_seconds"] = round(time.perf_counter() - t0, 3)
    out["maintain_step_seconds"] = report.step_seconds
    out["files_after_maintain"] = data_file_count(wh)
    out["disk_files_after_maintain"] = disk_files(wh)
    out["snapshots_expired"] = len(report.expired)
    out["query_ms_after_maintain"] = query_latencies(wh, args.repeats)
    # maintain has just written the files it merged, so they are in the OS cache already
    out["search_db"]["lake_seconds_after_maintain"] = round(_median_s(
        lambda: load_matching_database(wh, SEARCH_SPEAKERS, SEARCH_SPLIT, cache=False), args.load_repeats, warm_up=False), 4)
    if not args.keep:
        shutil.rmtree(src)
    return out, base, wh


# ---------------------------------------------------------------- summary

def growth(results: dict[int, dict]) -> dict:
    """Exponent of each cost's growth between 10x and 100x (else the two largest scales run)."""
    scales = sorted(results)
    if len(scales) < 2:
        return {}
    a, b = (10, 100) if {10, 100} <= set(scales) else (scales[-2], scales[-1])
    ra, rb = results[a], results[b]

    def exp(x: float, y: float) -> float | None:
        return round(math.log(y / x) / math.log(b / a), 3) if x > 0 and y > 0 else None

    figures = {"ingest_threads_flow_seconds": (ra["ingest"][THREADS]["flow_seconds"],
                                               rb["ingest"][THREADS]["flow_seconds"]),
               "derived_rows_seconds": (ra["derived"]["seconds"], rb["derived"]["seconds"]),
               "maintain_seconds": (ra["maintain_seconds"], rb["maintain_seconds"]),
               "search_db_lake_seconds": (ra["search_db"]["lake_seconds"], rb["search_db"]["lake_seconds"]),
               "search_db_parquet_seconds": (ra["search_db"]["parquet_seconds"], rb["search_db"]["parquet_seconds"]),
               "files_before_maintain": (ra["files_before_maintain"], rb["files_before_maintain"]),
               "files_after_maintain": (ra["files_after_maintain"], rb["files_after_maintain"]),
               "disk_files_before_maintain": (ra["disk_files_before_maintain"], rb["disk_files_before_maintain"])}
    for step in set(ra["maintain_step_seconds"]) & set(rb["maintain_step_seconds"]):
        figures[f"maintain_{step}_seconds"] = (ra["maintain_step_seconds"][step], rb["maintain_step_seconds"][step])
    if DASK in ra["ingest"] and DASK in rb["ingest"]:
        figures["ingest_dask_flow_seconds"] = (ra["ingest"][DASK]["flow_seconds"], rb["ingest"][DASK]["flow_seconds"])
    for when in ("before_maintain", "after_maintain"):
        for q in QUERIES:
            figures[f"query_{q}_{when}_ms"] = (ra[f"query_ms_{when}"][q], rb[f"query_ms_{when}"][q])
    return {"from": f"{a}x", "to": f"{b}x", "exponents": {k: exp(x, y) for k, (x, y) in figures.items()}}


def projection(results: dict[int, dict], base_minutes: float) -> dict:
    """Ingest and maintain of 76 h (full BEAT) from the largest scale run, grown by the exponent measured between
    the two largest scales, at least 1 (linear); the largest scale's own figure when it is 76 h."""
    scales = sorted(results)
    b = scales[-1]
    minutes_b = base_minutes * b
    target = FULL_BEAT_HOURS * 60
    exps = growth(results).get("exponents", {}) if len(scales) > 1 else {}
    out = {"from_scale": f"{b}x", "from_minutes": round(minutes_b, 1), "to_minutes": target}
    for name, seconds, key in (("ingest_seconds", results[b]["ingest"][THREADS]["flow_seconds"],
                                "ingest_threads_flow_seconds"),
                               ("maintain_seconds", results[b]["maintain_seconds"], "maintain_seconds")):
        # at least linear: a smaller exponent between small scales is fixed costs amortising, which stops
        e = max(exps.get(key) or 1.0, 1.0)
        out[name] = round(seconds * (target / minutes_b) ** e, 1)
        out[f"{name}_exponent"] = e
    out["ingest_take_minutes_per_s"] = round(target / out["ingest_seconds"], 2)
    out["pass_ingest_under_10_min"] = out["ingest_seconds"] < 600
    return out


def goals(results: dict[int, dict]) -> dict:
    """Pass/fail of each goal of the issue; null where its scale was not run."""
    out: dict = {}
    if 1 in results and 100 in results:
        ratio = results[100]["ingest"][THREADS]["takes_per_s"] / results[1]["ingest"][THREADS]["takes_per_s"]
        out["ingest_100x_takes_per_s_vs_1x"] = {"ratio": round(ratio, 3), "pass": ratio >= 1.0}
    else:
        out["ingest_100x_takes_per_s_vs_1x"] = {"ratio": None, "pass": None, "note": "100x not run"}
    for key, scale, when in (("queries_50x_after_ingest_under_100ms", 50, "before_maintain"),
                             ("queries_100x_after_maintain_under_100ms", 100, "after_maintain")):
        if scale in results:
            worst = max(results[scale][f"query_ms_{when}"].values())
            out[key] = {"worst_ms": worst, "pass": worst < QUERY_GOAL_MS}
        else:
            out[key] = {"worst_ms": None, "pass": None, "note": f"{scale}x not run"}
    return out


def _verdict(ok: bool | None) -> str:
    return "n/a (scale not run)" if ok is None else ("PASS" if ok else "FAIL")


def print_report(results: dict[int, dict], summary: dict) -> None:
    """The human-readable table, ratios and goals."""
    scales = sorted(results)
    head = f"{'':<34}" + "".join(f"{f'{s}x':>12}" for s in scales)
    print(head)

    def row(label: str, get: Callable[[dict], object]) -> None:
        cells = []
        for s in scales:
            try:
                v = get(results[s])
            except KeyError:
                v = None
            cells.append("-" if v is None else (f"{v:.3g}" if isinstance(v, float) else str(v)))
        print(f"{label:<34}" + "".join(f"{c:>12}" for c in cells))

    row("takes", lambda r: r["takes"])
    row("ingest threads takes/s (flow)", lambda r: r["ingest"][THREADS]["takes_per_s"])
    row("ingest threads takes/s (wall)", lambda r: r["ingest"][THREADS]["wall_takes_per_s"])
    row(f"ingest {DASK} takes/s (flow)", lambda r: r["ingest"][DASK]["takes_per_s"])
    row(f"ingest {DASK} takes/s (wall)", lambda r: r["ingest"][DASK]["wall_takes_per_s"])
    row("derived rows s (encode or copy)", lambda r: r["derived"]["seconds"])
    row("derived commits", lambda r: r["derived"]["commits"])
    row("  copied commits/s", lambda r: r["derived"]["commits_per_s"])
    row("data files after ingest", lambda r: r["files_after_ingest"])
    row("data files before maintain", lambda r: r["files_before_maintain"])
    row("data files after maintain", lambda r: r["files_after_maintain"])
    row("parquet files on disk before", lambda r: r["disk_files_before_maintain"])
    row("parquet files on disk after", lambda r: r["disk_files_after_maintain"])
    row("maintain s", lambda r: r["maintain_seconds"])
    for step in ("flush", "rewrite", "merge", "expire", "cleanup"):
        row(f"  {step} s", lambda r, step=step: r["maintain_step_seconds"].get(step, "-"))
    row("search db windows", lambda r: r["search_db"]["windows"])
    row("search db load s (lake)", lambda r: r["search_db"]["lake_seconds"])
    row("search db load s (plain parquet)", lambda r: r["search_db"]["parquet_seconds"])
    row("  ratio lake / plain parquet", lambda r: r["search_db"]["ratio_lake_vs_parquet"])
    row("search db load s (after maintain)", lambda r: r["search_db"]["lake_seconds_after_maintain"])
    for when in ("before_maintain", "after_maintain"):
        print(f"query ms, median warm, {when.replace('_', ' ')}:")
        for q in QUERIES:
            row(f"  {q}", lambda r, q=q, when=when: r[f"query_ms_{when}"][q])
    base = results[scales[0]]
    print(f"1x: train {base['derived']['train_seconds']:.1f} s, encode {base['derived']['seconds']:.1f} s "
          f"({base['derived']['encode_task_seconds_per_take']:.2f} task-s per take); "
          + "; ".join(f"a real encode at {s}x would take about "
                      f"{base['derived']['encode_task_seconds_per_take'] * results[s]['takes'] / summary['cpus']:.0f} s"
                      for s in scales[1:]) + (" (rows copied instead)" if len(scales) > 1 else ""))
    for s in scales[1:]:
        if "real_encode_skips_all" in results[s]["derived"]:
            print(f"{s}x: a real run_encode after the copy skipped every (encoder, take): "
                  f"{results[s]['derived']['real_encode_skips_all']}")
    same = all(r["search_db"]["peer_same_arrays"] for r in results.values())
    print(f"plain-Parquet peer read the same arrays as load_matching_database: {same}")
    if summary["dask_left_out"]:
        print(f"{DASK} ingest left out for time at: {', '.join(f'{s}x' for s in summary['dask_left_out'])} "
              "(--dask-scales names them)")
    for s in scales[1:]:
        t1, ts = base["ingest"][THREADS]["takes_per_s"], results[s]["ingest"][THREADS]["takes_per_s"]
        print(f"ingest {s}x / 1x takes/s (threads): {ts / t1:.2f}")
    g = summary["goals"]
    print(f"goal: 100x ingest >= 1x takes/s: ratio {g['ingest_100x_takes_per_s_vs_1x']['ratio']} "
          f"{_verdict(g['ingest_100x_takes_per_s_vs_1x']['pass'])}")
    print(f"goal: every query < 100 ms at 50x after ingest: worst {g['queries_50x_after_ingest_under_100ms']['worst_ms']}"
          f" ms {_verdict(g['queries_50x_after_ingest_under_100ms']['pass'])}")
    print(f"goal: every query < 100 ms at 100x after maintain: worst "
          f"{g['queries_100x_after_maintain_under_100ms']['worst_ms']} ms "
          f"{_verdict(g['queries_100x_after_maintain_under_100ms']['pass'])}")
    fb = summary["full_beat"]
    print(f"full BEAT ({FULL_BEAT_HOURS} h) from {fb['from_scale']} ({fb['from_minutes']} min): ingest "
          f"{fb['ingest_seconds']:.0f} s (exponent {fb['ingest_seconds_exponent']}) = "
          f"{fb['ingest_take_minutes_per_s']} take-min/s, goal < 600 s {_verdict(fb['pass_ingest_under_10_min'])}; "
          f"maintain {fb['maintain_seconds']:.0f} s (exponent {fb['maintain_seconds_exponent']})")
    if summary["growth"]:
        gr = summary["growth"]
        print(f"growth exponents {gr['from']} -> {gr['to']} (1 linear, < 1 better than linear):")
        for k, v in gr["exponents"].items():
            print(f"  {k:<50} {v}")


def _scales(text: str) -> list[int]:
    """A comma-separated list of positive scales."""
    values = sorted({int(x) for x in text.split(",") if x.strip()})
    if not values or values[0] < 1:
        raise argparse.ArgumentTypeError(f"scales must be positive integers, got {text!r}")
    return values


def main() -> None:
    """Run every scale and print the table, ratios, goals and the JSON summary."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scales", type=_scales, default=[1, 10, 50, 100], help="e.g. 1,10 (1x is always built)")
    ap.add_argument("--dask-scales", type=_scales, default=[1, 10], help=f"scales also ingested with {DASK}")
    ap.add_argument("--steps", type=int, default=20, help="training steps of each encoder at 1x")
    ap.add_argument("--repeats", type=int, default=5, help="timed runs of each query (median)")
    ap.add_argument("--load-repeats", type=int, default=3, help="timed search-database loads (median)")
    ap.add_argument("--keep", type=Path, default=None, help="build in DIR and keep every warehouse there")
    ap.add_argument("--quick", action="store_true", help="tiny smoke run: 2 takes of 5 s at 1x and 2x, threads only")
    ap.add_argument("--full-beat", action="store_true",
                    help=f"add the scale of {FULL_BEAT_HOURS} h of mocap (full BEAT: about 4,560 one-minute takes)")
    args = ap.parse_args()
    corpus_takes: tuple[DemoTake, ...] = demo_takes()
    if args.full_beat:
        minutes_1x = sum(t.duration_s for t in corpus_takes) / 60
        args.scales = sorted(set(args.scales) | {math.ceil(FULL_BEAT_HOURS * 60 / minutes_1x)})
    if args.quick:
        corpus_takes = demo_takes(2, 5.0)  # speaker 2's test take and a train take: the search has a window
        # no dask-local run: starting its cluster is most of a smoke run, and tests/warehouse/test_scale_out.py
        # runs the same flows on Dask workers
        args.scales, args.dask_scales, args.steps, args.repeats, args.load_repeats = [1, 2], [], 1, 1, 1
    args.scales = sorted(set(args.scales) | {1})
    load_before = os.getloadavg()
    t_start = time.perf_counter()

    tmp_ctx = tempfile.TemporaryDirectory() if args.keep is None else None
    tmp = Path(tmp_ctx.name) if tmp_ctx else args.keep.resolve()
    tmp.mkdir(parents=True, exist_ok=True)
    try:
        t0 = time.perf_counter()
        write_demo_corpus(tmp / "corpus", corpus_takes)
        corpus_s = time.perf_counter() - t0
        minutes = sum(t.duration_s for t in corpus_takes) / 60
        print(f"1x: {len(corpus_takes)} takes, {minutes:.2f} min of mocap (written in {corpus_s:.1f} s); "
              f"scales {', '.join(f'{s}x' for s in args.scales)}; {os.cpu_count()} CPUs, "
              f"load average {load_before[0]:.2f}", flush=True)
        results: dict[int, dict] = {}
        base: BaseRows | None = None
        first_copy = next((s for s in args.scales if s > 1), None)
        for scale in args.scales:
            t0 = time.perf_counter()
            results[scale], base, wh = run_scale(scale, tmp / "corpus", tmp, args, base, len(corpus_takes),
                                                 check_skip=scale == first_copy)
            wh.close()
            if scale > 1 and not args.keep:  # the 1x lake stays: its checkpoints are copied to every scale
                shutil.rmtree(wh.root)
            results[scale]["scale_seconds"] = round(time.perf_counter() - t0, 1)
            print(f"{scale}x done in {results[scale]['scale_seconds']:.0f} s", file=sys.stderr, flush=True)
    finally:
        if tmp_ctx:
            tmp_ctx.cleanup()

    summary = {
        "quick": args.quick, "base_takes": len(corpus_takes), "base_minutes": round(minutes, 3),
        "scales": args.scales, "dask_scales": [s for s in args.dask_scales if s in args.scales],
        "dask_left_out": [s for s in args.scales if s not in args.dask_scales],
        "train_steps": args.steps, "cpus": os.cpu_count(),
        "per_scale": {f"{s}x": r for s, r in results.items()},
        "goals": goals(results), "growth": growth(results), "full_beat": projection(results, minutes),
        "total_seconds": round(time.perf_counter() - t_start, 1),
    }
    load_after = os.getloadavg()
    summary["load_average"] = [round(load_before[0], 2), round(load_after[0], 2)]
    print_report(results, summary)
    print(f"total {summary['total_seconds']:.0f} s; load average {load_before[0]:.2f} -> {load_after[0]:.2f} "
          "(timings on a shared machine are noisy)")
    print(json.dumps(summary))


if __name__ == "__main__":
    main()
