"""Stick figures drawn with numpy: joint positions (F, J, 3) -> RGB frames (F, H, W, 3) uint8, all frames at once.

Every bone of every frame is sampled at about one point per pixel of its projected length, the points are
rounded to pixels, thickened by a small disk of offsets and set with one fancy-indexed assignment: no Python
loop over frames or bones.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

Colour = tuple[int, int, int]
BACKGROUND: Colour = (255, 255, 255)
MOTION_COLOUR: Colour = (28, 70, 140)  # dark blue: the motion (left panel)
COMPARE_COLOUR: Colour = (175, 35, 35)  # dark red: the clip it is compared with (right panel)
MARGIN = 0.05  # fraction of the panel left free on each side of the clip's bounding box


@dataclass(frozen=True)
class Camera:
    """A fixed orthographic front view of one panel: world x to the right, world y up (BVH is Y-up).

    World (x, y) lands on pixel col = col0 + (width - 1) / 2 + (x - centre_x) * scale and
    row = row0 + (height - 1) / 2 - (y - centre_y) * scale (pixel centres at integers); z is dropped.
    The figure is drawn only inside the camera's width x height pixels from (row0, col0).
    """

    scale: float  # pixels per world unit (cm for BEAT)
    centre: tuple[float, float]  # world (x, y) drawn at the panel's centre
    width: int
    height: int
    col0: int = 0  # the panel's first column in the frame (side by side: the right panel starts at `width`)
    row0: int = 0  # the first row the figure is drawn in (below a caption band)

    def project(self, positions: np.ndarray) -> np.ndarray:
        """(..., 3) world positions -> (..., 2) pixel (row, col) as floats."""
        p = np.asarray(positions, dtype=np.float64)
        col = self.col0 + (self.width - 1) / 2 + (p[..., 0] - self.centre[0]) * self.scale
        row = self.row0 + (self.height - 1) / 2 - (p[..., 1] - self.centre[1]) * self.scale
        return np.stack([row, col], axis=-1)

    def shifted(self, col0: int, row0: int | None = None) -> Camera:
        """The same view drawn in a panel starting at column `col0` (and row `row0`, when given)."""
        return replace(self, col0=int(col0), row0=self.row0 if row0 is None else int(row0))

    def rescaled(self, scale: float) -> Camera:
        """The same centre at another scale (side by side panels share the smaller one)."""
        return replace(self, scale=float(scale))


def fit_camera(lo: np.ndarray, hi: np.ndarray, width: int, height: int, margin: float = MARGIN) -> Camera:
    """The front view that centres the world box lo..hi (x, y used) in the panel, filling (1 - 2 margin) of it
    along the side that limits: scale = min((width - 1) (1 - 2 margin) / x span, (height - 1) (1 - 2 margin) / y span)."""
    lo, hi = np.asarray(lo, dtype=np.float64)[:2], np.asarray(hi, dtype=np.float64)[:2]
    if not (np.isfinite(lo).all() and np.isfinite(hi).all()):
        raise ValueError("cannot fit a camera to non-finite joint positions")
    span = np.maximum(hi - lo, 1e-6)  # a still point or a straight vertical line still gets a finite scale
    usable = np.array([width - 1, height - 1], dtype=np.float64) * (1 - 2 * margin)
    centre = (lo + hi) / 2
    return Camera(float(np.min(usable / span)), (float(centre[0]), float(centre[1])), int(width), int(height))


def bones(parents: np.ndarray) -> np.ndarray:
    """(B, 2) (parent, child) index pairs, one per joint that has a parent."""
    parents = np.asarray(parents, dtype=np.int64).reshape(-1)
    child = np.flatnonzero(parents >= 0)
    return np.stack([parents[child], child], axis=1)


def disk_offsets(radius: int) -> np.ndarray:
    """(K, 2) integer (row, col) offsets of a filled disk (row² + col² <= radius²): radius 1 is a plus sign of 5,
    which along a line of 1-pixel steps draws it 3 px wide (2 px across a diagonal) with 5/9 of a square's writes."""
    r = int(radius)
    d = np.arange(-r, r + 1)
    rr, cc = np.meshgrid(d, d, indexing="ij")
    keep = rr ** 2 + cc ** 2 <= r * r
    return np.stack([rr[keep], cc[keep]], axis=1)


