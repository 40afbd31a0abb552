"""Datasets' metadata tables (ZEGGS' info.csv, GENEA 2023's metadata.csv): read by their header's names."""
from __future__ import annotations

import csv
from collections.abc import Iterator
from pathlib import Path

from pipeline.errors import DatasetError


def csv_records(path: Path, columns: tuple[str, ...], what: str) -> Iterator[tuple[int, dict[str, str]]]:
    """(line number, {column: value stripped}) of every row that is not blank, the columns found by name.

    A header without one of `columns`, or a row too short to hold them, is a DatasetError naming the file
    (and the line); `what` says what the file should have been, e.g. "not ZEGGS' info.csv"."""
    with open(path, newline="", encoding="utf-8-sig") as f:
        reader = csv.reader(f)
        header = [c.strip() for c in next(reader, [])]
        missing = [c for c in columns if c not in header]
        if missing:
            raise DatasetError(path, f"{what}: it has no {', '.join(missing)} column (expected "
                                     f"{', '.join(columns)}; header: {','.join(header) or 'none'})")
        at = {c: header.index(c) for c in columns}
        for n, row in enumerate(reader, start=2):
            if not any(c.strip() for c in row):
                continue
            if len(row) <= max(at.values()):
                raise DatasetError(path, f"expected {len(header)} fields ({','.join(header)}), got "
                                         f"{','.join(row)!r}", line=n)
            yield n, {c: row[i].strip() for c, i in at.items()}
