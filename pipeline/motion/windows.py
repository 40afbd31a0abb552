"""Fixed-length windows of a motion sequence, every `stride` frames while a whole window fits (GENEA's FGD cuts
its windows so, pipeline/evaluation/fgd.py; the FGD autoencoder trains and embeds on them)."""
from __future__ import annotations

import numpy as np


def window_starts(n_frames: int, window: int, stride: int) -> np.ndarray:
    """Start frames of the windows of one sequence: 0, stride, ... while a whole window fits."""
    if window < 1 or stride < 1:
        raise ValueError(f"window and stride must be positive, got {window} and {stride}")
    # GENEA's make_tensor uses range(0, F - n, stride), which drops a last window that ends exactly at F.
    return np.arange(0, max(n_frames - window + 1, 0), stride)


def sequence_windows(sequence: np.ndarray, window: int, stride: int) -> np.ndarray:
    """(W, window, D) windows of one (F, D) sequence (a strided view copied once)."""
    s = np.asarray(sequence)
    starts = window_starts(s.shape[0], window, stride)
    if starts.size == 0:
        return np.empty((0, window, *s.shape[1:]), dtype=s.dtype)
    view = np.lib.stride_tricks.sliding_window_view(s, window, axis=0)  # (F - window + 1, D, window)
    return np.moveaxis(view[starts], -1, 1).copy()
