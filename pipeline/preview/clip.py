"""A preview of a BVH motion (optionally beside a second one): fixed cameras, frames in chunks, one MP4.

The frame count and rate are the motion's: a compared clip is resampled to that rate, cut to the motion's
length, and holds its last pose when it is shorter. Side by side, both panels share one scale (the smaller
of their fitted scales) so the two figures have the same size on screen; each keeps its own centre.

Each camera is fitted to the joints that move, not to the whole body. On a skeleton with a known spine joint
(BEAT's `Spine`, SMPL-X's `spine1`, GENEA's `b_spine0`: the joint maps' Spine, a `prefix:` namespace ignored)
that is the joint and everything it carries: the upper body. On any other skeleton it is the joints whose paths
span at least a tenth of the widest path, the joints that carry them, and all that their lowest common carrier
holds. Static legs then fall below the panel and the arms fill it; every joint is still drawn, cut at the
panel's edge. With captions, each panel has a band of text at the top (pipeline/preview/caption.py) and the
figure is fitted to the rows below it.
"""
from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, replace
from functools import cached_property
from pathlib import Path

import numpy as np

from pipeline.motion.joint_maps import JOINT_MAPS
from pipeline.motion.kinematics import end_site_positions, forward_kinematics
from pipeline.motion.resample import resample_motion
from pipeline.preview.caption import Caption, PanelCaption, band_height, draw_captions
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
MOVING_FRACTION = 0.1  # without a known spine: a joint moves when its path spans this much of the widest path
BONE_EPS = 1e-6  # world units (cm): a bone shorter than this has no length
DOT_EPS = 1e-3  # world units: a figure whose joints never spread wider than this is a dot
# the joint of each joint map that stands for BEAT's Spine: the root of the upper body
SPINE_JOINTS = tuple(dict.fromkeys(m.source_joints[m.joints.index("Spine")] for m in JOINT_MAPS.values()
                                   if "Spine" in m.joints))


class FigureError(ValueError):
    """A clip whose figure would be one dot: no bone lengths, or every joint at one point."""


@dataclass(frozen=True)
class ClipExtent:
    """Where a clip's points (joints, then End Sites) go over all its frames."""

    lo: np.ndarray  # (P, 3) each point's lowest x, y, z
    hi: np.ndarray  # (P, 3) highest
    max_spread: float  # the widest any frame's figure gets, along x or y

    @property
    def path_span(self) -> np.ndarray:
        """(P,) how far each point's path reaches along x or y."""
        return (self.hi - self.lo)[:, :2].max(axis=1)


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
    names: tuple[str, ...] = ()  # joint names (they find the upper body); none: framed to the joints that move

    @classmethod
    def from_skeleton(cls, skeleton, motion: np.ndarray, fps: float) -> StickClip:
        """A clip of `motion` on anything with a BVH hierarchy's fields (Bvh, Skeleton, BeatSkeleton)."""
        return cls(np.asarray(skeleton.parents, np.int64), np.asarray(skeleton.offsets, np.float64),
                   tuple(tuple(c) for c in skeleton.channels), np.asarray(skeleton.end_site_parents, np.int64),
                   np.asarray(skeleton.end_site_offsets, np.float64), np.asarray(motion, np.float32), float(fps),
                   tuple(str(n) for n in getattr(skeleton, "names", ())))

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
        return replace(self, motion=motion, fps=float(fps))

    def positions(self, frames: np.ndarray) -> np.ndarray:
        """World positions (len(frames), J + E, 3) of the given frame indices, End Sites last."""
        pos, rot = forward_kinematics(self.parents, self.offsets, list(self.channels), self.motion[frames],
                                      return_rotations=True)
        ends = end_site_positions(self.end_site_parents, self.end_site_offsets, pos, rot)
        return np.concatenate([pos, ends], axis=1)

    @cached_property
    def extent(self) -> ClipExtent:
        """Each point's box over the whole clip and the widest frame, measured in chunks of frames."""
        n_points = len(self.parents) + len(self.end_site_parents)
        lo, hi, spread = np.full((n_points, 3), np.inf), np.full((n_points, 3), -np.inf), 0.0
        for start in range(0, self.n_frames, BOUNDS_CHUNK_FRAMES):
            p = self.positions(np.arange(start, min(start + BOUNDS_CHUNK_FRAMES, self.n_frames)))
            lo, hi = np.minimum(lo, p.min(axis=0)), np.maximum(hi, p.max(axis=0))
            spread = max(spread, float((p.max(axis=1) - p.min(axis=1))[:, :2].max(initial=0.0)))
        return ClipExtent(lo, hi, spread)

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) world corners of every joint over the whole clip."""
        return self.extent.lo.min(axis=0), self.extent.hi.max(axis=0)

    def framing(self) -> np.ndarray:
        """(J + E,) bool: the points the camera is fitted to (module docstring): the upper body, else the joints
        that move and the joints that carry them (moving_framing), else (nothing moves) all of them."""
        parents = self.stick_parents
        root = upper_body_root(self.names)
        if root is not None:
            return descendants(parents, root)
        span = self.extent.path_span
        if not span.size or span.max() <= DOT_EPS:
            return np.ones(len(parents), bool)
        return moving_framing(parents, span >= MOVING_FRACTION * span.max())

    def framing_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """(lo, hi) world corners of the framing points over the whole clip (of every point, when those span
        no more than a point)."""
        keep = self.framing()
        lo, hi = self.extent.lo[keep].min(axis=0), self.extent.hi[keep].max(axis=0)
        return (lo, hi) if (hi - lo)[:2].max() > DOT_EPS else self.bounds()

    def check_drawable(self) -> None:
        """Raise FigureError when the figure would be one dot: no bone has a length, or no frame spreads."""
        lengths = np.concatenate([np.linalg.norm(self.offsets[self.parents >= 0], axis=1),
                                  np.linalg.norm(self.end_site_offsets, axis=1)])
        if not lengths.size or lengths.max() <= BONE_EPS:
            raise FigureError("its skeleton has no bone lengths (every OFFSET is 0), so its figure would be one dot")
        if self.extent.max_spread <= DOT_EPS:
            raise FigureError("every joint stays at one point in every frame, so its figure would be one dot")


def upper_body_root(names: Sequence[str]) -> int | None:
    """Index of the joint map's Spine joint among `names` (a `prefix:` namespace ignored), or None."""
    bare = [str(n).rsplit(":", 1)[-1] for n in names]
    for spine in SPINE_JOINTS:
        if spine in bare:
            return bare.index(spine)
    return None


