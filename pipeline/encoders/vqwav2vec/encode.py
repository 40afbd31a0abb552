"""vq-wav2vec inference: unit indices of 16 kHz audio, window by window."""
from __future__ import annotations

import numpy as np
import torch

from pipeline.encoders.audio_windows import split_windows
from pipeline.encoders.vqwav2vec.model import VqWav2Vec

_BATCH_WINDOWS = 8  # 4 s windows per forward pass: ~250 MB of activations at the first conv


def encode_units_vqwav2vec(model: VqWav2Vec, audio: np.ndarray,
                           batch_windows: int = _BATCH_WINDOWS) -> np.ndarray:
    """Encode 16 kHz mono audio to (W, T, groups) int16 codes per 4 s window; (W, 398, 2) for official models."""
    windows = torch.from_numpy(split_windows(audio))
    model.eval()
    with torch.inference_mode():
        parts = [model(windows[i: i + batch_windows]) for i in range(0, windows.shape[0], batch_windows)]
    return torch.cat(parts).numpy().astype(np.int16)
