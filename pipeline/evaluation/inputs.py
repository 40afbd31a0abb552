"""What a protocol scores: one method's sequences of one speaker, and that speaker's ground truth and speech."""
from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np


def _memo(cache: dict, key: tuple, compute: Callable[[], Any]) -> Any:
    if key not in cache:
        cache[key] = compute()
    return cache[key]


@dataclass
class Sequences:
    """One method's (or the ground truth's) sequences of one speaker, in query order."""

    positions: list[np.ndarray]  # (F, 14, 3) cm, POSITION_JOINTS relative to Spine, 60 fps
    fgd_features: np.ndarray | None = None  # (W, d): the FGD autoencoder's features of all windows
    fgd_raw: np.ndarray | None = None  # (W, window * dims): the same windows as the autoencoder sees them
    # results two protocols share (the Repr variant's CCA is GENEA's), computed once
    cache: dict = field(default_factory=dict, repr=False, compare=False)

    def cached(self, key: tuple, compute: Callable[[], Any]) -> Any:
        """compute(), once per key for these sequences."""
        return _memo(self.cache, key, compute)

    @property
    def n_frames(self) -> int:
        """Frames over all sequences."""
        return int(sum(len(p) for p in self.positions))


@dataclass
class Reference:
    """A speaker's ground truth, its speech, its semantic labels and its database's joint speeds."""

    truth: Sequences
    audio: list[np.ndarray] = field(default_factory=list)  # 16 kHz mono float, one per sequence
    semantic: list[np.ndarray] = field(default_factory=list)  # (F,) BEAT semantic score of every frame
    mean_speed: np.ndarray | None = None  # (J,) cm/s: mean speed of each joint over the database split
    # what every method's score reads of the speech (onsets), computed once
    cache: dict = field(default_factory=dict, repr=False, compare=False)

    def cached(self, key: tuple, compute: Callable[[], Any]) -> Any:
        """compute(), once per key for this reference."""
        return _memo(self.cache, key, compute)
