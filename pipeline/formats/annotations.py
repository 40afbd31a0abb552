"""Read and write BEAT semantic (.txt, TAB) and emotion (.csv, comma) label files as arrays."""
from __future__ import annotations

import csv
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.errors import AnnotationError

# BEAT emotion ids: 0 neutral .. 7 disgust
EMOTION_SCORE_RANGE = (0.0, 7.0)
_SEMANTIC_FIELDS = "type, start, end, duration, score[, keywords]"
_EMOTION_FIELDS = "name, start, end, duration, score"


@dataclass
class LabelIntervals:
    """Labelled time intervals as a struct of arrays."""

    kind: str
    labels: list[str]
    starts: np.ndarray
    ends: np.ndarray
    scores: np.ndarray
    keywords: list[str]

    def __len__(self) -> int:
        return len(self.labels)


@dataclass
class _Rows:
    """Split fields of the non-blank lines of a file, with their 1-based line numbers."""

    lines: list[int]
    fields: list[list[str]]


def _read_text(path: Path) -> str:
    """Read an annotation file as text, naming the file on failure."""
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise AnnotationError(path, "file not found") from None
    except OSError as exc:
        raise AnnotationError(path, f"cannot be read: {exc.strerror or exc}") from None
    try:
        return raw.decode("utf-8-sig")
    except UnicodeDecodeError as exc:
        raise AnnotationError(path, f"not UTF-8 text ({exc.reason} at byte {exc.start})") from None


def _drop_trailing_empty(fields: list[str], keep: int) -> list[str]:
    """Drop empty columns past the first `keep` (a trailing delimiter leaves one)."""
    while len(fields) > keep and not fields[-1]:
        fields.pop()
    return fields


def _split_semantic(line: str) -> list[str]:
    """Split one semantic line on TABs; keywords may hold spaces and commas."""
    if "\t" in line:
        fields = [f.strip() for f in line.split("\t")]
    else:
        # a TAB-less line was re-saved with spaces: the first five fields have no spaces
        fields = line.split(None, 5)
    return _drop_trailing_empty(fields, 5)


def _split_emotion(line: str) -> list[str]:
    """Split one emotion line on commas, honouring CSV quoting."""
    fields = [f.strip() for f in next(csv.reader([line]))]
    return _drop_trailing_empty(fields, 5)


def _rows(
    path: Path,
    text: str,
    split: Callable[[str], list[str]],
    min_fields: int,
    max_fields: int,
    layout: str,
) -> _Rows:
    """Split every non-blank line and check its field count."""
    lines: list[int] = []
    fields: list[list[str]] = []
    # split on '\n' only (not str.splitlines) so line numbers match what an editor shows
    for number, line in enumerate(text.replace("\r\n", "\n").split("\n"), start=1):
        # rstrip only: a leading TAB is an empty first column, not indentation
        line = line.rstrip()
        if not line.strip():
            continue
        parts = split(line)
        if not min_fields <= len(parts) <= max_fields:
            raise AnnotationError(
                path, f"{len(parts)} fields, expected {layout}: {line[:80]!r}", line=number
            )
        if not parts[0]:
            raise AnnotationError(path, f"empty label in first column: {line[:80]!r}", line=number)
        lines.append(number)
        fields.append(parts)
    return _Rows(lines, fields)


def _column(path: Path, rows: _Rows, index: int, what: str) -> np.ndarray:
    """Column `index` as float64, naming the line of the first value that is not a number."""
    values = [f[index] for f in rows.fields]
    try:
        out = np.array(values, dtype=np.float64)
        if np.isfinite(out).all():
            return out
    except ValueError:
        pass
    # slow path, only to find which line is at fault
    for line, value in zip(rows.lines, values):
        try:
            ok = bool(np.isfinite(float(value)))
        except ValueError:
            ok = False
        if not ok:
            raise AnnotationError(path, f"{what} {value!r} is not a finite number", line=line)
    raise AssertionError("unreachable: a bad value must have been found")


def _intervals(path: Path, rows: _Rows, kind: str, keywords: list[str]) -> LabelIntervals:
    """Convert split rows to LabelIntervals, checking times run forwards."""
    starts = _column(path, rows, 1, "start time")
    ends = _column(path, rows, 2, "end time")
    _column(path, rows, 3, "duration")
    scores = _column(path, rows, 4, "score")
    backwards = np.flatnonzero(ends < starts)
    if backwards.size:
        k = int(backwards[0])
        raise AnnotationError(
            path, f"end {ends[k]:g} is before start {starts[k]:g}", line=rows.lines[k]
        )
    if starts.size and starts.min() < 0:
        k = int(np.argmin(starts))
        raise AnnotationError(path, f"negative start time {starts[k]:g}", line=rows.lines[k])
    return LabelIntervals(kind, [f[0] for f in rows.fields], starts, ends, scores, keywords)


def read_semantic_labels(path: str | Path) -> LabelIntervals:
    """Read a BEAT semantic label file: type, start, end, duration, score, keywords (TAB)."""
    path = Path(path)
    rows = _rows(path, _read_text(path), _split_semantic, 5, 6, _SEMANTIC_FIELDS)
    keywords = [f[5] if len(f) > 5 else "" for f in rows.fields]
    return _intervals(path, rows, "semantic", keywords)


def read_emotion_labels(path: str | Path) -> LabelIntervals:
    """Read a BEAT emotion label file: name, start, end, duration, score 0-7 (comma)."""
    path = Path(path)
    rows = _rows(path, _read_text(path), _split_emotion, 5, 5, _EMOTION_FIELDS)
    labels = _intervals(path, rows, "emotion", [""] * len(rows.fields))
    lo, hi = EMOTION_SCORE_RANGE
    outside = np.flatnonzero((labels.scores < lo) | (labels.scores > hi))
    if outside.size:
        k = int(outside[0])
        raise AnnotationError(
            path, f"emotion score {labels.scores[k]:g} outside {lo:g}-{hi:g}", line=rows.lines[k]
        )
    return labels


def _decimal(x: float) -> str:
    """Shortest decimal text of a label time or score to the millisecond ("2.5", "0.125", "3.0")."""
    text = f"{x:.3f}".rstrip("0")
    return text + "0" if text.endswith(".") else text


def write_semantic_labels(path: str | Path, labels: LabelIntervals) -> None:
    """Write a BEAT semantic label file: type, start, end, duration, score[, keywords] per line (TAB)."""
    lines = []
    for label, start, end, score, keywords in zip(labels.labels, labels.starts, labels.ends, labels.scores,
                                                  labels.keywords):
        fields = [label, _decimal(start), _decimal(end), _decimal(end - start), _decimal(score)]
        # rows without keywords (beats, habits) end after the score, with no trailing TAB
        lines.append("\t".join(fields + ([keywords] if keywords else [])) + "\n")
    Path(path).write_text("".join(lines), encoding="utf-8")


def write_emotion_labels(path: str | Path, labels: LabelIntervals) -> None:
    """Write a BEAT emotion label file: name, start, end, duration, score per line (comma; scores are ids 0-7)."""
    lines = [",".join([label, _decimal(start), _decimal(end), _decimal(end - start), str(int(score))]) + "\n"
             for label, start, end, score in zip(labels.labels, labels.starts, labels.ends, labels.scores)]
    Path(path).write_text("".join(lines), encoding="utf-8")
