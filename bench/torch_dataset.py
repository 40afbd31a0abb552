"""PyTorch window datasets over the warehouse: windows/s and memory of WindowDataset and WindowStream.

One epoch over a split's 4 s windows (240 frames at 60 fps, every --stride frames) through a torch DataLoader
of --batch windows, per case:

  * naive (the peer): every take's poses read into numpy at once (`warehouse.features.load_poses`, the whole
    table), then windows sliced from memory into the same batches; its load counts in its first epoch. It
    slices poses only, whatever --fields asks of the datasets;
  * WindowDataset (map-style, sampler shuffle, one range query per table per batch), 0 and 2 workers;
  * WindowStream (iterable, each worker streams its takes in record batches, shuffled), 0 and 2 workers.

Each case runs --epochs epochs with persistent workers: windows/s of the first epoch (worker start-up, each
worker's connection and file checks, the peer's table load included) and of the best later one. Memory: the
main process's peak RSS during the case (VmHWM, reset before it) above its RSS before it, and each worker's
peak RSS (its VmHWM, which counts the pages it shares with the main process) and the memory it alone holds
(private pages, smaps_rollup), both read between epochs while the persistent workers are alive.

The warehouse is --takes synthetic demo takes of --seconds (speaker 2 train takes, each ingested by the ingest
flow's task, then compacted as the flow does), or --warehouse (then --split, --speakers and --fields choose what
is read; codes, phase and text need an encoded warehouse; --keep DIR keeps a built one). Ratios are a case's
windows/s over the naive peer's: in later epochs (the peer slices memory) and in the first (its load counted).
Last stdout line: one JSON object.

    .venv/bin/python bench/torch_dataset.py [--takes 16] [--seconds 60] [--stride 60] [--batch 32] [--epochs 2]
                                            [--workers 2] [--fields poses] [--warehouse DIR] [--split train]
                                            [--speakers 2,10] [--keep DIR] [--quick]

--quick is a seconds-long smoke run (2 takes of 8 s, stride 24, 1 epoch); its figures are meaningless. Reads
nothing from ../shared (the takes are synthetic), so GESTUREDB_SHARED changes nothing here.
"""
from __future__ import annotations

import os

os.environ.setdefault("PREFECT_LOGGING_LEVEL", "WARNING")

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import torch
from torch.utils.data import DataLoader

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout, installed or not

from flows.ingest import ingest_take
from gesturedb.torch import WindowDataset, WindowStream
from gesturedb.torch import loader as window_loader
from pipeline.contract import FRAMES_PER_WINDOW
from pipeline.datasets.take import IngestOptions
from pipeline.demo.corpus import DemoTake, write_demo_corpus
from pipeline.formats.sources import discover_takes
from warehouse.features import load_poses
from warehouse.maintenance import compact
from warehouse.store import Warehouse

FIRST_TRAIN_TAKE = 9  # speaker 2's takes 1-8 are test and 57-64 val under BEAT's rule


def _status_kb(pid: int | str, key: str) -> int:
    """A /proc/<pid>/status value in kB (VmRSS, VmHWM); 0 where /proc has none."""
    try:
        for line in Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith(key + ":"):
                return int(line.split()[1])
    except OSError:
        pass
    return 0


def _private_kb(pid: int) -> int:
    """Memory only this process holds now (Private_Clean + Private_Dirty of smaps_rollup), kB; 0 without it."""
    try:
        lines = Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines()
    except OSError:
        return 0
    return sum(int(line.split()[1]) for line in lines if line.startswith(("Private_Clean:", "Private_Dirty:")))


def _reset_peak() -> bool:
    """Reset this process's peak RSS (Linux: clear_refs 5), so that VmHWM measures one case."""
    try:
        Path("/proc/self/clear_refs").write_text("5")
        return True
    except OSError:
        return False


def _children() -> list[int]:
    """This process's live child processes (the DataLoader's persistent workers)."""
    pid = os.getpid()
    try:
        return [int(c) for c in Path(f"/proc/{pid}/task/{pid}/children").read_text().split()]
    except OSError:
        return []


