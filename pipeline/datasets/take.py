"""What ingest stores of one take, whatever its dataset, and the overlap rule that cuts motion, audio and words.

A recipe (pipeline/datasets/<name>.py) reads its dataset's files into a `Bvh`-shaped motion (BEAT2's SMPL-X
archives become one), audio and words; `assemble_take` does the rest the same way for every dataset: resampling
to the contract's frame rate, the joint map's rotation matrices, the skeleton's reference frame and the cut.
"""
from __future__ import annotations

import hashlib
from dataclasses import dataclass, field

import numpy as np

from pipeline.contract import FPS
from pipeline.errors import AlignmentError, MotionError
from pipeline.formats.annotations import LabelIntervals
from pipeline.formats.audio import DecodedAudio
from pipeline.formats.bvh import Bvh
from pipeline.formats.sources import TakeSource
from pipeline.motion.joint_maps import BEAT, JointMap
from pipeline.motion.resample import resample_motion
from pipeline.motion.upper_body import upper_body_rotmat

MISMATCH_LIMIT_S = 1.0  # audio and motion lengths further apart than this are flagged (and refused by `refuse`)
ROTATION_CONVENTIONS = ("physical", "qpgesture")
# trim: cut motion, audio and words to the span both motion and audio cover; pad: extend the shorter one (the
# last pose held, silence) to the longer; refuse: fail takes whose lengths differ by more than MISMATCH_LIMIT_S,
# trim the others.
OVERLAP_RULES = ("trim", "pad", "refuse")


@dataclass(frozen=True)
class IngestOptions:
    """Choices that change what a take's rows hold; part of its commit id."""

    rotation_convention: str = "physical"
    split_rule: str = "beat"
    overlap: str = "trim"
    smplx_model: str | None = None  # SMPL-X model file that gives BEAT2 skeletons their bone lengths
    smplx_model_sha256: str | None = None  # its content, for the commit id (a path alone says nothing)

    def __post_init__(self) -> None:
        if self.rotation_convention not in ROTATION_CONVENTIONS:
            raise ValueError(f"unknown rotation convention {self.rotation_convention!r}; "
                             f"choose one of {', '.join(ROTATION_CONVENTIONS)}")
        if self.overlap not in OVERLAP_RULES:
            raise ValueError(f"unknown overlap rule {self.overlap!r}; choose one of {', '.join(OVERLAP_RULES)}")


@dataclass(frozen=True)
class TakeIdentity:
    """Who and what a take is: the dataset-independent fields of the takes table."""

    take_id: str
    dataset: str
    speaker_id: int
    speaker_name: str
    language: str = "english"
    is_conversation: bool = False
    emotion: str = "neutral"  # BEAT's emotion, ZEGGS's style
    recording_type: int | None = None  # BEAT's recording type digit
    start_id: int | None = None
    end_id: int | None = None


@dataclass
class Skeleton:
    """A full BVH hierarchy plus a reference frame of every channel, enough to write BVH back."""

    skeleton_id: str
    names: list[str]
    parents: np.ndarray
    offsets: np.ndarray
    channels: list[tuple[str, ...]]
    end_site_parents: np.ndarray
    end_site_offsets: np.ndarray
    frame_time: float
    reference_row: np.ndarray  # (C,) float32 per-channel median of the take's 60 fps motion
    joint_map: JointMap = BEAT  # which of its joints the poses hold (the takes' joint map)


@dataclass
class TakeWarning:
    """A problem that did not stop the take: recorded with severity 'warning'."""

    file: str
    stage: str
    message: str


@dataclass(frozen=True)
class SplitRange:
    """One time range of a take assigned to a split."""

    split: str
    start_s: float
    end_s: float


@dataclass(frozen=True)
class Alignment:
    """A take's lengths as its files state them, and the span it is cut to."""

    source_frame_time: float  # the motion file's frame time (BVH `Frame Time:`, 1 / mocap_frame_rate)
    motion_s: float  # complete source frames x frame time
    header_motion_s: float  # the `Frames:` header x frame time (motion_s where the format has no header)
    audio_s: float  # decoded audio
    words_s: float | None  # end of the last word; None without words
    overlap: str  # the rule
    cut_s: float  # the take's stored length: n_frames / FPS


@dataclass
class ProcessedTake:
    """Everything ingest stores for one take, as arrays."""

    name: TakeIdentity
    source: TakeSource
    bvh_source_fps: int
    source_frames: int
    header_frames: int
    skeleton: Skeleton
    joint_map: JointMap
    rotmat_60fps: np.ndarray  # (F, 9 J) float32
    audio: DecodedAudio  # as decoded: readers cut or pad it to n_frames (the overlap rule)
    word_starts: np.ndarray
    word_ends: np.ndarray
    words: list[str]
    annotations: list[LabelIntervals]
    splits: list[SplitRange]
    options: IngestOptions
    alignment: Alignment
    warnings: list[TakeWarning] = field(default_factory=list)
    has_positions: bool = True  # False: the skeleton has no bone lengths (BEAT2 without --smplx-model)

    @property
    def n_frames(self) -> int:
        return int(self.rotmat_60fps.shape[0])

    @property
    def duration_s(self) -> float:
        return self.n_frames / FPS

    @property
    def audio_motion_diff_s(self) -> float:
        """Decoded audio length minus the source motion's length (before the cut)."""
        return self.alignment.audio_s - self.alignment.motion_s


def commit_id_for(hashes: dict[str, str | None], options: IngestOptions, pipeline_version: str,
                  dataset: str = "beat") -> str:
    """Deterministic id of a take's committed content: same sources and options give the same id."""
    h = hashlib.sha256()
    for role in sorted(hashes):
        h.update(f"{role}={hashes[role] or '-'};".encode())
    h.update(f"rot={options.rotation_convention};split={options.split_rule};v={pipeline_version}".encode())
    h.update(f";overlap={options.overlap};dataset={dataset};smplx={options.smplx_model_sha256 or '-'}".encode())
    return h.hexdigest()[:16]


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


def assemble_take(parts: TakeParts, options: IngestOptions) -> ProcessedTake:
    """Resample, convert to the joint map's rotation matrices, apply the overlap rule; splits are the recipe's."""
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
    return ProcessedTake(
        name=parts.name, source=parts.source, bvh_source_fps=bvh.fps, source_frames=bvh.n_frames,
        header_frames=bvh.header_frames, skeleton=skeleton, joint_map=parts.joint_map, rotmat_60fps=rotmat,
        audio=parts.audio, word_starts=starts, word_ends=ends, words=words,
        annotations=parts.annotations, splits=[], options=options, alignment=alignment, warnings=warnings,
        has_positions=parts.has_positions)
