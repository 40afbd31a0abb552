"""The writers of pipeline/formats/ against their readers: write with the writer, read with the reader, and
compare with values written out by hand (WAV beside load_audio, TextGrid tiers beside read_textgrid, BEAT
labels beside the annotation readers)."""
from __future__ import annotations

import numpy as np

from pipeline.formats.annotations import (
    LabelIntervals,
    read_emotion_labels,
    read_semantic_labels,
    write_emotion_labels,
    write_semantic_labels,
)
from pipeline.formats.audio import load_audio, write_wav
from pipeline.formats.textgrid import TextGrid, contiguous_tier, read_textgrid, word_intervals, write_textgrid


def test_write_wav_pcm16_holds_int16_values_exactly(tmp_path):
    x = np.array([0.0, 0.5, -0.25, 32767 / 32768, -1.0, 1 / 32768], np.float32)
    p = tmp_path / "exact.wav"
    write_wav(p, x)
    raw = p.read_bytes()
    assert len(raw) == 44 + 2 * len(x) and raw[:4] == b"RIFF" and raw[36:40] == b"data"  # the plain 44-byte header
    assert np.frombuffer(raw[44:], "<i2").tolist() == [0, 16384, -8192, 32767, -32768, 1]
    decoded = load_audio(p)
    assert (decoded.source_subtype, decoded.source_channels, decoded.sample_rate) == ("PCM_16", 1, 16000)
    assert decoded.samples.tolist() == x.tolist()


def test_contiguous_tier_fills_gaps_and_reads_back_as_its_words(tmp_path):
    words = (np.array([0.5, 1.0, 2.0]), np.array([1.0, 1.5, 2.25]), ["so", "we", "go"])
    tier = contiguous_tier("words", words, 3.0)
    assert tier.starts.tolist() == [0.0, 0.5, 1.0, 1.5, 2.0, 2.25]  # no empty gap between abutting words
    assert tier.ends.tolist() == [0.5, 1.0, 1.5, 2.0, 2.25, 3.0]
    assert tier.labels == ["", "so", "we", "", "go", ""]
    p = tmp_path / "words.TextGrid"
    write_textgrid(p, TextGrid(0.0, 3.0, {"words": tier}))
    starts, ends, labels = word_intervals(read_textgrid(p))
    assert (starts.tolist(), ends.tolist(), labels) == ([0.5, 1.0, 2.0], [1.0, 1.5, 2.25], ["so", "we", "go"])
    edge = contiguous_tier("t", (np.array([0.0]), np.array([3.0]), ["all"]), 3.0)
    assert (edge.starts.tolist(), edge.ends.tolist(), edge.labels) == ([0.0], [3.0], ["all"])


def test_semantic_writer_round_trip(tmp_path):
    labels = LabelIntervals("semantic", ["deictic_l", "beat_align"], np.array([1.2, 5.0]), np.array([2.5, 5.625]),
                            np.array([0.8, 1.0]), ["this one", ""])
    p = tmp_path / "2_scott_0_1_1.txt"
    write_semantic_labels(p, labels)
    # durations are end - start; a row without keywords has no trailing TAB
    assert p.read_text() == "deictic_l\t1.2\t2.5\t1.3\t0.8\tthis one\nbeat_align\t5.0\t5.625\t0.625\t1.0\n"
    back = read_semantic_labels(p)
    assert (back.labels, back.keywords) == (["deictic_l", "beat_align"], ["this one", ""])
    np.testing.assert_array_equal(back.starts, [1.2, 5.0])
    np.testing.assert_array_equal(back.ends, [2.5, 5.625])
    np.testing.assert_array_equal(back.scores, [0.8, 1.0])


def test_emotion_writer_round_trip(tmp_path):
    labels = LabelIntervals("emotion", ["neutral", "anger"], np.array([0.0, 0.75]), np.array([0.75, 60.0]),
                            np.array([0.0, 2.0]), ["", ""])
    p = tmp_path / "2_scott_0_73_73.csv"
    write_emotion_labels(p, labels)
    assert p.read_text() == "neutral,0.0,0.75,0.75,0\nanger,0.75,60.0,59.25,2\n"  # scores: emotion ids
    back = read_emotion_labels(p)
    assert back.labels == ["neutral", "anger"]
    np.testing.assert_array_equal(back.starts, [0.0, 0.75])
    np.testing.assert_array_equal(back.ends, [0.75, 60.0])
    np.testing.assert_array_equal(back.scores, [0.0, 2.0])