def build_warehouse(root: Path, takes: int, seconds: float) -> Warehouse:
    """`takes` demo takes of `seconds`, each ingested by the ingest flow's task, then compacted as the flow does."""
    demo = tuple(DemoTake(f"2_scott_0_{k}_{k}", 2, seconds, 100 + k)
                 for k in range(FIRST_TRAIN_TAKE, FIRST_TRAIN_TAKE + takes))
    write_demo_corpus(root / "src", demo)
    wh = Warehouse(root / "wh")
    for source in discover_takes(root / "src"):  # the flow's task itself, without a Prefect server
        outcome = ingest_take.fn(source, wh, IngestOptions(), {}, {})
        assert outcome.status == "ok", (source.take_id, outcome.message)
    compact(wh)
    wh.close()
    return wh


def _epochs(loader, epochs: int) -> tuple[list[float], int, tuple[int, int]]:
    """Seconds of each epoch, windows per epoch, and the largest worker peak RSS and private memory (kB)."""
    times, count, peak, private = [], 0, 0, 0
    for _ in range(epochs):
        t0, count = time.perf_counter(), 0
        for batch in loader:
            count += len(batch["window"])
        times.append(time.perf_counter() - t0)
        workers = _children()  # the persistent workers, alive between epochs
        peak = max([peak, *(_status_kb(c, "VmHWM") for c in workers)])
        private = max([private, *(_private_kb(c) for c in workers)])
    return times, count, (peak, private)


def _naive(wh: Warehouse, index, batch: int, epochs: int, seed: int) -> tuple[list[float], int, tuple[int, int]]:
    """The peer: the whole poses table loaded into numpy (in the first epoch's time), windows sliced from it."""
    times = []
    names = [t.take_id for t in index.takes]
    wh.connection()  # opened before the clock, as the datasets' index connection is
    poses = None
    for epoch in range(epochs):
        t0 = time.perf_counter()
        if poses is None:
            poses = load_poses(wh, names, index.snapshot)
        order = np.random.default_rng([seed, epoch]).permutation(len(index))
        count = 0
        for lo in range(0, len(order), batch):
            ids = order[lo: lo + batch]
            windows = np.stack([poses[names[index.take[i]]][index.start[i]: index.start[i] + index.window]
                                for i in ids])
            count += len(torch.from_numpy(windows))
        times.append(time.perf_counter() - t0)
    wh.close()
    return times, count, (0, 0)


