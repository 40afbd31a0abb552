"""Benchmark: the vectorised stick-figure drawer vs matplotlib drawing frame by frame, on BEAT-size motion.

Run: .venv/bin/python bench/preview.py [--seconds 10] [--size 480] [--peer-frames 240] [--quick]
--quick is a seconds-long smoke run (1 s of motion at 120 px, 24 peer frames); its figures are meaningless.
The last printed line is one JSON object with the headline numbers.

The motion is 120 fps on BEAT's speaker-2 skeleton (75 joints and 13 End Sites, 87 bones): the synthetic
BEAT BVH in ../shared (fixtures/beat/synthetic/) played forwards and backwards to --seconds when it exists,
else the demo corpus's motion (pipeline.demo.corpus), so a fresh clone runs too. GESTUREDB_SHARED=/path
points at another shared folder (GESTUREDB_SHARED=/nonexistent: behave as if ../shared were absent).

Both drawers get the same joint positions (forward kinematics once, outside the timing), the same fixed
front camera and square frames, and return (F, H, W, 3) uint8 RGB. Ours draws chunks of frames at once
(pipeline.preview.stick_figure.render_frames); the peer is matplotlib used the fast way: one Agg figure,
one LineCollection whose segments are replaced each frame, canvas.draw() and the RGBA buffer copied out.
The whole `write_preview` (forward kinematics, drawing and H.264 encoding by ffmpeg, no audio) is timed too,
since encoding, not drawing, is what a preview's wall time is made of.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from pipeline.preview.clip import StickClip, layout, write_preview
from pipeline.preview.stick_figure import BACKGROUND, MOTION_COLOUR, Camera, bones, render_frames

SHARED = Path(os.environ.get("GESTUREDB_SHARED") or ROOT.parent / "shared")
BEAT_FIXTURE = SHARED / "fixtures" / "beat" / "synthetic" / "beat_skeleton_spk2_synthetic_120fps.bvh"
BEAT_FPS = 120


def beat_motion(seconds: float) -> tuple[StickClip, str]:
    """`seconds` of 120 fps motion on BEAT's speaker-2 skeleton, and where it came from."""
    n = round(seconds * BEAT_FPS)
    if BEAT_FIXTURE.exists():
        from pipeline.formats.bvh import read_bvh

        bvh = read_bvh(BEAT_FIXTURE)
        period = 2 * bvh.n_frames - 2  # forwards, then backwards: no jump where the loop closes
        i = np.arange(n) % period
        i = np.where(i < bvh.n_frames, i, period - i)
        return StickClip.from_skeleton(bvh, bvh.motion[i], bvh.fps), f"{BEAT_FIXTURE} (looped)"
    from pipeline.demo.take import DemoTake, synthesize_take

    take = synthesize_take(DemoTake("2_scott_0_1_1", 2, max(n / BEAT_FPS, 3.0), 1))  # 3 s: its shortest take
    return (StickClip.from_skeleton(take.skeleton, take.motion_120fps[:n], BEAT_FPS),
            "pipeline.demo.corpus (no shared fixture)")


def draw_ours(positions: np.ndarray, lay) -> tuple[float, int]:
    """Seconds to draw every frame in the preview's chunks, and the figure pixels of the first frame."""
    t = time.perf_counter()
    for start in range(0, len(positions), lay.chunk_frames):
        frames = render_frames(lay.figures, [positions[start:start + lay.chunk_frames]], lay.height, lay.width,
                               lay.radius)
    seconds = time.perf_counter() - t
    first = render_frames(lay.figures, [positions[:1]], lay.height, lay.width, lay.radius)[0]
    del frames
    return seconds, int((first != BACKGROUND).any(axis=-1).sum())


