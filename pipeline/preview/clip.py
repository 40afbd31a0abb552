"""A preview of a BVH motion (optionally beside a second one): fixed cameras, frames in chunks, one MP4.

The frame count and rate are the motion's: a compared clip is resampled to that rate, cut to the motion's
length, and holds its last pose when it is shorter. Side by side, both panels share one scale (the smaller
of their fitted scales) so the two figures have the same size on screen; each keeps its own centre.
"""
from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.motion.kinematics import end_site_positions, forward_kinematics
from pipeline.motion.resample import resample_motion
from pipeline.preview.stick_figure import (
    COMPARE_COLOUR,
    MOTION_COLOUR,
    Figure,
    even,
    fit_camera,
    line_radius,
    render_frames,
)
from pipeline.preview.video import AUDIO_RATE, VideoInfo, write_mp4

CHUNK_BYTES = 48 * 2 ** 20  # RGB frames rendered (and held) at once: a few hundred frames at 480 px
BOUNDS_CHUNK_FRAMES = 4096  # frames per forward-kinematics pass when measuring a clip's extent


@dataclass(frozen=True)
class StickClip:
    """A BVH skeleton and its motion at one frame rate: what a preview draws."""

    parents: np.ndarray  # (J,)
    offsets: np.ndarray  # (J, 3)
    channels: tuple[tuple[str, ...], ...]
    end_site_parents: np.ndarray  # (E,)
    end_site_offsets: np.ndarray  # (E, 3)
    motion: np.ndarray  # (F, C) BVH channel values
    fps: float

    @classmethod
    def from_skeleton(cls, skeleton, motion: np.ndarray, fps: float) -> StickClip:
        """A clip of `motion` on anything with a BVH hierarchy's fields (Bvh, Skeleton, BeatSkeleton)."""
        return cls(np.asarray(skeleton.parents, np.int64), np.asarray(skeleton.offsets, np.float64),
                   tuple(tuple(c) for c in skeleton.channels), np.asarray(skeleton.end_site_parents, np.int64),
                   np.asarray(skeleton.end_site_offsets, np.float64), np.asarray(motion, np.float32), float(fps))

    @classmethod
    def from_bvh(cls, bvh) -> StickClip:
        """The whole parsed BVH at its (rounded) frame rate."""
        return cls.from_skeleton(bvh, bvh.motion, bvh.fps)

    @property
    def n_frames(self) -> int:
        """Frames of motion."""
        return int(self.motion.shape[0])

    @property
    def duration_s(self) -> float:
        """n_frames / fps."""
        return self.n_frames / self.fps

    @property
    def stick_parents(self) -> np.ndarray:
        """Parent of each joint, then of each End Site: the bones `positions` are drawn with."""
        return np.concatenate([self.parents, self.end_site_parents]).astype(np.int64)

    def resampled(self, fps: float) -> StickClip:
        """The same clip at `fps` (itself when the rate is already that)."""
        if float(fps) == self.fps:
            return self
        motion = resample_motion(self.motion, list(self.channels), self.fps, fps)
        return StickClip(self.parents, self.offsets, self.channels, self.end_site_parents, self.end_site_offsets,
                         motion, float(fps))

    def positions(self, frames: np.ndarray) -> np.ndarray:
        """World positions (len(frames), J + E, 3) of the given frame indices, End Sites last."""
        pos, rot = forward_kinematics(self.parents, self.offsets, list(self.channels), self.motion[frames],
                                      return_rotations=True)
        ends = end_site_positions(self.end_site_parents, self.end_site_offsets, pos, rot)
        return np.concatenate([pos, ends], axis=1)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) world corners of every joint over the whole clip, measured in chunks of frames."""
        lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
        for start in range(0, self.n_frames, BOUNDS_CHUNK_FRAMES):
            p = self.positions(np.arange(start, min(start + BOUNDS_CHUNK_FRAMES, self.n_frames)))
            lo, hi = np.minimum(lo, p.min(axis=(0, 1))), np.maximum(hi, p.max(axis=(0, 1)))
        return lo, hi


@dataclass(frozen=True)
class PreviewLayout:
    """The clips of a preview, their figures (cameras, colours) and the frame size."""

    clips: tuple[StickClip, ...]
    figures: tuple[Figure, ...]
    height: int
    width: int
    radius: int

    @property
    def n_frames(self) -> int:
        """The motion's frame count: the preview's length."""
        return self.clips[0].n_frames

    @property
    def fps(self) -> float:
        """The motion's frame rate."""
        return self.clips[0].fps

    @property
    def chunk_frames(self) -> int:
        """Frames rendered at once, so a chunk of RGB frames stays near CHUNK_BYTES."""
        return max(1, CHUNK_BYTES // (self.height * self.width * 3))


def layout(clip: StickClip, compare: StickClip | None = None, size: int = 480) -> PreviewLayout:
    """Square panels `size` pixels (rounded up to even): the motion alone, or it (left) and `compare` (right)."""
    if clip.n_frames == 0 or (compare is not None and compare.n_frames == 0):
        raise ValueError("a preview needs at least one frame of motion in each clip")
    size = even(size)
    clips = (clip,) if compare is None else (clip, compare.resampled(clip.fps))
    cameras = [fit_camera(*c.bounds(), size, size) for c in clips]
    scale = min(cam.scale for cam in cameras)
    colours = (MOTION_COLOUR, COMPARE_COLOUR)
    figures = tuple(Figure(c.stick_parents, cam.rescaled(scale).shifted(i * size), colours[i])
                    for i, (c, cam) in enumerate(zip(clips, cameras)))
    return PreviewLayout(clips, figures, size, size * len(clips), line_radius(size))


def frame_chunks(lay: PreviewLayout) -> Iterator[np.ndarray]:
    """The preview's frames, (n, H, W, 3) uint8 chunks of lay.chunk_frames."""
    for start in range(0, lay.n_frames, lay.chunk_frames):
        idx = np.arange(start, min(start + lay.chunk_frames, lay.n_frames))
        # a shorter compared clip holds its last pose
        positions = [c.positions(np.minimum(idx, c.n_frames - 1)) for c in lay.clips]
        yield render_frames(lay.figures, positions, lay.height, lay.width, lay.radius)


def write_preview(path: str | Path, clip: StickClip, audio: np.ndarray | None = None,
                  sample_rate: int = AUDIO_RATE, compare: StickClip | None = None, size: int = 480) -> VideoInfo:
    """Write the stick-figure MP4 of `clip` (beside `compare`) at the clip's frame rate, with `audio` muxed in."""
    lay = layout(clip, compare, size)
    return write_mp4(path, frame_chunks(lay), lay.n_frames, lay.width, lay.height, lay.fps, audio, sample_rate)
