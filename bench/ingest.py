"""Ingest throughput: one BEAT-size take stage by stage on one core, and the whole demo corpus via Prefect.

Peer in the same run: the same per-take ingest with the BVH motion block parsed by numpy.loadtxt instead
of our reader. Also timed against the designs before: one commit per take against group commits, and opening a
lake connection with every LOAD checking the extensions' signatures against only the process's first. Last
line: one JSON object.

    .venv/bin/python bench/ingest.py [--frames 8000] [--takes 9] [--demo-seconds S] [--quick]

--frames sets the single take's length (120 fps frames), --takes how many of the demo corpus's takes the
flow ingests, --demo-seconds a length for each of them instead of their own (about a minute). --quick is a
seconds-long smoke run (240 frames, each commit design and connection timed once, 2 demo takes of 3 s); its
figures are meaningless. Reads nothing from ../shared (all takes are synthetic), so GESTUREDB_SHARED, which points
the other benchmarks at a shared folder, changes nothing here.
"""
from __future__ import annotations

import os

os.environ.setdefault("PREFECT_LOGGING_LEVEL", "WARNING")
os.environ.setdefault("OMP_NUM_THREADS", "1")

import argparse
import json
import sys
import tempfile
import time
from dataclasses import replace
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import pyarrow as pa

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout, installed or not

from pipeline.contract import PIPELINE_VERSION, SAMPLE_RATE  # noqa: E402
from pipeline.datasets.beat import process as take_mod  # noqa: E402
from pipeline.datasets.beat.layout import discover_takes  # noqa: E402
from pipeline.datasets.beat.process import process_take  # noqa: E402
from pipeline.datasets.options import IngestOptions, commit_id_for  # noqa: E402
from pipeline.demo.corpus import DEMO_TAKES, DemoTake, write_demo_corpus  # noqa: E402
from pipeline.formats.fingerprints import sha256_file  # noqa: E402
from warehouse.rows import joint_map_table, skeleton_table, take_tables  # noqa: E402
from warehouse.store import TakeRows, Warehouse  # noqa: E402


def _best(fn, repeats=3):
    """Fastest of `repeats` runs and that run's output."""
    runs = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn()
        runs.append((time.perf_counter() - t0, out))
    return min(runs, key=lambda r: r[0])


