"""PyTorch window datasets over the warehouse: windows/s of WindowDataset and WindowStream, with their window
cache and without it, against an in-memory numpy peer and an LMDB cache, and memory.

Each case runs --epochs epochs over a split's windows (--window frames every --stride) through a torch DataLoader
of --batch windows, for two field sets: poses alone, and --full-fields (default poses, audio, codes, words;
a field the warehouse cannot give, e.g. codes without an encoder, is dropped and said so):

  * numpy in memory (the peer): every field of the split's windows copied into RAM (from the cache's files,
    in its first epoch's time), batches cut from RAM with np.take, in the main process;
  * LMDB: one key per window, its fields pickled as numpy arrays (as BEAT's and QPGesture's loaders build
    theirs; the build time is printed, not counted), read by a map-style dataset, 0 and --workers workers;
  * WindowDataset / WindowStream cached (the default: memory-mapped .npy per field, built on first use; the build
    time is printed, not counted), 0 and --workers workers, through gesturedb.torch.loader;
  * WindowDataset / WindowStream uncached (cache=False: one query per table per batch, or record batches per
    take range), 0 and --workers workers.

Workers persist across epochs: the first epoch counts worker start-up (and the peer's load), the steady
figure is the best later epoch. Memory: the main process's peak RSS during the case above its RSS before it,
and each worker's peak RSS and private memory, read between epochs. The targets (issue 16): with --workers
workers, steady state >= 20,000 windows/s of poses and >= 5,000 of the full set, the first epoch >= 1/3 of that;
each cached case prints its ratio to them. Last stdout line: one JSON object.

The warehouse is --takes synthetic demo takes of --seconds (speaker 2 train takes, each ingested by the ingest
flow's task, then compacted as the flow does), or --warehouse (then --split and --speakers choose what is read;
codes need an encoded warehouse; --keep DIR keeps a built one). Caches are built in a copy-free temporary
folder (--cache-root, default a temporary folder) so that the warehouse is never written to.

    .venv/bin/python bench/torch_dataset.py [--takes 16] [--seconds 60] [--stride 48] [--batch 64] [--epochs 3]
                                            [--workers 2] [--full-fields poses,audio,codes,words]
                                            [--warehouse DIR] [--split train] [--speakers 2,10] [--keep DIR]
                                            [--quick]

--quick is a seconds-long smoke run (2 takes of 8 s, stride 24, 2 epochs, the full field set only); its figures
are meaningless. Reads
nothing from ../shared (the takes are synthetic), so GESTUREDB_SHARED changes nothing here.
"""
from __future__ import annotations

import os

os.environ.setdefault("PREFECT_LOGGING_LEVEL", "WARNING")

import argparse
import json
import pickle
import sys
import tempfile
import time
from pathlib import Path

import lmdb
import numpy as np
import torch
from torch.utils.data import DataLoader, Dataset

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))  # run from a checkout, installed or not

from flows.ingest import ingest_take
from gesturedb.torch import WindowDataset, WindowStream
from gesturedb.torch import loader as window_loader
from pipeline.contract import FRAMES_PER_WINDOW
from pipeline.datasets.beat.layout import discover_takes
from pipeline.datasets.options import IngestOptions
from pipeline.demo.corpus import DemoTake, write_demo_corpus
from warehouse.maintenance import compact
from warehouse.store import Warehouse

FIRST_TRAIN_TAKE = 9  # speaker 2's takes 1-8 are test and 57-64 val under BEAT's rule
TARGETS = {"poses": 20_000.0, "full": 5_000.0}  # windows/s with --workers workers, steady state
FIRST_EPOCH_SHARE = 1 / 3  # of the target, in the first epoch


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
        outcome = ingest_take(source, wh, IngestOptions(), {}, {})
        if hasattr(outcome, "rows"):  # a prepared take: the flow commits it (in a group)
            wh.commit_takes([outcome.rows])
            outcome = outcome.outcome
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


def _numpy_peer(cache, batch: int, epochs: int, seed: int) -> tuple[list[float], int, tuple[int, int]]:
    """The peer: every field's windows in RAM (copied from the cache's files in the first epoch), np.take batches."""
    times, ram = [], None
    for epoch in range(epochs):
        t0 = time.perf_counter()
        if ram is None:
            ram = {name: np.array(cache.array(name)) for name in cache.layout}
        order = np.random.default_rng([seed, epoch]).permutation(len(cache.index))
        count = 0
        for lo in range(0, len(order), batch):
            ids = order[lo: lo + batch]
            out = {}
            for name, lay in cache.layout.items():
                blocks = (lay.first[ids][:, None] + np.arange(lay.per)[None, :]).reshape(-1)
                out[name] = torch.from_numpy(np.take(ram[name], blocks, axis=0).reshape(len(ids), -1))
            count += len(out[next(iter(out))])
        times.append(time.perf_counter() - t0)
    return times, count, (0, 0)


