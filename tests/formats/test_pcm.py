"""pipeline/formats/pcm.py: int16 PCM bytes to float32 samples, binary columns of them, and sample ranges."""
from __future__ import annotations

import numpy as np
import pyarrow as pa
import pytest

from pipeline.formats.pcm import binary_pcm16_samples, pcm16_samples, sample_range


def test_pcm16_bytes_are_little_endian_over_32768():
    # 0x7fff, 0x8000, 0x0001, 0xffff, 0x4000 little-endian
    data = bytes([0xFF, 0x7F, 0x00, 0x80, 0x01, 0x00, 0xFF, 0xFF, 0x00, 0x40])
    got = pcm16_samples(data)
    assert got.dtype == np.float32
    assert got.tolist() == [32767 / 32768, -1.0, 1 / 32768, -1 / 32768, 0.5]
    assert pcm16_samples(np.frombuffer(data, np.uint8)).tolist() == got.tolist()
    with pytest.raises(ValueError, match="even number of bytes"):
        pcm16_samples(data[:3])


def test_binary_values_are_laid_end_to_end():
    column = pa.chunked_array([pa.array([bytes([0x00, 0x40]), b""], pa.binary()),
                               pa.array([bytes([0x00, 0xC0, 0x00, 0x20])], pa.binary())])
    assert binary_pcm16_samples(column).tolist() == [0.5, -0.5, 0.25]
    assert binary_pcm16_samples(column.combine_chunks().slice(2, 1)).tolist() == [-0.5, 0.25]
    assert binary_pcm16_samples(pa.array([b""], pa.binary())).shape == (0,)
    assert binary_pcm16_samples(pa.array([], pa.binary())).dtype == np.float32


def test_sample_range_pads_with_zeros_past_the_end():
    signal = np.array([0.1, 0.2, 0.3], np.float32)
    assert sample_range(signal, 1, 2).tolist() == signal[1:3].tolist()
    assert sample_range(signal, 2, 3).tolist() == [signal[2], 0.0, 0.0]
    assert sample_range(signal, 5, 2).tolist() == [0.0, 0.0]
    assert sample_range(signal, 0, 0).shape == (0,)
    assert sample_range(signal, 2, 3).dtype == np.float32
    with pytest.raises(ValueError, match="start >= 0"):
        sample_range(signal, -1, 2)
