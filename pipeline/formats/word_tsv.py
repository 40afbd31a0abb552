"""Word timings as tab-separated `start<TAB>end<TAB>word` lines (GENEA 2023's `tsv/*.tsv`), seconds."""
from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.errors import TextGridError


def read_word_tsv(path: str | Path) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """(starts, ends, words) of a word TSV, in time order; a bad line raises an error naming file and line."""
    path = Path(path)
    try:
        text = path.read_bytes().decode("utf-8-sig")
    except FileNotFoundError:
        raise TextGridError(path, "word timing file not found") from None
    except UnicodeDecodeError as e:
        raise TextGridError(path, f"not UTF-8 text: {e}") from None
    starts, ends, words = [], [], []
    for n, line in enumerate(text.splitlines(), start=1):
        if not line.strip():
            continue
        fields = line.rstrip("\r\n").split("\t")
        if len(fields) < 3:
            raise TextGridError(path, f"expected start<TAB>end<TAB>word, got {line!r}", line=n)
        try:
            start, end = float(fields[0]), float(fields[1])
        except ValueError:
            raise TextGridError(path, f"start and end must be seconds, got {fields[0]!r} and {fields[1]!r}",
                                line=n) from None
        if not (np.isfinite(start) and np.isfinite(end)) or end < start:
            raise TextGridError(path, f"word {fields[2]!r} ends ({end}) before it starts ({start})", line=n)
        word = "\t".join(fields[2:]).strip()
        if word:
            starts.append(start)
            ends.append(end)
            words.append(word)
    order = np.argsort(np.asarray(starts), kind="stable")
    return (np.asarray(starts, np.float64)[order], np.asarray(ends, np.float64)[order],
            [words[i] for i in order])
