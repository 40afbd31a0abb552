"""Figures: bar charts of code frequencies, 3D stick figures of poses, the alignment of takes' lengths."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")  # files only: no display on servers
    import matplotlib.pyplot as plt

    return plt


def _save(fig, path: str | Path) -> None:
    """The PNG whole or not at all: drawn into a temporary beside `path`, renamed onto it."""
    from pipeline.formats.atomic import atomic_output

    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=120)


def code_bar_chart(codes: list[int], fractions: list[float], title: str, path: str | Path) -> Path:
    """Bar chart of the most frequent codes, most frequent first."""
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(max(6, 0.45 * len(codes) + 2), 3.6))
    ax.bar(range(len(codes)), np.asarray(fractions) * 100, color="#3b6ea8")
    ax.set_xticks(range(len(codes)), [str(c) for c in codes], rotation=90 if len(codes) > 30 else 0)
    ax.set_xlabel("gesture code")
    ax.set_ylabel("share of units (%)")
    ax.set_title(title)
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)
    return Path(path)


def alignment_plot(rows: dict[str, list], path: str | Path) -> Path:
    """Audio and transcript duration against motion duration, one point per take, the cut marked; y = x is aligned."""
    plt = _pyplot()
    motion = np.asarray(rows["motion_s"], float)
    audio = np.asarray(rows["audio_s"], float)
    words = np.asarray([np.nan if w is None else w for w in rows["words_s"]], float)
    cut = np.asarray(rows["cut_s"], float)
    fig, (ax, bx) = plt.subplots(1, 2, figsize=(11, 4.2))
    top = float(np.nanmax(np.r_[motion, audio, words, 1.0]))
    ax.plot([0, top], [0, top], color="#999999", lw=1, label="same length")
    ax.scatter(motion, audio, s=18, color="#3b6ea8", label="audio")
    ax.scatter(motion, words, s=18, marker="x", color="#c0504d", label="last word")
    ax.set_xlabel("motion (s)")
    ax.set_ylabel("audio / last word (s)")
    ax.set_title("lengths per take")
    ax.legend(loc="upper left")
    order = np.argsort(audio - motion, kind="stable")  # equal differences keep the rows' order
    x = np.arange(len(order))
    bx.axhline(0, color="#999999", lw=1)
    bx.bar(x, (audio - motion)[order], color="#3b6ea8", label="audio - motion")
    bx.plot(x, (cut - motion)[order], "k_", ms=10, label="cut - motion")
    bx.set_xticks(x, [rows["take_id"][i] for i in order], rotation=90, fontsize=6)
    bx.set_ylabel("seconds")
    bx.set_title("differences and the cut (overlap rule)")
    bx.legend(loc="upper left")
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)
    return Path(path)


def stick_figure(positions: np.ndarray, parents: np.ndarray, highlight: set[int], title: str,
                 path: str | Path) -> Path:
    """A 3D stick figure (Y up) of one pose: highlighted bones drawn bold, the rest thin."""
    plt = _pyplot()
    fig = plt.figure(figsize=(4.5, 5.5))
    ax = fig.add_subplot(projection="3d")
    # BVH is Y-up; matplotlib's 3D axes are Z-up, so plot (x, z, y).
    for j, p in enumerate(parents):
        if p < 0:
            continue
        a, b = positions[p], positions[j]
        bold = j in highlight
        ax.plot([a[0], b[0]], [a[2], b[2]], [a[1], b[1]], color="#c0392b" if bold else "#7f8c8d",
                lw=2.5 if bold else 1.0)
    lo, hi = positions.min(0), positions.max(0)
    centre, half = (lo + hi) / 2, (hi - lo).max() / 2
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[2] - half, centre[2] + half)
    ax.set_zlim(centre[1] - half, centre[1] + half)
    ax.view_init(elev=10, azim=-90)
    ax.set_title(title)
    ax.set_xlabel("x (cm)")
    ax.set_zlabel("y (cm)")
    fig.tight_layout()
    _save(fig, path)
    plt.close(fig)
    return Path(path)


def stick_animation(positions: np.ndarray, parents: np.ndarray, names: list[str], path: str | Path,
                    fps: int = 60, every: int = 3, max_seconds: float = 20.0) -> Path:
    """An animated GIF of the upper body as a stick figure: every `every`-th frame of the first `max_seconds`."""
    plt = _pyplot()
    from matplotlib.animation import FuncAnimation, PillowWriter

    from pipeline.motion.upper_body import UPPER_BODY_JOINTS

    keep = [names.index(j) for j in UPPER_BODY_JOINTS if j in names]
    bones = [(int(parents[j]), j) for j in keep if parents[j] in keep]
    frames = positions[: int(max_seconds * fps): every]
    lo, hi = frames[:, keep].min((0, 1)), frames[:, keep].max((0, 1))
    centre, half = (lo + hi) / 2, max((hi - lo).max() / 2, 1.0)
    fig = plt.figure(figsize=(3.5, 4))
    ax = fig.add_subplot(projection="3d")
    lines = [ax.plot([], [], [], color="#c0392b", lw=2)[0] for _ in bones]
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[2] - half, centre[2] + half)
    ax.set_zlim(centre[1] - half, centre[1] + half)
    ax.view_init(elev=10, azim=-90)
    ax.set_axis_off()

    def draw(i: int):
        p = frames[i]
        for line, (a, b) in zip(lines, bones):
            line.set_data_3d([p[a, 0], p[b, 0]], [p[a, 2], p[b, 2]], [p[a, 1], p[b, 1]])
        return lines

    FuncAnimation(fig, draw, frames=len(frames), blit=False).save(str(path), writer=PillowWriter(fps=fps // every))
    plt.close(fig)
    return Path(path)