def build_lmdb(cache, path: Path) -> float:
    """One LMDB key per window (its id), the value its fields pickled as numpy arrays, as BEAT's loaders do."""
    t0 = time.perf_counter()
    n = len(cache.index)
    per_window = sum(int(np.prod(cache.window_shape(f))) * np.dtype(cache.layout[f].dtype).itemsize
                     for f in cache.layout)
    env = lmdb.open(str(path), map_size=int(per_window * n * 1.3) + (64 << 20), subdir=True, lock=True)
    step = 64
    with env.begin(write=True) as txn:
        for lo in range(0, n, step):  # building is outside the timed cases
            got = cache.read(np.arange(lo, min(n, lo + step)))
            for j, i in enumerate(range(lo, min(n, lo + step))):
                item = {f: got[f][j] for f in cache.layout}
                txn.put(b"%d" % i, pickle.dumps(item, protocol=pickle.HIGHEST_PROTOCOL))
    env.close()
    return time.perf_counter() - t0


class LmdbWindows(Dataset):
    """Map-style over an LMDB of windows; each process opens the environment itself (read-only, no lock)."""

    def __init__(self, path: Path, n: int):
        self.path, self.n, self.env = str(path), n, None

    def __getstate__(self):
        return {**self.__dict__, "env": None}

    def __len__(self) -> int:
        return self.n

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        if self.env is None:
            self.env = lmdb.open(self.path, readonly=True, lock=False, readahead=False, meminit=False)
        with self.env.begin(buffers=True) as txn:
            item = pickle.loads(txn.get(b"%d" % int(i)))
        return {k: torch.from_numpy(v) for k, v in item.items()} | {"window": torch.tensor(int(i))}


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
    ap.add_argument("--stride", type=int, default=48, help="frames between window starts (default 48)")
    ap.add_argument("--window", type=int, default=FRAMES_PER_WINDOW, help="frames per window (default 240)")
    ap.add_argument("--batch", type=int, default=64, help="windows per batch (default 64)")
    ap.add_argument("--epochs", type=int, default=3, help="epochs per case (default 3)")
    ap.add_argument("--workers", type=int, default=2, help="DataLoader workers of the worker cases (default 2)")
    ap.add_argument("--full-fields", default="poses,audio,codes,words", help="the second field set")
    ap.add_argument("--warehouse", type=Path, help="read this warehouse instead of building one")
    ap.add_argument("--split", default="train", help="split of --warehouse (default train)")
    ap.add_argument("--speakers", help="comma-separated speaker ids of --warehouse")
    ap.add_argument("--keep", type=Path, help="build the warehouse in this folder and keep it")
    ap.add_argument("--cache-root", type=Path, help="keep the window caches here (default: a temporary folder)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--quick", action="store_true", help="smoke run: 2 takes of 8 s, stride 24, 2 epochs")
    args = ap.parse_args()
    if args.quick:
        args.takes, args.seconds, args.stride, args.epochs, args.batch = 2, 8.0, 24, 2, 8
    speakers = [int(s) for s in args.speakers.split(",")] if args.speakers else None
    torch.set_num_threads(1)

    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        build_root = args.keep or Path(tmp)
        wh = Warehouse(args.warehouse) if args.warehouse else build_warehouse(build_root, args.takes, args.seconds)
        build_s = time.perf_counter() - t0
        cache_root = args.cache_root or Path(tmp) / "caches"
        full = [f.strip() for f in args.full_fields.split(",") if f.strip()]
        sets: dict[str, tuple[str, ...]] = {"poses": ("poses",)}
        while True:  # drop the fields this warehouse cannot give
            try:
                WindowDataset(wh.root, split=args.split, speakers=speakers, fields=tuple(full), window=args.window,
                              stride=args.stride, cache=False).reader.close()
                break
            except (ValueError, LookupError) as exc:
                bad = next((f for f in full if f"'{f}'" in str(exc) or f in str(exc).split(":")[0]), None)
                if bad is None or len(full) == 1:
                    raise
                print(f"full field set: {bad} dropped ({str(exc).splitlines()[0][:160]})")
                full.remove(bad)
        sets["full"] = tuple(full)
        if args.quick:  # the smoke run: the full field set alone (it holds poses too); each case starts workers
            del sets["poses"]
        print(f"warehouse: {wh.root}" + (f" (built in {build_s:.1f} s)" if not args.warehouse else ""))
        cases, summary = [], {}

        def loader(ds, workers: int, **kw) -> DataLoader:
            return window_loader(ds, batch_size=args.batch, num_workers=workers, **kw)

        for set_name, fields in sets.items():
            opts = {"split": args.split, "speakers": speakers, "fields": fields, "window": args.window,
                    "stride": args.stride}
            t0 = time.perf_counter()
            dataset = WindowDataset(wh.root, cache_root=cache_root, **opts)
            cache_s = dataset.cache.built_s or 0.0
            stream = WindowStream(wh.root, shuffle=True, seed=args.seed, cache_root=cache_root, **opts)
            plain = WindowDataset(wh.root, cache=False, **opts)
            plain_stream = WindowStream(wh.root, shuffle=True, seed=args.seed, cache=False, **opts)
            ix = dataset.index
            lmdb_s = build_lmdb(dataset.cache, Path(tmp) / f"lmdb-{set_name}")
            lmdb_ds = LmdbWindows(Path(tmp) / f"lmdb-{set_name}", len(ix))
            minutes = sum(int(s[2] - s[1]) for s in ix.segments) / 60 / 60
            mb = sum(p.stat().st_size for p in dataset.cache.path.iterdir()) / 2**20
            print(f"\n[{set_name}] fields {', '.join(fields)}: {len(ix.takes)} takes, {minutes:.1f} min, {len(ix)} "
                  f"windows of {ix.window} frames every {ix.stride}, batch {args.batch}, snapshot {ix.snapshot}; "
                  f"cache built in {cache_s:.2f} s ({mb:.1f} MB), LMDB in {lmdb_s:.2f} s", flush=True)
            mine = [run_case("numpy in memory", lambda: _numpy_peer(dataset.cache, args.batch, args.epochs,
                                                                     args.seed))]
            for workers in (0, args.workers):
                mine.append(run_case(f"LMDB {workers} workers", lambda w=workers: _epochs(DataLoader(
                    lmdb_ds, batch_size=args.batch, shuffle=True, num_workers=w, persistent_workers=w > 0,
                    multiprocessing_context="fork" if w else None), args.epochs)))
            for label, ds, kw in (("WindowDataset cached", dataset, {"shuffle": True}),
                                  ("WindowStream cached", stream, {}),
                                  ("WindowDataset uncached", plain, {"shuffle": True}),
                                  ("WindowStream uncached", plain_stream, {})):
                for workers in (0, args.workers):
                    mine.append(run_case(f"{label} {workers} workers",
                                         lambda w=workers, d=ds, k=kw: _epochs(loader(d, w, **k), args.epochs)))
            peer, peer_first = mine[0]["windows_per_s"], mine[0]["first_epoch_windows_per_s"]
            target = TARGETS[set_name]
            for case in mine:
                case["ratio_vs_numpy"] = round(case["windows_per_s"] / peer, 3)
                case["first_epoch_ratio_vs_numpy"] = round(case["first_epoch_windows_per_s"] / peer_first, 3)
                if "cached" in case["case"] and "uncached" not in case["case"] and \
                        case["case"].endswith(f" {args.workers} workers"):
                    case["ratio_vs_target"] = round(case["windows_per_s"] / target, 3)
                    case["first_epoch_ratio_vs_target"] = round(case["first_epoch_windows_per_s"]
                                                                / (target * FIRST_EPOCH_SHARE), 3)
                    print(f"  target {set_name}: {case['case']:<28} {case['ratio_vs_target']:.2f}x of {target:,.0f} "
                          f"windows/s steady, first epoch {case['first_epoch_ratio_vs_target']:.2f}x of "
                          f"{target * FIRST_EPOCH_SHARE:,.0f}")
            for label in ("WindowDataset", "WindowStream"):
                for workers in (0, args.workers):
                    new = next(c for c in mine if c["case"] == f"{label} cached {workers} workers")
                    old = next(c for c in mine if c["case"] == f"{label} uncached {workers} workers")
                    print(f"  {label} {workers} workers: cached / uncached = "
                          f"{new['windows_per_s'] / old['windows_per_s']:.1f}x steady, "
                          f"{new['first_epoch_windows_per_s'] / old['first_epoch_windows_per_s']:.1f}x first epoch")
            for d in (dataset, stream, plain, plain_stream):
                d.reader.close()
            summary[set_name] = {"fields": list(fields), "windows": len(ix), "takes": len(ix.takes),
                                 "split_minutes": round(minutes, 2), "cache_build_s": round(cache_s, 3),
                                 "cache_mb": round(mb, 1), "lmdb_build_s": round(lmdb_s, 3)}
            for c in mine:
                c["case"] = f"{set_name} | {c['case']}"
            cases += mine

    print(json.dumps({"window": args.window, "stride": args.stride, "batch": args.batch, "workers": args.workers,
                      "windows": next(iter(summary.values()))["windows"], "sets": summary,
                      "targets": {"poses": TARGETS["poses"], "full": TARGETS["full"],
                                  "first_epoch_share": FIRST_EPOCH_SHARE},
                      "cases": {c["case"]: {k: v for k, v in c.items() if k != "case"} for c in cases}}))


if __name__ == "__main__":
    main()
