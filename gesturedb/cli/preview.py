"""`gesturedb preview`: a stick-figure MP4 of a BVH at its frame rate, with speech muxed in, optionally side by side."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

from gesturedb.cli.common import at_least, output_file, positive

DESCRIPTION = ("Draws a BVH as a stick figure (front view, the camera fitted to the whole clip) and writes an H.264 "
               "MP4 at the motion's frame rate with the ffmpeg of imageio-ffmpeg. --audio muxes speech in as AAC, "
               "cut or padded to the motion's length; --compare draws a second BVH (e.g. the ground truth, resampled "
               "to the motion's rate) in red to the right of the motion, which is drawn in blue.")
MIN_SIZE = 16


def add_parser(subparsers, command: str | None = None) -> None:
    """Register `preview`."""
    p = subparsers.add_parser("preview", help="stick-figure MP4 of a BVH, with its speech", description=DESCRIPTION)
    p.add_argument("bvh", type=Path, help="the motion to draw")
    p.add_argument("--audio", type=Path, metavar="WAV", help="speech to mux in (WAV, FLAC, MP3, ...: any format ingest reads)")
    p.add_argument("--out", type=Path, required=True, metavar="MP4", help="MP4 to write")
    p.add_argument("--compare", type=Path, metavar="BVH", help="a second BVH drawn to the right (e.g. the ground truth)")
    p.add_argument("--size", type=int, default=480,
                   help="height of the video and width of each panel in pixels (default 480; odd sizes round up)")
    p.add_argument("--fps", type=int,
                   help="frame rate of the video (default: the motion's own; another rate resamples the motion)")
    p.set_defaults(run=run)


def read_clip(path: Path):
    """A BVH as a StickClip; a BvhError names the file when it is missing, unreadable or has no frames."""
    from pipeline.errors import BvhError
    from pipeline.formats.bvh import read_bvh
    from pipeline.preview.clip import StickClip

    bvh = read_bvh(path)
    if bvh.n_frames == 0:
        raise BvhError(path, "has no motion frames to draw")
    return StickClip.from_bvh(bvh)


def read_audio(path: Path | None):
    """Mono samples at the video's audio rate (None without --audio); an AudioError names a bad file."""
    if path is None:
        return None
    from pipeline.formats.audio import load_audio
    from pipeline.preview.video import AUDIO_RATE

    return load_audio(path, AUDIO_RATE).samples


def write_motion_preview(path: Path, skeleton, motion, fps: float, audio_path: Path | None = None,
                         size: int = 480):
    """The MP4 preview of `motion` on a stored skeleton (what `generate --preview` writes), with its speech."""
    from pipeline.preview.clip import StickClip, write_preview

    return write_preview(path, StickClip.from_skeleton(skeleton, motion, fps), read_audio(audio_path), size=size)


def run(args: argparse.Namespace) -> int:
    """`gesturedb preview`: every input is read (and refused with one line) before anything is drawn."""
    from pipeline.preview.video import VideoError

    output_file("--out", args.out)
    at_least("--size", args.size, MIN_SIZE)
    positive("--fps", args.fps)
    clip = read_clip(args.bvh)
    compare = read_clip(args.compare) if args.compare else None
    audio = read_audio(args.audio)
    from pipeline.preview.clip import write_preview

    clip = clip.resampled(args.fps) if args.fps else clip
    try:
        info = write_preview(args.out, clip, audio, compare=compare, size=args.size)
    except VideoError as exc:  # ffmpeg's own words, on one line
        if args.debug:
            raise
        print(f"gesturedb preview: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {info.path}: {info.n_frames} frames at {info.fps:g} fps ({info.duration_s:.2f} s), "
          f"{info.width}x{info.height}" + (", with audio" if audio is not None else ""))
    return 0
