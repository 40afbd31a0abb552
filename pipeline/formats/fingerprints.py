"""File fingerprints: the sha256 of a file, and of a take's files with the stat record that lets a re-run skip them."""
from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path

from pipeline.formats.sources import TakeSource

RACY_SECONDS = 2.0  # a file changed this close to its ingest may change again within one mtime tick: hash it


def sha256_file(path: str | Path, chunk: int = 1 << 22) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


def source_hashes(source: TakeSource, known: str | None = None, now: float | None = None) -> tuple[dict, str]:
    """sha256 of each of a take's files, and the stat record (JSON) that lets a later run skip hashing them.

    `known` is the record an earlier ingest stored: a file whose absolute path, size and mtime (ns) are the
    same keeps its recorded hash, as git's index does; any other file is read and hashed. A file modified
    within RACY_SECONDS of `now` is recorded without a reusable stat."""
    previous = json.loads(known) if known else {}
    now = time.time() if now is None else now
    hashes: dict[str, str | None] = {}
    record: dict[str, list] = {}
    for role, path in source.files.items():
        if path is None:
            hashes[role] = None
            continue
        st = os.stat(path)
        stat = [os.path.abspath(path), st.st_size, st.st_mtime_ns]
        old = previous.get(role)
        hashes[role] = old[3] if old and old[:3] == stat and old[3] else sha256_file(path)
        racy = now - st.st_mtime_ns / 1e9 < RACY_SECONDS
        record[role] = [*stat, None if racy else hashes[role]]
    return hashes, json.dumps(record, sort_keys=True)
