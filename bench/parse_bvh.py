"""Benchmark: our BVH reader vs numpy.loadtxt and the installed peer parsers on a BEAT-size file.

Run: .venv/bin/python bench/parse_bvh.py [--frames 8000] [--repeats 3] [--quick]
--quick is a seconds-long smoke run (120 frames, one repeat); the figures are then meaningless.
The last printed line is one JSON object with the headline numbers.

The file's hierarchy is the BEAT speaker-2 skeleton: read from the synthetic BEAT BVH in ../shared
(fixtures/beat/synthetic/) when that exists, else the same skeleton as the package ships it
(pipeline.datasets.beat.skeleton), so a fresh clone without ../shared runs too. GESTUREDB_SHARED=/path
points at another shared folder (GESTUREDB_SHARED=/nonexistent: behave as if ../shared were absent).
"""
from __future__ import annotations

import argparse
import io
import json
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.datasets.beat.skeleton import beat_skeleton as packaged_beat_skeleton  # noqa: E402
from pipeline.formats.bvh import Bvh, read_bvh, write_bvh  # noqa: E402

SHARED = Path(os.environ.get("GESTUREDB_SHARED") or ROOT.parent / "shared")
BEAT_FIXTURE = SHARED / "fixtures" / "beat" / "synthetic" / "beat_skeleton_spk2_synthetic_120fps.bvh"
PEER_TIMEOUT_S = 60.0


@dataclass
class Result:
    """Best-of-N timing for one parser."""

    name: str
    seconds: float | None
    mb: float
    frames: int
    note: str = ""

    @property
    def mb_s(self) -> float | None:
        return self.mb / self.seconds if self.seconds else None

    @property
    def frames_s(self) -> float | None:
        return self.frames / self.seconds if self.seconds else None


def beat_skeleton() -> tuple[Bvh, str]:
    """The BEAT speaker-2 hierarchy (75 joints, 228 channels) and where it came from: the shared
    fixture if present, else the packaged skeleton (the same numbers, in DFS order, so it can be written)."""
    if BEAT_FIXTURE.exists():
        return read_bvh(BEAT_FIXTURE), str(BEAT_FIXTURE)
    s = packaged_beat_skeleton(2)
    bvh = Bvh(s.names, s.parents, s.offsets, s.channels, s.end_site_parents, s.end_site_offsets, 1 / 120, 1,
              np.zeros((1, s.n_channels), np.float32))
    return bvh, "pipeline.datasets.beat.skeleton.beat_skeleton(2) (no shared fixture)"


def make_file(dir_: Path, n_frames: int) -> tuple[Path, float, str]:
    """Write a BEAT-layout file of random-walk angles; returns its path, the write time and the skeleton's source."""
    skel, skeleton_source = beat_skeleton()
    rng = np.random.default_rng(0)
    walk = np.cumsum(rng.normal(0.0, 0.8, (n_frames, skel.n_channels)), axis=0)
    motion = (np.mod(walk + 180.0, 360.0) - 180.0).astype(np.float32)  # angles stay in [-180, 180)
    motion[:, :3] = (walk[:, :3] * 0.5 + [0.0, 95.0, 0.0]).astype(np.float32)  # root position in cm
    bvh = Bvh(skel.names, skel.parents, skel.offsets, skel.channels, skel.end_site_parents,
              skel.end_site_offsets, 1 / 120, n_frames, motion)
    path = dir_ / "beat_size.bvh"
    t = time.perf_counter()
    write_bvh(path, bvh)
    return path, time.perf_counter() - t, skeleton_source