def _ingest_one(source, wh: Warehouse, options=IngestOptions()) -> dict[str, float]:
    """One take, stage by stage, committed into `wh` with its skeleton (`Warehouse.commit_take`)."""
    stages: dict[str, float] = {}
    t0 = time.perf_counter()
    hashes = {r: (sha256_file(p) if p else None) for r, p in source.files.items()}
    stages["hash"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    take = process_take(source, options)
    stages["parse_resample_rotmat_audio_words"] = time.perf_counter() - t0
    t0 = time.perf_counter()
    commit = commit_id_for(hashes, options, PIPELINE_VERSION)
    tables = take_tables(take, hashes, commit, datetime.now(timezone.utc))
    skeleton = (take.skeleton.skeleton_id, skeleton_table(take.skeleton, take.name.take_id))
    wh.commit_take(take.name.speaker_id, take.name.take_id, commit, tables, skeleton=skeleton)
    stages["tables_and_commit"] = time.perf_counter() - t0
    stages["total"] = sum(stages.values())
    return stages


def _prepared(source, options=IngestOptions()) -> TakeRows:
    """One take parsed into the rows the ingest flow commits."""
    hashes = {r: (sha256_file(p) if p else None) for r, p in source.files.items()}
    take = process_take(source, options)
    commit = commit_id_for(hashes, options, PIPELINE_VERSION)
    return TakeRows(take.name.speaker_id, take.name.take_id, commit,
                    take_tables(take, hashes, commit, datetime.now(timezone.utc)),
                    (take.skeleton.skeleton_id, skeleton_table(take.skeleton, take.name.take_id)),
                    (take.joint_map.name, joint_map_table(take.joint_map)))


def group_commit(sources, root: Path, repeats: int = 3) -> dict[str, float]:
    """Seconds per take (best of `repeats`) to commit the same new takes: one per transaction through DuckDB's
    INSERT (the first design), all in one through INSERT (the group commit before pyarrow files), and all in
    one with the large tables written by pyarrow and added as files (the ingest flow now)."""
    import warehouse.bulk_files as bulk_files

    rows = [_prepared(s) for s in sources]
    designs = (("one_per_transaction", [[r] for r in rows], 1 << 62), ("one_group_insert", [rows], 1 << 62),
               ("one_group", [rows], bulk_files.BULK_BYTES))
    out = {name: float("inf") for name, _, _ in designs}
    default = bulk_files.BULK_BYTES
    try:
        for k in range(repeats):
            for name, groups, threshold in designs:  # interleaved, so machine noise falls on each alike
                bulk_files.BULK_BYTES = threshold
                wh = Warehouse(root / f"wh_group_{name}_{k}")
                wh.commit_takes([_prepared(sources[0])])  # lake, tables and skeleton exist before the clock starts
                t0 = time.perf_counter()
                for group in groups:
                    wh.commit_takes(group)
                out[name] = min(out[name], (time.perf_counter() - t0) / len(rows))
                wh.close()
    finally:
        bulk_files.BULK_BYTES = default
    return out


def connection_open(wh: Warehouse, repeats: int) -> dict[str, float]:
    """Milliseconds (best of `repeats`) to open a connection to the lake, as every command, flow task thread and
    reader thread does: each extension file's signature checked on every LOAD (the design before) against
    checked by the first LOAD of the process only (now)."""
    from warehouse import lake

    out = {}
    for name, forget in (("every_load_checked", True), ("checked_once", False)):
        best = float("inf")
        for _ in range(repeats):
            if forget:
                lake._CHECKED.clear()  # as if no LOAD of this process had checked the files yet
            t0 = time.perf_counter()
            lake.connect_lake(wh.location).close()
            best = min(best, time.perf_counter() - t0)
        out[name] = best * 1000
    return out


def audio_storage(samples: np.ndarray, root: Path) -> dict[str, float]:
    """Bytes per second of audio and read ms per minute: int16 PCM in Parquet (as audio_pcm stores it, with
    DuckDB's default and with zstd compression) against FLAC (libsndfile), the two candidates for the lake."""
    import duckdb
    import soundfile as sf

    from pipeline.formats.pcm import binary_pcm16_samples as _samples
    from warehouse.rows import pcm_chunks

    seconds = len(samples) / SAMPLE_RATE
    chunks = pa.table({"chunk": pa.array(np.arange(len(pcm_chunks(samples)), dtype=np.int32)),
                       "pcm": pcm_chunks(samples)})
    out: dict[str, float] = {}
    con = duckdb.connect()
    con.register("chunks", chunks)
    for codec in ("snappy", "zstd"):
        path = root / f"audio_{codec}.parquet"
        con.execute(f"COPY chunks TO '{path}' (FORMAT parquet, COMPRESSION {codec})")
        read_s, _ = _best(lambda path=path: _samples(con.sql(f"SELECT pcm FROM '{path}' ORDER BY chunk")
                                                     .to_arrow_table().column("pcm")), 5)
        out[f"int16_parquet_{codec}_bytes_per_s"] = path.stat().st_size / seconds
        out[f"int16_parquet_{codec}_read_ms_per_min"] = read_s * 1000 * 60 / seconds
    flac = root / "audio.flac"
    sf.write(flac, samples, SAMPLE_RATE, subtype="PCM_16", format="FLAC")
    read_s, _ = _best(lambda: sf.read(flac, dtype="float32")[0], 5)
    out["flac_bytes_per_s"] = flac.stat().st_size / seconds
    out["flac_read_ms_per_min"] = read_s * 1000 * 60 / seconds
    con.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=8000, help="120 fps frames of the single take (BEAT size: 8000)")
    ap.add_argument("--takes", type=int, default=len(DEMO_TAKES), help="demo corpus takes the flow ingests")
    ap.add_argument("--demo-seconds", type=float, default=None, help="length of each demo take (default: its own)")
    ap.add_argument("--quick", action="store_true", help="tiny smoke run: 240 frames, 2 demo takes of 3 s")
    args = ap.parse_args()
    repeats = 3  # timed ingests of the single take (the fastest counts)
    if args.quick:
        args.frames, args.takes, args.demo_seconds, repeats = 240, 2, 3.0, 1
    demo = tuple(t if args.demo_seconds is None else replace(t, duration_s=args.demo_seconds)
                 for t in DEMO_TAKES[:args.takes])
    pa.set_cpu_count(1)
    pa.set_io_thread_count(1)
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        beat_size = DemoTake("2_scott_0_11_11", 2, args.frames / 120, 11)
        write_demo_corpus(tmp / "one", (beat_size,))
        source = discover_takes(tmp / "one")[0]
        bvh_mb = source.path("bvh").stat().st_size / 1e6

        # Both lakes exist and hold the take before the clock starts: every timed commit replaces a take whose
        # skeleton is stored, not creating a catalog, its tables or the skeleton.
        wh_one, wh_peer = Warehouse(tmp / "wh_one"), Warehouse(tmp / "wh_peer")
        _ingest_one(source, wh_one)
        _ingest_one(source, wh_peer)
        one_core, stages = _best(lambda: _ingest_one(source, wh_one), repeats)

        # Peer: identical ingest with the BVH motion parsed by numpy.loadtxt.
        real_read = take_mod.read_bvh

        def loadtxt_read(path):
            bvh = real_read(path)
            text = Path(path).read_text()
            body = text.split("Frame Time:", 1)[1].split("\n", 1)[1]
            bvh.motion = np.loadtxt(body.splitlines(), dtype=np.float32, ndmin=2)
            return bvh

        take_mod.read_bvh = loadtxt_read
        try:
            peer, _ = _best(lambda: _ingest_one(source, wh_peer), repeats=1)
        finally:
            take_mod.read_bvh = real_read
        connections = connection_open(wh_one, repeats)
        wh_one.close()
        wh_peer.close()

        # Group commit against one transaction per take, on the same new takes.
        group_n = 2 if args.quick else 8
        write_demo_corpus(tmp / "group", tuple(DemoTake(f"2_scott_0_{20 + i}_{20 + i}", 2, args.frames / 120, 20 + i)
                                               for i in range(group_n)))
        commits = group_commit(discover_takes(tmp / "group"), tmp, repeats)
        storage = audio_storage(process_take(source, IngestOptions()).audio.samples, tmp)

        from flows.ingest import run_ingest

        t0 = time.perf_counter()
        write_demo_corpus(tmp / "demo", demo)
        gen_s = time.perf_counter() - t0
        summary = run_ingest(tmp / "demo", tmp / "wh_demo", workers=2, quiet=True)
        assert summary.count("ok") == len(demo), summary.line
        minutes = sum(t.duration_s for t in demo) / 60
        flow_s = summary.seconds
        t0 = time.perf_counter()
        again = run_ingest(tmp / "demo", tmp / "wh_demo", workers=2, quiet=True)
        rerun_s = time.perf_counter() - t0
        assert again.count("skipped") == len(demo)
        in_task_s = sum(o.seconds for o in summary.outcomes)

    print(f"BEAT-size take: {args.frames} frames x 228 channels at 120 fps ({bvh_mb:.1f} MB BVH), one core")
    for k, v in stages.items():
        print(f"  {k:<36} {v * 1000:8.1f} ms")
    print(f"  peer (numpy.loadtxt motion parse)    {peer * 1000:8.1f} ms   ours is {peer / one_core:.2f}x faster")
    print(f"commit of {group_n} new takes, per take:")
    print(f"  one transaction per take (before)      {commits['one_per_transaction'] * 1000:8.1f} ms")
    print(f"  one group commit, DuckDB INSERT        {commits['one_group_insert'] * 1000:8.1f} ms   "
          f"{commits['one_per_transaction'] / commits['one_group_insert']:.1f}x faster")
    print(f"  one group commit, pyarrow files (now)  {commits['one_group'] * 1000:8.1f} ms   "
          f"{commits['one_per_transaction'] / commits['one_group']:.1f}x faster, "
          f"{commits['one_group_insert'] / commits['one_group']:.1f}x the INSERT group")
    print(f"open a lake connection: every LOAD checking the extensions' signatures (before) "
          f"{connections['every_load_checked']:.1f} ms, the first LOAD of a process only (now) "
          f"{connections['checked_once']:.1f} ms, "
          f"{connections['every_load_checked'] / connections['checked_once']:.1f}x faster")
    print("audio in the lake, per second of audio / ms to read a minute:")
    for form in ("int16_parquet_snappy", "int16_parquet_zstd", "flac"):
        print(f"  {form:<28} {storage[form + '_bytes_per_s'] / 1000:6.1f} kB/s  "
              f"{storage[form + '_read_ms_per_min']:6.2f} ms/min")
    print(f"demo corpus: {len(demo)} takes, {minutes:.2f} min of mocap, generated in {gen_s:.1f} s")
    print(f"  ingest flow (2 workers, incl. Prefect)  {flow_s:.2f} s = {minutes / flow_s:.2f} min of mocap per s")
    print(f"  sum of per-take task time               {in_task_s:.2f} s = {minutes / in_task_s:.2f} min/s per core")
    print(f"  re-run on unchanged sources              {rerun_s:.2f} s (all {len(demo)} skipped)")
    print(json.dumps({
        "take_frames_120fps": args.frames, "take_seconds_one_core": round(one_core, 4),
        "take_stage_seconds": {k: round(v, 4) for k, v in stages.items()},
        "peer_loadtxt_take_seconds": round(peer, 4), "ratio_vs_loadtxt_ingest": round(peer / one_core, 2),
        "goal_take_seconds": 0.5, "demo_minutes": round(minutes, 3), "demo_flow_seconds": round(flow_s, 3),
        "demo_mocap_minutes_per_second": round(minutes / flow_s, 3),
        "demo_mocap_minutes_per_task_second": round(minutes / in_task_s, 3),
        "rerun_unchanged_seconds": round(rerun_s, 3),
        "commit_seconds_per_take": {k: round(v, 4) for k, v in commits.items()},
        "ratio_group_vs_one_per_transaction": round(commits["one_per_transaction"] / commits["one_group"], 2),
        "ratio_files_vs_insert_group": round(commits["one_group_insert"] / commits["one_group"], 2),
        "connection_open_ms": {k: round(v, 1) for k, v in connections.items()},
        "ratio_connection_checked_once": round(connections["every_load_checked"] / connections["checked_once"], 2),
        "audio_storage": {k: round(v, 2) for k, v in storage.items()}}))


if __name__ == "__main__":
    main()
