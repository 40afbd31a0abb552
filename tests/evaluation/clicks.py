"""A synthetic click track: near-silent noise with short decaying bursts at chosen times."""
from __future__ import annotations

import numpy as np


def click_track(times: np.ndarray, seconds: float, sr: int = 16000, seed: int = 10) -> np.ndarray:
    """Mono float32 audio of `seconds` with a 10 ms burst starting at each time (s)."""
    rng = np.random.default_rng(seed)
    y = 1e-4 * rng.standard_normal(int(seconds * sr))
    burst = int(0.01 * sr)
    decay = np.exp(-np.arange(burst) / 40)
    for t in times:  # a handful of clicks
        start = round(t * sr)
        y[start:start + burst] += rng.standard_normal(burst) * decay
    return y.astype(np.float32)
