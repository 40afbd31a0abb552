"""What every protocol shares: checked position arrays, frame differences, and mean ± std over sequences."""
from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, fields
from typing import Any, ClassVar

import numpy as np


@dataclass(frozen=True)
class MeanStd:
    """A mean and population standard deviation over sequences."""

    mean: float
    std: float


NAN_MEAN_STD = MeanStd(float("nan"), float("nan"))


def check_positions(positions: np.ndarray, min_frames: int = 2, what: str = "positions") -> np.ndarray:
    """(F, J, 3) float64, with at least `min_frames` frames; anything else is a ValueError naming the shape."""
    p = np.asarray(positions, dtype=np.float64)
    if p.ndim != 3 or p.shape[-1] != 3:
        raise ValueError(f"{what} must have shape (F, J, 3), got {p.shape}")
    if p.shape[0] < min_frames:
        raise ValueError(f"{what} need at least {min_frames} frames, got {p.shape[0]}")
    return p


def difference_norms(positions: np.ndarray, order: int, fps: float) -> np.ndarray:
    """(F - order, J): |order-th frame difference| of each joint, times fps^order (units per second^order)."""
    p = check_positions(positions, min_frames=order + 1)
    return np.linalg.norm(np.diff(p, n=order, axis=0), axis=-1) * float(fps) ** order


def over_sequences(values: Sequence[float]) -> MeanStd:
    """Mean and population std (numpy's ddof=0, as GENEA prints) of per-sequence values; NaN values skipped."""
    v = np.asarray(values, dtype=np.float64).ravel()
    v = v[~np.isnan(v)]
    if v.size == 0:
        return NAN_MEAN_STD
    return MeanStd(float(v.mean()), float(v.std()))


def frames_by_dims(data: np.ndarray) -> np.ndarray:
    """(F, D) or (F, J, 3) data as (F, D) float64."""
    x = np.asarray(data, dtype=np.float64)
    if x.ndim < 2:
        raise ValueError(f"expected (F, D) or (F, J, 3) data, got shape {x.shape}")
    return x.reshape(x.shape[0], -1)


def common_length_pairs(gen_list: Sequence[np.ndarray],
                        gt_list: Sequence[np.ndarray]) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """Generated and ground-truth sequences pairwise as (F, D), each pair cut to its shorter length (GENEA's
    `shorten`)."""
    if len(gen_list) != len(gt_list):
        raise ValueError(f"{len(gen_list)} generated vs {len(gt_list)} ground-truth sequences")
    if len(gen_list) == 0:
        raise ValueError("no sequences")
    for gen, gt in zip(gen_list, gt_list):
        gen, gt = frames_by_dims(gen), frames_by_dims(gt)
        length = min(gen.shape[0], gt.shape[0])
        yield gen[:length], gt[:length]


def clips(sequences: Sequence[np.ndarray], clip_frames: int) -> list[np.ndarray]:
    """Every sequence split into consecutive clip_frames-frame clips (the remainder dropped), in order."""
    if clip_frames < 1:
        raise ValueError(f"clip length must be positive, got {clip_frames}")
    out = []
    for s in sequences:  # a handful of sequences; each is reshaped, not looped over
        p = check_positions(s, min_frames=1)
        n = p.shape[0] // clip_frames
        out.extend(p[: n * clip_frames].reshape(n, clip_frames, *p.shape[1:]))
    return out


def mean_pair_distance(vectors: np.ndarray) -> float:
    """Mean Euclidean distance over all pairs i < j of the rows of (N, D), N >= 2."""
    from scipy.spatial.distance import pdist

    v = np.asarray(vectors, dtype=np.float64)
    if v.ndim != 2 or v.shape[0] < 2:
        raise ValueError(f"need at least 2 vectors for a pair distance, got shape {v.shape}")
    return float(pdist(v).mean())


class ProtocolBase:
    """Mixin for a protocol's frozen dataclass: its name, its reference code, its table's columns, its JSON."""

    name: ClassVar[str]
    source: ClassVar[str]  # the public code whose definitions it follows
    columns: ClassVar[tuple[tuple[str, str, int], ...]]  # (metric key, header, decimals) in table order
    # it reads Reference.mean_speed (each joint's mean speed over the database split), which costs a pass over
    # the training poses: computed only when a chosen protocol says so
    needs_mean_speed: ClassVar[bool] = False

    def params(self) -> dict[str, Any]:
        """Every parameter, JSON-ready (tuples as lists), with the protocol's name and source, and the values
        derived from them (`derived`)."""
        out: dict[str, Any] = {"protocol": self.name, "source": self.source}
        for f in fields(self):  # type: ignore[arg-type]
            value = getattr(self, f.name)
            out[f.name] = list(value) if isinstance(value, tuple) else value
        for k, value in self.derived().items():
            out[k] = list(value) if isinstance(value, tuple) else value
        return out

    def derived(self) -> dict[str, Any]:
        """Values the metrics use that follow from the parameters (a window in this fps's frames, a joint set)."""
        return {}

    def for_positions(self, available: tuple[str, ...]) -> Any:
        """This protocol on positions holding `available` joints: the joints it names that a dataset lacks
        (SMPL-X has no Spine3 or Neck1, Talking With Hands no Neck1) are left out, and the rest found in them."""
        from dataclasses import replace

        changes: dict[str, Any] = {"available": tuple(available)}
        for f in fields(self):  # type: ignore[arg-type]
            if f.name in ("joints", "hist_joints"):
                changes[f.name] = tuple(j for j in getattr(self, f.name) if j in available)
        return replace(self, **changes)  # type: ignore[type-var]

    def describe(self) -> str:
        """One line naming the protocol, its source and every parameter."""
        body = ", ".join(f"{k} {v}" for k, v in self.params().items() if k not in ("protocol", "source"))
        return f"protocol {self.name} ({self.source}): {body}"
