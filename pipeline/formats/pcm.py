"""Raw int16 PCM: little-endian 16-bit sample bytes to float32, and fixed-length ranges of a decoded signal.

The lake stores each take's decoded mono samples as int16 PCM in binary values (`audio_pcm`), so reading
them back is pure format work: no container, no channels, no rate. The scale is soundfile's (PCM_SCALE), so
a 16-bit source reads back exactly as `load_audio` decoded it.
"""
from __future__ import annotations

import numpy as np
import pyarrow as pa

from pipeline.contract import PCM_SCALE


def pcm16_samples(data: bytes | memoryview | np.ndarray) -> np.ndarray:
    """float32 samples of little-endian int16 PCM bytes (a uint8 array counts as bytes)."""
    raw = np.frombuffer(data, np.uint8) if not isinstance(data, np.ndarray) else data.view(np.uint8)
    if len(raw) % 2:
        raise ValueError(f"int16 PCM needs an even number of bytes, got {len(raw)}")
    return raw.view("<i2").astype(np.float32) / np.float32(PCM_SCALE)


def binary_pcm16_samples(values: pa.Array | pa.ChunkedArray) -> np.ndarray:
    """float32 samples of the int16 PCM values of a binary column, laid end to end (nulls hold none)."""
    arr = values.combine_chunks() if isinstance(values, pa.ChunkedArray) else values
    if not len(arr):
        return np.zeros(0, np.float32)
    # the values' bytes are contiguous in the data buffer: one view for all of them, no per-value copy
    offsets = np.frombuffer(arr.buffers()[1], np.int32, len(arr) + 1, arr.offset * 4)
    if offsets[-1] == offsets[0]:  # only empty values: the data buffer may be absent
        return np.zeros(0, np.float32)
    data = np.frombuffer(arr.buffers()[2], np.uint8)[offsets[0]:offsets[-1]]
    return pcm16_samples(data)


def sample_range(samples: np.ndarray, start: int, n: int) -> np.ndarray:
    """Samples [start, start + n) of a signal, zeros past its end (always n long)."""
    if start < 0 or n < 0:
        raise ValueError(f"a sample range needs start >= 0 and n >= 0, got start {start}, n {n}")
    piece = samples[start: start + n]
    if len(piece) == n:
        return piece
    return np.concatenate([piece, np.zeros(n - len(piece), samples.dtype)])
