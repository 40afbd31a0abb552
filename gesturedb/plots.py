"""Figures for code statistics: bar charts of code frequencies and 3D stick figures of poses."""
from __future__ import annotations

from pathlib import Path

import numpy as np


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")  # files only: no display on servers
    import matplotlib.pyplot as plt

    return plt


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
    fig.savefig(path, dpi=120)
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
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return Path(path)