def best_of(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return min(times)


# Each peer runs in its own process so a hang or crash cannot take the benchmark down.
PEER_CODE = {
    "bvh": """
        import numpy as np
        from bvh import Bvh
        def run(path):
            with open(path) as f:
                mocap = Bvh(f.read())
            return np.array(mocap.frames, dtype=np.float32).shape[0]
    """,
    "bvhtoolbox": """
        import sys, types
        try:
            import pkg_resources  # noqa: F401
        except ImportError:
            # bvhtoolbox's __init__ only asks pkg_resources for its own version; setuptools here has none.
            shim = types.ModuleType("pkg_resources")
            shim.get_distribution = lambda name: types.SimpleNamespace(version="0")
            sys.modules["pkg_resources"] = shim
        from bvhtoolbox import BvhTree, get_motion_data
        def run(path):
            with open(path) as f:
                tree = BvhTree(f.read())
            return get_motion_data(tree).shape[0]
    """,
    "bvhio": """
        import bvhio
        def run(path):
            # bvhio keeps per-joint Pose keyframes, not a channel matrix; timed without conversion.
            return bvhio.readAsBvh(path).FrameCount
    """,
    "pymo": """
        import importlib.util
        if importlib.util.find_spec("pymo.parsers") is None:
            raise ImportError("installed 'pymo' is not the BVH PyMO (no pymo.parsers; it is the MongoDB 'pymo')")
        from pymo.parsers import BVHParser
        def run(path):
            return BVHParser().parse(path).values.shape[0]
    """,
}

PEER_DRIVER = """
import json, sys, time
{code}
path, repeats, budget = sys.argv[1], int(sys.argv[2]), float(sys.argv[3])
times, frames = [], None
for _ in range(repeats):
    t = time.perf_counter()
    frames = run(path)
    times.append(time.perf_counter() - t)
    if sum(times) + times[-1] > budget:
        break
print(json.dumps({{"seconds": min(times), "frames": int(frames), "runs": len(times)}}))
"""


def run_peer(name: str, path: Path, repeats: int, mb: float, n_frames: int) -> Result:
    code = PEER_DRIVER.format(code=textwrap.dedent(PEER_CODE[name]))
    try:
        proc = subprocess.run([sys.executable, "-c", code, str(path), str(repeats), str(PEER_TIMEOUT_S * 0.9)],
                              capture_output=True, text=True, timeout=PEER_TIMEOUT_S)
    except subprocess.TimeoutExpired:
        return Result(name, None, mb, n_frames, f"skipped: took more than {PEER_TIMEOUT_S:.0f} s")
    if proc.returncode != 0:
        last = (proc.stderr.strip().splitlines() or ["no output"])[-1]
        return Result(name, None, mb, n_frames, f"skipped: {last}")
    out = json.loads(proc.stdout.strip().splitlines()[-1])
    if out["frames"] != n_frames:
        return Result(name, None, mb, n_frames, f"skipped: read {out['frames']} frames, expected {n_frames}")
    note = f"best of {out['runs']}" + (" (parse only, no array conversion)" if name == "bvhio" else "")
    return Result(name, out["seconds"], mb, n_frames, note)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=8000)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="tiny smoke run: 120 frames, one repeat")
    args = ap.parse_args()
    if args.quick:
        args.frames, args.repeats = 120, 1

    with tempfile.TemporaryDirectory() as tmp:
        path, write_s, skeleton_source = make_file(Path(tmp), args.frames)
        data = path.read_bytes()
        mb = len(data) / 1e6
        cut = data.index(b"Frame Time:")
        block = data[data.index(b"\n", cut) + 1:]
        block_path = Path(tmp) / "motion_block.txt"
        block_path.write_bytes(block)
        print(f"file: {args.frames} frames x 228 channels, {mb:.1f} MB (motion block {len(block) / 1e6:.1f} MB); "
              f"write_bvh took {write_s:.3f} s")
        print(f"skeleton: {skeleton_source}")

        read_bvh(path)  # warm imports (pyarrow) outside the timing
        ours = Result("ours (read_bvh)", best_of(lambda: read_bvh(path), args.repeats), mb, args.frames)
        parsed = read_bvh(path)
        assert parsed.motion.shape == (args.frames, 228)
        loadtxt = Result("numpy.loadtxt (motion block)",
                         best_of(lambda: np.loadtxt(block_path, dtype=np.float32), args.repeats),
                         len(block) / 1e6, args.frames)
        check = np.loadtxt(io.BytesIO(block), dtype=np.float32)
        assert np.array_equal(check, parsed.motion), "loadtxt and read_bvh disagree"
        peers = [run_peer(name, path, args.repeats, mb, args.frames) for name in PEER_CODE]

    print(f"\n{'parser':34s} {'seconds':>9s} {'MB/s':>8s} {'frames/s':>11s}  note")
    for r in [ours, loadtxt, *peers]:
        if r.seconds is None:
            print(f"{r.name:34s} {'-':>9s} {'-':>8s} {'-':>11s}  {r.note}")
        else:
            print(f"{r.name:34s} {r.seconds:9.3f} {r.mb_s:8.1f} {r.frames_s:11.0f}  {r.note}")
    timed = [p for p in peers if p.seconds is not None]
    fastest = max(timed, key=lambda p: p.mb_s) if timed else None
    ratio_lt = ours.mb_s / loadtxt.mb_s
    ratio_peer = ours.mb_s / fastest.mb_s if fastest else None
    print(f"\nours vs numpy.loadtxt: {ratio_lt:.2f}x (goal >= 1)")
    if fastest:
        print(f"ours vs fastest peer ({fastest.name}): {ratio_peer:.1f}x (goal >= 1.5)")
    print(json.dumps({
        "frames": args.frames,
        "file_mb": round(mb, 3),
        "ours_seconds": round(ours.seconds, 4),
        "ours_mb_s": round(ours.mb_s, 2),
        "ours_frames_s": round(ours.frames_s, 1),
        "loadtxt_mb_s": round(loadtxt.mb_s, 2),
        "fastest_peer": fastest.name if fastest else None,
        "fastest_peer_mb_s": round(fastest.mb_s, 3) if fastest else None,
        "ratio_vs_loadtxt": round(ratio_lt, 3),
        "ratio_vs_fastest_peer": round(ratio_peer, 2) if ratio_peer else None,
        "write_seconds": round(write_s, 4),
        "peers": {p.name: (round(p.mb_s, 3) if p.seconds else p.note) for p in peers},
    }))


if __name__ == "__main__":
    main()
