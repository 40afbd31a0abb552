"""`gesturedb preview`: a stick-figure MP4 of a motion file or of a stored take, with its speech, optionally beside
a second motion (a file or a stored generation), each frame captioned with what it shows and its time."""
from __future__ import annotations

import argparse
import sys
from dataclasses import dataclass
from pathlib import Path

from gesturedb.cli.common import at_least, existing_file, existing_warehouse, output_file, positive

DESCRIPTION = ("Draws a motion as a stick figure (front view, the camera fitted to the joints that move: the upper "
               "body) and writes an H.264 MP4 at the motion's frame rate with the ffmpeg of imageio-ffmpeg. The "
               "motion is a FILE (a BVH, or a BEAT2 SMPL-X .npz with --smplx-model) or a stored take "
               "(--warehouse WH --take ID, its speech from the lake). --audio muxes speech in as AAC, cut or padded "
               "to the motion's length; --compare (a file) or --compare-generation (a stored generation) draws a "
               "second motion, resampled to the first one's rate, in red to the right of it (blue). Each panel's "
               "caption names the take, generation or file, its speaker and method, and the frame's time.")
MIN_SIZE = 16
ACCEPTS = "preview reads BVH (.bvh) or BEAT2 SMPL-X .npz (with --smplx-model)"
SMPLX_SITE = "https://smpl-x.is.tue.mpg.de"
NO_BONES_FIX = ("a BEAT2 motion gets them from the SMPL-X body model: preview its .npz with --smplx-model PATH "
                "(or ingest it with --smplx-model PATH)")


def add_parser(subparsers, command: str | None = None) -> None:
    """Register `preview`."""
    p = subparsers.add_parser("preview", help="stick-figure MP4 of a motion file or a stored take, with its speech",
                              description=DESCRIPTION)
    p.add_argument("file", type=Path, nargs="?", metavar="FILE",
                   help="the motion to draw: a BVH, or a BEAT2 SMPL-X .npz (with --smplx-model); or, instead, "
                        "--warehouse WH --take ID")
    p.add_argument("--warehouse", type=Path, metavar="WH", help="warehouse of --take and --compare-generation")
    p.add_argument("--take", metavar="ID", help="draw this stored take (with its speech from the lake) instead of FILE")
    p.add_argument("--snapshot", type=int, help="read the warehouse as it was at this snapshot "
                                                "(`gesturedb snapshots`; default: now)")
    p.add_argument("--audio", type=Path, metavar="WAV",
                   help="speech to mux in with FILE (WAV, FLAC, MP3, ...: any format ingest reads)")
    p.add_argument("--out", type=Path, required=True, metavar="MP4", help="MP4 to write")
    p.add_argument("--compare", type=Path, metavar="FILE",
                   help="a second motion file (BVH or BEAT2 .npz) drawn to the right (e.g. the ground truth)")
    p.add_argument("--compare-generation", metavar="GEN_ID",
                   help="a stored generation (generations.generation_id) drawn to the right")
    p.add_argument("--smplx-model", type=Path, metavar="PATH",
                   help=f"SMPL-X body model file (SMPLX_NEUTRAL_2020.npz from {SMPLX_SITE}): the bone lengths of "
                        "a BEAT2 .npz")
    p.add_argument("--size", type=int, default=480,
                   help="height of the video and width of each panel in pixels (default 480; odd sizes round up)")
    p.add_argument("--fps", type=int,
                   help="frame rate of the video (default: the motion's own; another rate resamples the motion)")
    p.set_defaults(run=run)


@dataclass(frozen=True)
class Drawn:
    """One panel's motion and its caption."""

    clip: object  # pipeline.preview.clip.StickClip
    caption: object  # pipeline.preview.caption.Caption
    what: str  # how errors name it: a path, `take X`, `generation Y`


# --- files --------------------------------------------------------------------------------------------
def describe(head: bytes) -> str:
    """What the first bytes of a file say it is, in a few words."""
    if not head:
        return "empty (0 bytes)"
    magics = [(b"RIFF", "a RIFF file (WAV audio?)"), (b"RF64", "an RF64 audio file"), (b"fLaC", "a FLAC audio file"),
              (b"OggS", "an Ogg file"), (b"ID3", "an MP3 audio file"), (b"FORM", "an AIFF audio file"),
              (b"\x93NUMPY", "a NumPy .npy array, not an .npz archive"), (b"\x89HDF", "an HDF5 file"),
              (b"PAR1", "a Parquet file"), (b"\x1f\x8b", "gzip data"), (b"%PDF", "a PDF file"),
              (b"\x89PNG", "a PNG image"), (b"\xff\xd8\xff", "a JPEG image"), (b"SQLite format", "an SQLite database")]
    for magic, what in magics:
        if head.startswith(magic):
            return "a WAV audio file" if magic == b"RIFF" and head[8:12] == b"WAVE" else what
    if head[4:8] == b"ftyp":
        return "an MP4/QuickTime file"
    if len(head) > 1 and head[0] == 0xFF and head[1] & 0xE0 == 0xE0:
        return "an MP3 audio file"
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError:
        text = ""
    line = text.strip().splitlines()[0][:40] if text.strip() else ""
    if line and line.isprintable():
        return f"text starting {line!r}"
    return f"binary data starting {head[:8]!r}"