def draw_matplotlib(positions: np.ndarray, parents: np.ndarray, camera: Camera, radius: int) -> tuple[float, int]:
    """The peer: seconds to draw the frames one by one with matplotlib, and the figure pixels of the first."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.collections import LineCollection

    dpi = 100
    fig = plt.figure(figsize=(camera.width / dpi, camera.height / dpi), dpi=dpi)
    ax = fig.add_axes((0, 0, 1, 1))
    ax.set_axis_off()
    # the same view as ours: world units per pixel 1 / scale, centred on the camera's centre
    half_w, half_h = (camera.width - 1) / 2 / camera.scale, (camera.height - 1) / 2 / camera.scale
    ax.set_xlim(camera.centre[0] - half_w, camera.centre[0] + half_w)
    ax.set_ylim(camera.centre[1] - half_h, camera.centre[1] + half_h)
    pairs = bones(parents)
    lines = LineCollection([], colors=[np.array(MOTION_COLOUR) / 255], linewidths=(2 * radius + 1) * 72 / dpi)
    ax.add_collection(lines)
    first = None
    t = time.perf_counter()
    for p in positions:  # the peer's way: one frame at a time
        lines.set_segments(np.stack([p[pairs[:, 0], :2], p[pairs[:, 1], :2]], axis=1))
        fig.canvas.draw()
        frame = np.asarray(fig.canvas.buffer_rgba())[..., :3].copy()
        first = frame if first is None else first
    seconds = time.perf_counter() - t
    plt.close(fig)
    # anti-aliased edges: count pixels clearly off the white background
    return seconds, int((first.astype(int).min(axis=-1) < 250).sum())


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seconds", type=float, default=10.0, help="seconds of 120 fps motion (default 10)")
    ap.add_argument("--size", type=int, default=480, help="frame height and width in pixels (default 480)")
    ap.add_argument("--peer-frames", type=int, default=240, help="frames matplotlib draws (default 240)")
    ap.add_argument("--quick", action="store_true", help="tiny smoke run: 1 s at 120 px, 24 peer frames")
    args = ap.parse_args()
    if args.quick:
        args.seconds, args.size, args.peer_frames = 1.0, 120, 24

    clip, source = beat_motion(args.seconds)
    lay = layout(clip, size=args.size)
    figure = lay.figures[0]
    positions = clip.positions(np.arange(clip.n_frames))
    print(f"motion: {clip.n_frames} frames at {clip.fps:g} fps, {len(bones(figure.parents))} bones; {source}")
    print(f"frames: {lay.width}x{lay.height}, lines {2 * lay.radius + 1} px, chunks of {lay.chunk_frames} frames")

    draw_ours(positions[: lay.chunk_frames], lay)  # warm-up: page faults and caches
    ours_s, ours_ink = draw_ours(positions, lay)
    n_peer = min(args.peer_frames, clip.n_frames)
    peer_s, peer_ink = draw_matplotlib(positions[:n_peer], figure.parents, figure.camera, lay.radius)
    with tempfile.TemporaryDirectory() as tmp:
        t = time.perf_counter()
        write_preview(Path(tmp) / "bench.mp4", clip, size=args.size)
        mp4_s = time.perf_counter() - t
        mp4_mb = (Path(tmp) / "bench.mp4").stat().st_size / 1e6
    ours_fps, peer_fps, mp4_fps = clip.n_frames / ours_s, n_peer / peer_s, clip.n_frames / mp4_s
    ratio = ours_fps / peer_fps

    print(f"\n{'drawer':40s} {'frames':>7s} {'seconds':>9s} {'frames/s':>10s} {'px frame 0':>10s}")
    print(f"{'ours (numpy, chunks of frames)':40s} {clip.n_frames:7d} {ours_s:9.3f} {ours_fps:10.0f} {ours_ink:10d}")
    print(f"{'matplotlib (LineCollection, per frame)':40s} {n_peer:7d} {peer_s:9.3f} {peer_fps:10.0f} {peer_ink:10d}")
    print(f"{'write_preview: FK + draw + H.264':40s} {clip.n_frames:7d} {mp4_s:9.3f} {mp4_fps:10.0f}  "
          f"({mp4_mb:.2f} MB)")
    print(f"\nours vs matplotlib: {ratio:.1f}x the frames per second")
    print(json.dumps({
        "frames": clip.n_frames,
        "fps": clip.fps,
        "size": args.size,
        "motion": "shared" if BEAT_FIXTURE.exists() else "demo",
        "ours_frames_s": round(ours_fps, 1),
        "matplotlib_frames_s": round(peer_fps, 1),
        "matplotlib_frames": n_peer,
        "ratio_vs_matplotlib": round(ratio, 2),
        "ours_px_frame0": ours_ink,
        "matplotlib_px_frame0": peer_ink,
        "mp4_frames_s": round(mp4_fps, 1),
        "mp4_seconds": round(mp4_s, 3),
        "mp4_mb": round(mp4_mb, 3),
    }))


if __name__ == "__main__":
    main()