def run_case(name: str, fn) -> dict:
    """Time one case and measure its memory."""
    before = _status_kb("self", "VmRSS")
    exact = _reset_peak()
    times, count, (worker_kb, worker_private_kb) = fn()
    peak = _status_kb("self", "VmHWM")
    first = count / times[0]
    best = count / min(times[1:]) if len(times) > 1 else first
    out = {"case": name, "windows": count, "first_epoch_windows_per_s": round(first, 1),
           "windows_per_s": round(best, 1), "main_extra_mb": round((peak - before) / 1024, 1) if exact else None,
           "main_peak_mb": round(peak / 1024, 1), "worker_peak_mb": round(worker_kb / 1024, 1) or None,
           "worker_private_mb": round(worker_private_kb / 1024, 1) or None}
    extra = f"{out['main_extra_mb']:+.1f} MB" if exact else "n/a"
    print(f"  {name:<24} {best:9.1f} windows/s (first epoch {first:8.1f})   main {extra} (peak "
          f"{out['main_peak_mb']} MB)" + (f", each worker {out['worker_peak_mb']} MB, "
                                          f"{out['worker_private_mb']} MB its own" if worker_kb else ""),
          flush=True)
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--takes", type=int, default=16, help="synthetic takes to build (default 16)")
    ap.add_argument("--seconds", type=float, default=60.0, help="length of each synthetic take (default 60)")
    ap.add_argument("--stride", type=int, default=60, help="frames between window starts (default 60)")
    ap.add_argument("--window", type=int, default=FRAMES_PER_WINDOW, help="frames per window (default 240)")
    ap.add_argument("--batch", type=int, default=32, help="windows per batch (default 32)")
    ap.add_argument("--epochs", type=int, default=2, help="epochs per case (default 2)")
    ap.add_argument("--workers", type=int, default=2, help="DataLoader workers of the worker cases (default 2)")
    ap.add_argument("--fields", default="poses", help="comma-separated dataset fields (default poses)")
    ap.add_argument("--warehouse", type=Path, help="read this warehouse instead of building one")
    ap.add_argument("--split", default="train", help="split of --warehouse (default train)")
    ap.add_argument("--speakers", help="comma-separated speaker ids of --warehouse")
    ap.add_argument("--keep", type=Path, help="build the warehouse in this folder and keep it")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="smoke run: 2 takes of 8 s, stride 24, 1 epoch")
    args = ap.parse_args()
    if args.quick:
        args.takes, args.seconds, args.stride, args.epochs, args.batch = 2, 8.0, 24, 1, 8
    fields = tuple(f.strip() for f in args.fields.split(",") if f.strip())
    speakers = [int(s) for s in args.speakers.split(",")] if args.speakers else None
    torch.set_num_threads(1)

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        build_root = args.keep or Path(tmp)
        wh = Warehouse(args.warehouse) if args.warehouse else build_warehouse(build_root, args.takes, args.seconds)
        build_s = time.perf_counter() - t0
        opts = {"split": args.split, "speakers": speakers, "fields": fields, "window": args.window,
                "stride": args.stride}
        t0 = time.perf_counter()
        dataset = WindowDataset(wh.root, **opts)
        index_s = time.perf_counter() - t0
        stream = WindowStream(wh.root, shuffle=True, seed=args.seed, **opts)
        ix = dataset.index
        minutes = sum(int(s[2] - s[1]) for s in ix.segments) / 60 / 60
        print(f"warehouse: {len(ix.takes)} takes, {minutes:.1f} min of the {args.split} split, snapshot "
              f"{ix.snapshot}" + (f" (built in {build_s:.1f} s)" if not args.warehouse else f" at {wh.root}"))
        print(f"windows: {len(ix)} of {ix.window} frames every {ix.stride}; fields {', '.join(fields)}; batch "
              f"{args.batch}; index built in {index_s:.2f} s")

        def loader(ds, workers: int, **kw) -> DataLoader:
            return window_loader(ds, batch_size=args.batch, num_workers=workers, persistent_workers=workers > 0,
                                 **kw)

        cases = [run_case("naive (whole table)", lambda: _naive(wh, ix, args.batch, args.epochs, args.seed))]
        for workers in (0, args.workers):
            cases.append(run_case(f"WindowDataset {workers} workers",
                                  lambda w=workers: _epochs(loader(dataset, w, shuffle=True), args.epochs)))
        for workers in (0, args.workers):
            cases.append(run_case(f"WindowStream {workers} workers",
                                  lambda w=workers: _epochs(loader(stream, w), args.epochs)))
        naive, naive_first = cases[0]["windows_per_s"], cases[0]["first_epoch_windows_per_s"]
        for case in cases[1:]:
            case["ratio_vs_naive"] = round(case["windows_per_s"] / naive, 3)
            case["first_epoch_ratio_vs_naive"] = round(case["first_epoch_windows_per_s"] / naive_first, 3)
            print(f"  {case['case']:<24} {case['ratio_vs_naive']:.3f}x the naive peer's windows/s "
                  f"(first epoch, with its table load: {case['first_epoch_ratio_vs_naive']:.3f}x)")
        dataset.reader.close()
        stream.reader.close()

    print(json.dumps({"takes": len(ix.takes), "split_minutes": round(minutes, 2), "windows": len(ix),
                      "window": ix.window, "stride": ix.stride, "batch": args.batch, "fields": list(fields),
                      "index_seconds": round(index_s, 3),
                      "cases": {c["case"]: {k: v for k, v in c.items() if k != "case"} for c in cases}}))


if __name__ == "__main__":
    main()