def sniff_motion(path: Path) -> str:
    """'bvh' or 'npz' by the file's first bytes (not its name); a ValueError says what preview reads."""
    if not path.exists():
        raise FileNotFoundError(f"{path} does not exist")
    if path.is_dir():
        raise ValueError(f"{path} is a folder; {ACCEPTS}")
    with path.open("rb") as fh:
        head = fh.read(64)
    if head.startswith((b"PK\x03\x04", b"PK\x05\x06")):  # a zip archive: NumPy's .npz
        return "npz"
    if head.lstrip(b"\xef\xbb\xbf \t\r\n")[:9].upper() == b"HIERARCHY":
        return "bvh"
    raise ValueError(f"{path} is {describe(head)}; {ACCEPTS}")


def speaker_text(speaker_id: int | None, name: str | None = None) -> str | None:
    """'speaker 2 (scott)', 'speaker 2', or None."""
    if speaker_id is None:
        return None
    return f"speaker {speaker_id}" + (f" ({name})" if name else "")


def file_speaker(stem: str) -> str | None:
    """The speaker a BEAT-style file name starts with (`2_scott_0_1_1` -> 'speaker 2 (scott)'), else None."""
    parts = stem.split("_")
    if not parts[0].isdigit():
        return None
    return speaker_text(int(parts[0]), parts[1] if len(parts) > 1 and parts[1].isalpha() else None)


def read_file(path: Path, smplx_model: Path | None) -> Drawn:
    """A BVH or a BEAT2 .npz as a clip; one-line errors name the file and, for a .npz, `--smplx-model PATH`."""
    from pipeline.errors import BvhError, MotionError
    from pipeline.preview.caption import Caption
    from pipeline.preview.clip import StickClip

    kind = sniff_motion(path)
    if kind == "bvh":
        from pipeline.formats.bvh import read_bvh

        bvh = read_bvh(path)
        if bvh.n_frames == 0:
            raise BvhError(path, "has no motion frames to draw")
        return Drawn(StickClip.from_bvh(bvh), Caption(path.name, file_speaker(path.stem), "BVH"), str(path))
    from pipeline.datasets.beat2 import smplx_to_bvh
    from pipeline.formats.smplx import read_smplx_motion, smplx_rest_joints

    try:
        motion = read_smplx_motion(path)
    except MotionError as exc:  # another .npz (an export, a model file): what it lacks, and what preview reads
        raise MotionError(path, f"{exc.detail}; {ACCEPTS}") from None
    if smplx_model is None:
        raise ValueError(f"{path} is a BEAT2 SMPL-X motion, whose bone lengths come from the SMPL-X body model: "
                         f"give --smplx-model PATH (SMPLX_NEUTRAL_2020.npz from {SMPLX_SITE})")
    if motion.n_frames == 0:
        raise MotionError(path, "has no motion frames to draw")
    bvh = smplx_to_bvh(motion, smplx_rest_joints(smplx_model, motion.betas))
    return Drawn(StickClip.from_bvh(bvh), Caption(path.name, file_speaker(path.stem), "BEAT2 SMPL-X"), str(path))


def read_audio(path: Path | None):
    """Mono samples at the video's audio rate (None without --audio); an AudioError names a bad file."""
    if path is None:
        return None
    from pipeline.formats.audio import load_audio
    from pipeline.preview.video import AUDIO_RATE

    return load_audio(path, AUDIO_RATE).samples


# --- the warehouse ------------------------------------------------------------------------------------
def stored_drawn(stored) -> Drawn:
    """A warehouse.motions.StoredMotion as a panel; refused when its skeleton has no bone lengths."""
    from pipeline.preview.caption import Caption
    from pipeline.preview.clip import StickClip

    what = f"{stored.kind} {stored.motion_id}"
    if not stored.has_positions:
        from pipeline.datasets import bone_lengths_help

        raise ValueError(f"{what}: speaker {stored.speaker_id}'s skeleton has no bone lengths (a BEAT2 take "
                         f"ingested without --smplx-model), so its figure would be one dot; {bone_lengths_help()}")
    if stored.kind == "take":
        caption = Caption(stored.motion_id, speaker_text(stored.speaker_id, stored.speaker_name), stored.method)
    else:
        caption = generation_caption(stored.motion_id, stored.speaker_id, stored.method)
    return Drawn(StickClip.from_skeleton(stored.skeleton, stored.motion, stored.fps), caption, what)


