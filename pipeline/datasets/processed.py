"""What ingest stores of one take, whatever its dataset, and the check that its parts agree (`validate`).

A recipe's output meets every other dataset's here: `assemble_take` (pipeline/datasets/assemble.py) builds a
`ProcessedTake` and validates it, so a take whose splits, words or poses contradict its length or its joint map
fails alone, with a `TakeError` naming it, before anything is committed.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from pipeline.contract import FPS
from pipeline.datasets.options import IngestOptions
from pipeline.errors import TakeError
from pipeline.formats.annotations import LabelIntervals
from pipeline.formats.audio import DecodedAudio
from pipeline.formats.sources import TakeSource
from pipeline.motion.joint_maps import BEAT, JointMap

# Split bounds and word times are float seconds (frame counts / FPS, or numbers read from text): a microsecond
# absorbs their rounding and is far below one 60 fps frame (16.7 ms), so no real gap or overrun hides in it.
TAKE_TOLERANCE_S = 1e-6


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

    def validate(self) -> None:
        """Raise a TakeError naming the take and each contradiction among its splits, words and poses."""
        problems = (pose_problems(self.rotmat_60fps, self.joint_map) + split_problems(self.splits, self.duration_s)
                    + word_problems(self.word_starts, self.word_ends, self.words, self.duration_s))
        if problems:
            file = next((str(p) for p in self.source.files.values() if p is not None), self.name.take_id)
            raise TakeError(file, f"take {self.name.take_id} ({self.name.dataset}): {'; '.join(problems)}")


def pose_problems(rotmat: np.ndarray, joint_map: JointMap) -> list[str]:
    """What is wrong with a take's pose array for its joint map: (frames, 9 values per joint) it must be."""
    shape = np.shape(rotmat)
    if len(shape) != 2:
        return [f"poses have shape {shape}, not (frames, {joint_map.pose_dim})"]
    if shape[1] != joint_map.pose_dim:
        return [f"poses are {shape[1]} values wide, but joint map {joint_map.name}'s {joint_map.n_joints} joints "
                f"need {joint_map.pose_dim} (a 3x3 rotation matrix each)"]
    return []


def split_problems(splits: Sequence[SplitRange], duration_s: float,
                   tolerance_s: float = TAKE_TOLERANCE_S) -> list[str]:
    """What keeps a take's split ranges from covering [0, duration_s] once: gaps, overlaps, a short or long end."""
    if not splits:
        return [f"no split ranges (they must cover 0 to {duration_s:.3f} s)"]
    problems = [f"split range {r.split} ends ({r.end_s:.3f} s) before it starts ({r.start_s:.3f} s)"
                for r in splits if r.end_s < r.start_s - tolerance_s]
    covered = 0.0  # the end of the ranges so far, in start order
    for r in sorted(splits, key=lambda r: (r.start_s, r.end_s)):
        if r.start_s > covered + tolerance_s:
            problems.append(f"splits leave a gap from {covered:.3f} s to {r.start_s:.3f} s")
        elif r.start_s < covered - tolerance_s:
            where = "before the take's start" if covered == 0.0 else f"over the range that ends at {covered:.3f} s"
            problems.append(f"split range {r.split} starts at {r.start_s:.3f} s, {where}")
        covered = max(covered, r.end_s)
    if covered < duration_s - tolerance_s:
        problems.append(f"splits end at {covered:.3f} s, before the take ends at {duration_s:.3f} s")
    elif covered > duration_s + tolerance_s:
        problems.append(f"splits run to {covered:.3f} s, past the take's end at {duration_s:.3f} s")
    return problems


def word_problems(starts: np.ndarray, ends: np.ndarray, words: Sequence[str], duration_s: float,
                  tolerance_s: float = TAKE_TOLERANCE_S) -> list[str]:
    """What puts a take's words outside it: unequal counts, a start before 0, an end before its start or past
    the take's end (the first such word, and how many more)."""
    s, e = np.asarray(starts, np.float64).reshape(-1), np.asarray(ends, np.float64).reshape(-1)
    if not len(s) == len(e) == len(words):
        return [f"{len(s)} word starts, {len(e)} word ends and {len(words)} words"]
    problems = []
    for bad, what in ((s < -tolerance_s, "starts before 0"), (e < s - tolerance_s, "ends before it starts"),
                      (e > duration_s + tolerance_s, f"ends past the take's end at {duration_s:.3f} s")):
        if bad.any():
            i = int(np.flatnonzero(bad)[0])
            more = f" (and {int(bad.sum()) - 1} more)" if bad.sum() > 1 else ""
            problems.append(f"word {words[i]!r} ({s[i]:.3f}-{e[i]:.3f} s) {what}{more}")
    return problems
