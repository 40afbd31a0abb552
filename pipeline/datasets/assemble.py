"""The part of reading a take that every dataset shares: resampling, the joint map, the skeleton and the overlap rule.

A recipe (pipeline/datasets/<name>) reads its dataset's files into a `Bvh`-shaped motion (BEAT2's SMPL-X
archives become one), audio and words, and says how its splits follow from the take's length; `assemble_take`
does the rest the same way for every dataset: resampling to the contract's frame rate, the joint map's rotation
matrices, the skeleton's reference frame and the cut, and it validates the result (pipeline/datasets/processed.py).
"""
from __future__ import annotations

import hashlib
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from pipeline.contract import FPS
from pipeline.datasets.options import MISMATCH_LIMIT_S, IngestOptions
from pipeline.datasets.processed import Alignment, ProcessedTake, Skeleton, SplitRange, TakeIdentity, TakeWarning
from pipeline.errors import AlignmentError, MotionError
from pipeline.formats.annotations import LabelIntervals
from pipeline.formats.audio import DecodedAudio
from pipeline.formats.bvh import Bvh
from pipeline.formats.sources import TakeSource
from pipeline.motion.joint_maps import JointMap
from pipeline.motion.resample import resample_motion
from pipeline.motion.upper_body import upper_body_rotmat

# A take's split ranges from its stored length in seconds (n_frames / FPS): only assemble_take knows that length,
# the overlap rule's cut.
SplitsOf = Callable[[float], list[SplitRange]]


def whole_take(split: str) -> SplitsOf:
    """Splits that put the whole take in one split (every dataset but BEAT, whose 1-hour speakers cut halves)."""
    return lambda duration_s: [SplitRange(split, 0.0, duration_s)]


@dataclass
class TakeParts:
    """One take's sources as a recipe read them, before resampling and the cut."""

    name: TakeIdentity
    source: TakeSource
    motion: Bvh
    motion_path: str
    joint_map: JointMap
    audio: DecodedAudio
    audio_path: str
    word_starts: np.ndarray
    word_ends: np.ndarray
    words: list[str]
    words_path: str | None = None
    annotations: list[LabelIntervals] = field(default_factory=list)
    warnings: list[TakeWarning] = field(default_factory=list)
    has_positions: bool = True


def skeleton_id_for(bvh: Bvh) -> str:
    """Content hash of a hierarchy: names, parents, offsets (to 1e-6), channels and End Sites."""
    h = hashlib.sha256()
    h.update("|".join(bvh.names).encode())
    h.update(np.asarray(bvh.parents, np.int64).tobytes())
    h.update(np.round(np.asarray(bvh.offsets, np.float64), 6).tobytes())
    h.update(";".join(",".join(c) for c in bvh.channels).encode())
    h.update(np.asarray(bvh.end_site_parents, np.int64).tobytes())
    h.update(np.round(np.asarray(bvh.end_site_offsets, np.float64), 6).tobytes())
    return h.hexdigest()[:16]


def assemble_take(parts: TakeParts, options: IngestOptions, splits: SplitsOf) -> ProcessedTake:
    """Resample, convert to the joint map's rotation matrices, apply the overlap rule, give the take the recipe's
    splits of its cut length, and validate it (a TakeError names what contradicts)."""
    bvh, warnings = parts.motion, list(parts.warnings)
    rate = 1.0 / bvh.frame_time
    # Frame Time is written rounded (0.033333 for 30 fps): a rate that near an integer is that integer, so that
    # 30 fps upsamples to every second 60 fps frame rather than drifting by one frame per take
    source_fps = float(round(rate)) if abs(rate - round(rate)) <= 1e-3 * rate else rate
    motion_60 = resample_motion(bvh.motion, bvh.channels, source_fps, FPS)
    if motion_60.shape[0] < 2:
        raise MotionError(parts.motion_path, f"only {motion_60.shape[0]} frame(s) at {FPS} fps")
    rotmat = upper_body_rotmat(bvh.names, bvh.channels, motion_60, options.rotation_convention,
                               source=parts.motion_path, joint_map=parts.joint_map)
    motion_s = bvh.n_frames * bvh.frame_time
    audio_s = parts.audio.duration_s
    if options.overlap == "refuse" and abs(audio_s - motion_s) > MISMATCH_LIMIT_S:
        raise AlignmentError(parts.audio_path, f"audio is {audio_s:.3f} s but motion ({parts.motion_path}) is "
                             f"{motion_s:.3f} s: they differ by more than {MISMATCH_LIMIT_S:g} s (--overlap refuse)")
    audio_frames = int(np.floor(audio_s * FPS + 1e-9))
    if options.overlap == "pad":
        n = max(len(rotmat), audio_frames)
        rotmat = np.concatenate([rotmat, np.repeat(rotmat[-1:], n - len(rotmat), axis=0)])  # hold the last pose
    else:
        n = min(len(rotmat), audio_frames)
        if n < 2:
            raise AlignmentError(parts.audio_path, f"audio ({audio_s:.3f} s) and motion ({motion_s:.3f} s) "
                                 f"overlap by fewer than 2 frames")
        rotmat = rotmat[:n]
    cut_s = n / FPS
    starts, ends, words = parts.word_starts, parts.word_ends, parts.words
    words_s = float(ends.max()) if len(ends) else None
    keep = starts < cut_s  # words that start inside the take; the last one ends at the cut at the latest
    starts, ends = starts[keep], np.minimum(ends[keep], cut_s)
    words = [w for w, k in zip(words, keep) if k]
    if abs(audio_s - motion_s) > MISMATCH_LIMIT_S:
        warnings.append(TakeWarning(parts.audio_path, "audio", f"audio is {audio_s:.3f} s but motion is "
                                    f"{motion_s:.3f} s (differ by {audio_s - motion_s:+.3f} s); "
                                    f"{options.overlap} to {cut_s:.3f} s"))
    if words_s is not None and words_s > motion_s + MISMATCH_LIMIT_S:
        warnings.append(TakeWarning(parts.words_path or parts.audio_path, "textgrid", f"words run to "
                                    f"{words_s:.3f} s, past the motion's {motion_s:.3f} s"))
    skeleton = Skeleton(skeleton_id_for(bvh), list(bvh.names), np.asarray(bvh.parents, np.int32),
                        np.asarray(bvh.offsets, np.float64), list(bvh.channels),
                        np.asarray(bvh.end_site_parents, np.int32), np.asarray(bvh.end_site_offsets, np.float64),
                        float(bvh.frame_time), np.median(motion_60, axis=0).astype(np.float32), parts.joint_map)
    alignment = Alignment(float(bvh.frame_time), motion_s, bvh.header_frames * bvh.frame_time, audio_s, words_s,
                          options.overlap, cut_s)
    take = ProcessedTake(
        name=parts.name, source=parts.source, bvh_source_fps=bvh.fps, source_frames=bvh.n_frames,
        header_frames=bvh.header_frames, skeleton=skeleton, joint_map=parts.joint_map, rotmat_60fps=rotmat,
        audio=parts.audio, word_starts=starts, word_ends=ends, words=words, annotations=parts.annotations,
        splits=list(splits(cut_s)), options=options, alignment=alignment, warnings=warnings,
        has_positions=parts.has_positions)
    take.validate()
    return take
