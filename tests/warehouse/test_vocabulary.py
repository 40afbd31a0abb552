"""warehouse/vocabulary.py: word ids, their file, and the word spoken at each frame time."""
from __future__ import annotations

import numpy as np
import pytest

from warehouse.vocabulary import Vocabulary, word_ids_at


def test_ids_are_sorted_words_after_none_and_unknown(tmp_path):
    vocab = Vocabulary.from_words(["so", "and", "so", "the"])
    assert vocab.words == ("and", "so", "the") and len(vocab) == 5
    assert vocab.ids(["the", "and", "xyz"]).tolist() == [4, 2, Vocabulary.UNKNOWN]
    assert Vocabulary(()).ids(["a"]).tolist() == [Vocabulary.UNKNOWN]
    assert Vocabulary.load(vocab.save(tmp_path / "v.json")) == vocab
    (tmp_path / "other.json").write_text('{"format": "other", "words": []}')
    with pytest.raises(ValueError, match="other.json is not a gesturedb vocabulary"):
        Vocabulary.load(tmp_path / "other.json")


def test_word_at_each_frame_time_or_none_between_words():
    vocab = Vocabulary(("a", "b"))
    starts, ends, ids = np.array([0.5, 1.0]), np.array([1.0, 1.25]), np.array([2, 3])
    frames = np.array([0, 29, 30, 59, 60, 74, 75, 120])  # 60 fps: 0.5 s is frame 30, 1.25 s frame 75
    assert word_ids_at(vocab, starts, ends, ids, frames).tolist() == [0, 0, 2, 2, 3, 3, 0, 0]
    assert word_ids_at(vocab, np.zeros(0), np.zeros(0), np.zeros(0, np.int64), frames).tolist() == [0] * 8