def ancestor_matrix(parents: np.ndarray) -> np.ndarray:
    """(P, P) bool: [i, j] when point j is i itself or above it in the tree `parents` (-1: no parent)."""
    parents = np.asarray(parents, np.int64)
    above = np.eye(len(parents), dtype=bool)
    step = parents.copy()  # each point's ancestor one level further up each pass, -1 past the root
    for _ in range(len(parents)):  # one pass per tree level, each vectorised over the points
        has = np.flatnonzero(step >= 0)
        if not has.size:
            break
        above[has, step[has]] = True
        step[has] = parents[step[has]]
    return above


def descendants(parents: np.ndarray, root: int) -> np.ndarray:
    """(P,) bool: `root` and every point below it in the tree `parents`."""
    return ancestor_matrix(parents)[:, int(root)]


def moving_framing(parents: np.ndarray, moving: np.ndarray) -> np.ndarray:
    """(P,) bool: the `moving` points, every point that carries them, and everything below the lowest point that
    carries them all (two moving arms: the chest and what it holds, the head too)."""
    above = ancestor_matrix(parents)
    chains = above[np.asarray(moving, bool)]  # (M, P): each moving point and its ancestors
    common = np.flatnonzero(chains.all(axis=0))
    keep = chains.any(axis=0)
    if common.size:
        lowest = common[np.argmax(above[common].sum(axis=1))]  # the deepest common ancestor
        keep |= above[:, lowest]
    return keep


@dataclass(frozen=True)
class PreviewLayout:
    """The clips of a preview, their figures (cameras, colours) and the frame size."""

    clips: tuple[StickClip, ...]
    figures: tuple[Figure, ...]
    height: int
    width: int
    radius: int
    captions: tuple[PanelCaption, ...] = ()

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


def layout(clip: StickClip, compare: StickClip | None = None, size: int = 480,
           captions: Sequence[Caption] | None = None) -> PreviewLayout:
    """Square panels `size` pixels (rounded up to even): the motion alone, or it (left) and `compare` (right);
    with `captions` (one per panel), each panel's top band holds its caption and the figure is drawn below."""
    if clip.n_frames == 0 or (compare is not None and compare.n_frames == 0):
        raise ValueError("a preview needs at least one frame of motion in each clip")
    size = even(size)
    clips = (clip,) if compare is None else (clip, compare.resampled(clip.fps))
    if captions is not None and len(captions) != len(clips):
        raise ValueError(f"{len(clips)} panel(s) need as many captions, not {len(captions)}")
    band = band_height(size) if captions is not None else 0
    cameras = [fit_camera(*c.framing_bounds(), size, size - band) for c in clips]
    scale = min(cam.scale for cam in cameras)
    colours = (MOTION_COLOUR, COMPARE_COLOUR)
    figures = tuple(Figure(c.stick_parents, cam.rescaled(scale).shifted(i * size, band), colours[i])
                    for i, (c, cam) in enumerate(zip(clips, cameras)))
    seconds = clip.duration_s
    panels = tuple(PanelCaption.make(cap, i * size, size, size, seconds) for i, cap in enumerate(captions or ()))
    return PreviewLayout(clips, figures, size, size * len(clips), line_radius(size), panels)


def frame_chunks(lay: PreviewLayout) -> Iterator[np.ndarray]:
    """The preview's frames, (n, H, W, 3) uint8 chunks of lay.chunk_frames."""
    for start in range(0, lay.n_frames, lay.chunk_frames):
        idx = np.arange(start, min(start + lay.chunk_frames, lay.n_frames))
        # a shorter compared clip holds its last pose
        positions = [c.positions(np.minimum(idx, c.n_frames - 1)) for c in lay.clips]
        frames = render_frames(lay.figures, positions, lay.height, lay.width, lay.radius)
        yield draw_captions(frames, lay.captions, idx / lay.fps)


def write_preview(path: str | Path, clip: StickClip, audio: np.ndarray | None = None,
                  sample_rate: int = AUDIO_RATE, compare: StickClip | None = None, size: int = 480,
                  captions: Sequence[Caption] | None = None) -> VideoInfo:
    """Write the stick-figure MP4 of `clip` (beside `compare`) at the clip's frame rate, with `audio` muxed in
    and, with `captions` (one per panel), each frame's caption: what is drawn and the frame's time."""
    lay = layout(clip, compare, size, captions)
    return write_mp4(path, frame_chunks(lay), lay.n_frames, lay.width, lay.height, lay.fps, audio, sample_rate)
