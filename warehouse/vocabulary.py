"""Word ids for window reads: a `Vocabulary` (saved beside a model to train and evaluate with the same ids),
and the id of the word spoken at each frame time."""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np

from pipeline.contract import FPS


@dataclass(frozen=True)
class Vocabulary:
    """Word ids: 0 is no word (silence), 1 a word outside the vocabulary, then the words in sorted order."""

    words: tuple[str, ...]
    NONE: ClassVar[int] = 0
    UNKNOWN: ClassVar[int] = 1
    FORMAT: ClassVar[str] = "gesturedb.vocabulary"

    @classmethod
    def from_words(cls, words) -> Vocabulary:
        """The sorted distinct words."""
        return cls(tuple(str(w) for w in np.unique(np.asarray(list(words), dtype=object).astype(str))))

    def __len__(self) -> int:
        return len(self.words) + 2

    def ids(self, words) -> np.ndarray:
        """The id of each word (UNKNOWN for words outside the vocabulary), int64."""
        words = np.asarray(words, dtype=object).astype(str)
        known = np.asarray(self.words, dtype=str)
        if not len(known) or not len(words):
            return np.full(len(words), self.UNKNOWN, np.int64)
        pos = np.minimum(np.searchsorted(known, words), len(known) - 1)
        return np.where(known[pos] == words, pos + 2, self.UNKNOWN).astype(np.int64)

    def save(self, path: str | Path) -> Path:
        """Write the vocabulary as JSON (to train and evaluate with the same ids)."""
        path = Path(path)
        path.write_text(json.dumps({"format": self.FORMAT, "version": 1, "none": self.NONE,
                                    "unknown": self.UNKNOWN, "words": list(self.words)}, ensure_ascii=False))
        return path

    @classmethod
    def load(cls, path: str | Path) -> Vocabulary:
        """A vocabulary written by `save`."""
        path = Path(path)
        try:
            spec = json.loads(path.read_text())
            if spec.get("format") != cls.FORMAT:
                raise ValueError(f"format is {spec.get('format')!r}, not {cls.FORMAT!r}")
            return cls(tuple(str(w) for w in spec["words"]))
        except (ValueError, KeyError, TypeError, AttributeError) as exc:
            raise ValueError(f"{path} is not a gesturedb vocabulary ({exc})") from None


def word_ids_at(vocab: Vocabulary, starts: np.ndarray, ends: np.ndarray, ids: np.ndarray,
                frames: np.ndarray) -> np.ndarray:
    """The word spoken at each frame time frames / FPS (start <= t < end), or NONE; words sorted by start."""
    times = frames / FPS
    k = np.searchsorted(starts, times, side="right") - 1
    inside = (k >= 0) & (times < ends[np.maximum(k, 0)]) if len(starts) else np.zeros(times.shape, bool)
    return np.where(inside, ids[np.maximum(k, 0)] if len(ids) else 0, vocab.NONE).astype(np.int64)