def line_radius(size: int) -> int:
    """Half the line width in pixels for a panel `size` pixels tall (480 -> 1, i.e. 3 px lines)."""
    return max(1, int(size) // 300)


def blank_frames(n_frames: int, height: int, width: int, background: Colour = BACKGROUND) -> np.ndarray:
    """(n, H, W, 3) uint8 frames filled with the background colour."""
    # one frame filled, then copied whole: broadcasting the 3 values over every pixel is ~25x slower
    one = np.empty((int(height), int(width), 3), dtype=np.uint8)
    one[...] = np.asarray(background, dtype=np.uint8)
    frames = np.empty((int(n_frames), *one.shape), dtype=np.uint8)
    frames[...] = one
    return frames


def _bone_samples(lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bone index and parameter t in [0, 1] of every sample: ceil(length) + 1 samples per bone, so steps are
    at most one pixel and a rounded line has no gaps."""
    n = np.ceil(np.nan_to_num(lengths)).astype(np.int64) + 1
    bone = np.repeat(np.arange(len(n)), n)
    first = np.cumsum(n) - n
    k = np.arange(int(n.sum())) - first[bone]
    return bone, k / np.maximum(n[bone] - 1, 1)


def clip_segments(start: np.ndarray, delta: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Segments start + t delta (t in [0, 1]), (..., 2) each, cut to the box lo..hi (Liang-Barsky, vectorised).

    A segment wholly outside comes back as a point just outside the box (at lo - 1), so it draws nothing.
    """
    t0, t1 = np.zeros(start.shape[:-1]), np.ones(start.shape[:-1])
    outside = np.zeros(start.shape[:-1], dtype=bool)
    with np.errstate(divide="ignore", invalid="ignore"):
        for p, q in ((-delta, start - lo), (delta, hi - start)):  # the low and the high edge of both axes
            ratio = q / p
            outside |= ((p == 0) & (q < 0)).any(axis=-1)
            t0 = np.maximum(t0, np.where(p < 0, ratio, 0.0).max(axis=-1))
            t1 = np.minimum(t1, np.where(p > 0, ratio, 1.0).min(axis=-1))
    outside |= t0 > t1
    new_start = np.where(outside[..., None], lo - 1, start + t0[..., None] * delta)
    new_delta = np.where(outside[..., None], 0.0, (t1 - t0)[..., None] * delta)
    return new_start, new_delta


def draw_sticks(frames: np.ndarray, positions: np.ndarray, parents: np.ndarray, camera: Camera,
                colour: Colour = MOTION_COLOUR, radius: int = 1) -> None:
    """Draw the bones of positions (F, J, 3) onto frames (F, H, W, 3) uint8 in place, inside the camera's panel."""
    if frames.ndim != 4 or frames.shape[-1] != 3 or frames.dtype != np.uint8 or not frames.flags.c_contiguous:
        raise ValueError(f"frames must be a C-contiguous (F, H, W, 3) uint8 array, got {frames.dtype} {frames.shape}")
    positions = np.asarray(positions, dtype=np.float64)
    n_frames, height, width = frames.shape[:3]
    if positions.ndim != 3 or positions.shape[0] != n_frames or positions.shape[2] != 3:
        raise ValueError(f"positions must be ({n_frames}, J, 3) for {n_frames} frames, got {positions.shape}")
    pairs = bones(parents)
    if n_frames == 0 or len(pairs) == 0:
        return
    px = camera.project(positions)  # (F, J, 2)
    # the area where a point's whole disk fits in the panel; bones are clipped to it before they are sampled
    r = int(radius)
    box_lo = np.array([camera.row0 + r, camera.col0 + r], dtype=np.float64)
    box_hi = np.array([min(camera.row0 + camera.height, height) - 1 - r,
                       min(camera.col0 + camera.width, width) - 1 - r], dtype=np.float64)
    a, d = clip_segments(px[:, pairs[:, 0]], px[:, pairs[:, 1]] - px[:, pairs[:, 0]], box_lo, box_hi)
    # One sample count per bone for all frames: its longest (clipped) projection in this chunk.
    bone, t = _bone_samples(np.linalg.norm(d, axis=-1).max(axis=0))
    index = np.int32 if frames.size < 2 ** 31 else np.int64  # half the memory traffic for usual chunks
    points = np.rint(a[:, bone] + d[:, bone] * t[None, :, None]).astype(index)  # (F, N, 2)
    rows, cols = points[..., 0], points[..., 1]
    inside = (rows >= box_lo[0]) & (rows <= box_hi[0]) & (cols >= box_lo[1]) & (cols <= box_hi[1])
    frame = np.broadcast_to(np.arange(n_frames, dtype=index)[:, None], rows.shape)
    centre = ((frame[inside] * height + rows[inside]) * width + cols[inside]) * 3
    offsets = disk_offsets(radius).astype(index)
    flat = (centre[:, None] + (offsets[:, 0] * width + offsets[:, 1]) * 3).ravel()
    values = frames.reshape(-1)
    for channel, value in enumerate(colour):  # three 1-D assignments are ~3x faster than one of RGB rows
        values[flat + channel] = value


@dataclass(frozen=True)
class Figure:
    """How one figure of a preview is drawn: its bones, its panel's camera and its colour."""

    parents: np.ndarray
    camera: Camera
    colour: Colour = MOTION_COLOUR


def render_frames(figures: Sequence[Figure], positions: Sequence[np.ndarray], height: int, width: int,
                  radius: int = 1, background: Colour = BACKGROUND) -> np.ndarray:
    """Frames (F, H, W, 3) uint8 with each figure's positions (F, J_i, 3) drawn in its panel."""
    if len(figures) != len(positions) or not figures:
        raise ValueError("render_frames needs one positions array per figure, and at least one figure")
    frames = blank_frames(len(positions[0]), height, width, background)
    for fig, pos in zip(figures, positions):  # one or two figures, each drawn for all frames at once
        draw_sticks(frames, pos, fig.parents, fig.camera, fig.colour, radius)
    return frames


def stick_figure_frames(positions: np.ndarray, parents: np.ndarray, size: int = 480,
                        colour: Colour = MOTION_COLOUR) -> np.ndarray:
    """One square panel `size` pixels (rounded up to even) per frame, its camera fitted to the whole clip."""
    positions = np.asarray(positions, dtype=np.float64)
    size = even(size)
    camera = fit_camera(positions.min(axis=(0, 1)), positions.max(axis=(0, 1)), size, size)
    return render_frames([Figure(np.asarray(parents), camera, colour)], [positions], size, size, line_radius(size))


def even(n: int) -> int:
    """`n` rounded up to an even number (H.264 in yuv420p needs even frame sizes)."""
    return int(n) + int(n) % 2
