"""Ingest throughput: one BEAT-size take stage by stage on one core, and the whole demo corpus via Prefect.

Peer in the same run: the same per-take ingest with the BVH motion block parsed by numpy.loadtxt instead
of our reader. Last line: one JSON object.

    .venv/bin/python bench/ingest.py [--frames 8000] [--takes 9] [--demo-seconds S] [--quick]

--frames sets the single take's length (120 fps frames), --takes how many of the demo corpus's takes the
flow ingests, --demo-seconds a length for each of them instead of their own (about a minute). --quick is a
seconds-long smoke run (240 frames timed once, 2 demo takes of 3 s); its figures are meaningless. Reads
nothing from ../shared (all takes are synthetic), so GESTUREDB_SHARED, which points the other benchmarks at
a shared folder, changes nothing here.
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

from pipeline.beat import take as take_mod  # noqa: E402
from pipeline.beat.take import process_take  # noqa: E402
from pipeline.datasets.take import IngestOptions, commit_id_for  # noqa: E402
from pipeline.contract import PIPELINE_VERSION  # noqa: E402
from pipeline.demo.corpus import DEMO_TAKES, DemoTake, write_demo_corpus  # noqa: E402
from pipeline.formats.sources import discover_takes, sha256_file  # noqa: E402
from warehouse.rows import skeleton_table, take_tables  # noqa: E402
from warehouse.store import Warehouse  # noqa: E402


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
        wh_one.close()
        wh_peer.close()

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
        "rerun_unchanged_seconds": round(rerun_s, 3)}))


if __name__ == "__main__":
    main()