def generation_caption(generation_id: str, speaker_id: int, mode: str):
    """The caption of a generated motion: its id, speaker and search mode."""
    from pipeline.preview.caption import Caption

    return Caption(generation_id, speaker_text(speaker_id), f"generated ({mode})")


def check_drawable(drawn: Drawn) -> None:
    """Refuse a figure that would be one dot, naming it and the fix."""
    from pipeline.preview.clip import FigureError

    try:
        drawn.clip.check_drawable()
    except FigureError as exc:
        raise ValueError(f"{drawn.what}: {exc}; {NO_BONES_FIX}") from None


def write_motion_preview(path: Path, skeleton, motion, fps: float, audio_path: Path | None = None,
                         size: int = 480, caption=None):
    """The MP4 preview of `motion` on a stored skeleton (what `generate --preview` writes), with its speech."""
    from pipeline.preview.caption import Caption
    from pipeline.preview.clip import StickClip, write_preview

    drawn = Drawn(StickClip.from_skeleton(skeleton, motion, fps), caption or Caption(Path(path).stem), str(path))
    check_drawable(drawn)
    return write_preview(path, drawn.clip, read_audio(audio_path), size=size, captions=[drawn.caption])


# --- the command --------------------------------------------------------------------------------------
def check_sources(args: argparse.Namespace) -> None:
    """Exactly one motion (FILE or --take), and the options that go with each."""
    if (args.file is None) == (args.take is None):
        raise ValueError("give the motion to draw: a FILE (BVH, or BEAT2 .npz with --smplx-model) or "
                         "--warehouse WH --take ID" + (", not both" if args.file is not None else ""))
    needs = [o for o, v in (("--take", args.take), ("--compare-generation", args.compare_generation),
                            ("--snapshot", args.snapshot)) if v is not None]
    if needs and args.warehouse is None:
        raise ValueError(f"{needs[0]} needs --warehouse WH")
    if args.warehouse is not None and args.take is None and args.compare_generation is None:
        raise ValueError("--warehouse is for --take ID or --compare-generation GEN_ID")
    if args.compare is not None and args.compare_generation is not None:
        raise ValueError("give --compare FILE or --compare-generation GEN_ID, not both")
    if args.take is not None and args.audio is not None:
        raise ValueError("--audio is for a FILE: a stored take's speech comes from the lake")


def run(args: argparse.Namespace) -> int:
    """`gesturedb preview`: every input is read (and refused with one line) before anything is drawn."""
    from pipeline.contract import SAMPLE_RATE
    from pipeline.preview.video import AUDIO_RATE, VideoError

    check_sources(args)
    output_file("--out", args.out)
    at_least("--size", args.size, MIN_SIZE)
    positive("--fps", args.fps)
    existing_file("--smplx-model", args.smplx_model)
    wh = None
    if args.warehouse is not None:
        wh = existing_warehouse(args.warehouse)
        if args.snapshot is not None:
            from warehouse.lake import check_snapshot

            check_snapshot(wh.connection(), args.snapshot)
    if args.take is not None:
        from warehouse.motions import stored_take

        stored = stored_take(wh, args.take, args.snapshot)
        main_panel, audio, rate = stored_drawn(stored), stored.audio, SAMPLE_RATE
    else:
        main_panel, audio, rate = read_file(args.file, args.smplx_model), None, AUDIO_RATE
    compare = None
    if args.compare is not None:
        compare = read_file(args.compare, args.smplx_model)
    elif args.compare_generation is not None:
        from warehouse.motions import stored_generation

        compare = stored_drawn(stored_generation(wh, args.compare_generation, args.snapshot))
    if args.audio is not None:
        audio = read_audio(args.audio)
    panels = [main_panel] + ([compare] if compare else [])
    for drawn in panels:
        check_drawable(drawn)
    from pipeline.preview.clip import write_preview

    clip = main_panel.clip.resampled(args.fps) if args.fps else main_panel.clip
    try:
        info = write_preview(args.out, clip, audio, rate, compare=compare.clip if compare else None, size=args.size,
                             captions=[d.caption for d in panels])
    except VideoError as exc:  # ffmpeg's own words, on one line
        if args.debug:
            raise
        print(f"gesturedb preview: {exc}", file=sys.stderr)
        return 1
    print(f"wrote {info.path}: {info.n_frames} frames at {info.fps:g} fps ({info.duration_s:.2f} s), "
          f"{info.width}x{info.height}" + (", with audio" if audio is not None else ""))
    return 0
