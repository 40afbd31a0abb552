"""A file cache of loaded matching databases inside the warehouse, keyed by what their contents depend on.

The key of a database is the request (speakers, split, the encoder ids or "the newest of each group", and
this module's format and the schema versions of the tables read) plus the lake snapshot of the newest change
to any table the load reads (`takes`, `splits`, `encoders`, `code_signatures`, `gesture_codes`,
`audio_units`, `phase`, `text_context`). A snapshot that changes none of them (a generation recorded, an
evaluation, another table's rows) keeps the key, so the cache is reused; one that does (a take ingested or
re-ingested, a re-encode, a new encoder) gives a new key. Snapshots that maintenance expired leave a gap in
the ids; a change inside a gap cannot be seen, so the key is then at least the first snapshot after the
newest gap: never a key whose contents could differ. Nothing but the key invalidates a file.

Files live under `<warehouse files>/cache/search_db/` for a local lake (a lake whose files are on S3 has no
cache: it loads through DuckDB every time). One file per key, written to a temporary name and renamed, so
a killed process never leaves half a file under a key's name; a file that does not read back whole (bad
magic, a header that does not parse or names another key, a wrong size or checksum) is ignored and
rebuilt. Deleting the folder, or any file in it, only makes the next load rebuild it (a file read is mapped
into memory: replace or delete one, never rewrite it in place). When a file for a
newer snapshot of the same request is written, the older ones of that request are deleted: their key can
never come back, as snapshot ids only grow.

Format: 8 magic bytes, the header length (uint64 little-endian), the header (JSON: key, encoders, the
strings, each array's name, dtype, shape, offset and length, the crc32 of the data), then the arrays, each
starting at a multiple of 64 bytes.
"""
from __future__ import annotations

import hashlib
import json
import mmap
import os
import struct
import tempfile
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

import duckdb
import numpy as np

from schemas import table_spec
from warehouse.lake import ALIAS
from warehouse.store import Warehouse

FORMAT = 1  # bump when what a load computes, or this layout, changes
MAGIC = b"GDBSDB01"
ALIGN = 64
# Every table load_matching_database reads; a snapshot that changes one of them changes the key.
TABLES_READ = ("takes", "splits", "encoders", "code_signatures", "gesture_codes", "audio_units", "phase",
               "text_context")
SUFFIX = ".sdb"
STALE_TMP_S = 3600.0  # a temporary file this old was left by a killed writer


def cache_dir(wh: Warehouse) -> Path | None:
    """Where a warehouse's search-database cache lives; None for a lake whose files are not on this machine."""
    if not wh.location.is_local:
        return None
    return Path(wh.location.files) / "cache" / "search_db"


def _change_tokens(con) -> list[str]:
    """How snapshots' `changes` name the tables read: their table ids (as text) and schema-qualified names."""
    names = list(TABLES_READ)
    ids = [str(r[0]) for r in con.execute(
        f"SELECT DISTINCT table_id FROM __ducklake_metadata_{ALIAS}.ducklake_table WHERE list_contains($n, table_name)",
        {"n": names}).fetchall()]
    return ids + names + [f"main.{n}" for n in names]


def content_snapshot(con) -> tuple[int, str]:
    """(id, time) of the newest snapshot whose changes touch a table the load reads, or that follows a gap of
    expired snapshots: the tables read are as they were then. The current snapshot when that cannot be told."""
    try:
        tokens = _change_tokens(con)
        row = con.execute(f"""
            SELECT snapshot_id, CAST(snapshot_time AS VARCHAR) FROM (
                SELECT snapshot_id, snapshot_time, changes,
                       lag(snapshot_id) OVER (ORDER BY snapshot_id) AS previous
                FROM ducklake_snapshots('{ALIAS}'))
            WHERE previous IS NULL OR previous <> snapshot_id - 1
               OR list_has_any(flatten(map_values(changes)), $tokens)
            ORDER BY snapshot_id DESC LIMIT 1""", {"tokens": tokens}).fetchone()
    except duckdb.Error:  # a catalog layout this code does not know: key on the current snapshot, always correct
        row = None
    if row is None:
        row = con.execute(f"SELECT snapshot_id, CAST(snapshot_time AS VARCHAR) FROM ducklake_snapshots('{ALIAS}') "
                          "ORDER BY snapshot_id DESC LIMIT 1").fetchone()
    return int(row[0]), str(row[1])


@dataclass(frozen=True)
class CacheKey:
    """What a cached database's contents depend on."""

    request: dict  # speakers, split, encoders (ids, or "newest"), format, schema versions
    snapshot: int
    snapshot_time: str

    @property
    def request_hash(self) -> str:
        return hashlib.sha256(json.dumps(self.request, sort_keys=True).encode()).hexdigest()[:20]

    @property
    def file_name(self) -> str:
        return f"{self.request_hash}-{self.snapshot}{SUFFIX}"

    def as_json(self) -> dict:
        return {"request": self.request, "snapshot": self.snapshot, "snapshot_time": self.snapshot_time}


def make_key(con, speakers: list[int], split: str, encoders: dict | str) -> CacheKey:
    """The key of a load on the connection's lake now; `encoders`: group -> id, or "newest"."""
    snapshot, when = content_snapshot(con)
    request = {"format": FORMAT, "speakers": sorted(int(s) for s in speakers), "split": split,
               "encoders": encoders, "schema": {t: table_spec(t).version for t in TABLES_READ}}
    return CacheKey(request, snapshot, when)


# ---------------------------------------------------------------- the file

def _pad(n: int) -> int:
    return -n % ALIGN


def write_entry(folder: Path, key: CacheKey, arrays: dict[str, np.ndarray], meta: dict) -> Path:
    """Write one cache file atomically (temporary name, then rename); drop the request's older files."""
    folder.mkdir(parents=True, exist_ok=True)
    specs, offset = [], 0
    for name, a in arrays.items():
        a = np.ascontiguousarray(a)
        arrays[name] = a
        specs.append([name, a.dtype.str, list(a.shape), offset, int(a.nbytes)])
        offset += a.nbytes + _pad(a.nbytes)
    crc = 0  # of the data region as it lies in the file, padding included
    for a in arrays.values():
        if a.nbytes:
            crc = zlib.crc32(memoryview(a).cast("B"), crc)
        crc = zlib.crc32(b"\0" * _pad(a.nbytes), crc)
    header = json.dumps({"key": key.as_json(), "meta": meta, "arrays": specs, "data_bytes": offset,
                         "crc32": crc}).encode()
    head = MAGIC + struct.pack("<Q", len(header)) + header
    head += b"\0" * _pad(len(head))
    fd, tmp = tempfile.mkstemp(prefix=f".{key.file_name}.", suffix=".tmp", dir=folder)
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(head)
            for a in arrays.values():
                if a.nbytes:
                    f.write(memoryview(a).cast("B"))
                f.write(b"\0" * _pad(a.nbytes))
        dest = folder / key.file_name
        os.replace(tmp, dest)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
    _drop_older(folder, key)
    return dest


def _drop_older(folder: Path, key: CacheKey) -> None:
    """Delete this request's files of older snapshots (and temporary files of its own that a killed writer left)."""
    for path in folder.glob(f"{key.request_hash}-*{SUFFIX}"):
        try:
            snap = int(path.name[len(key.request_hash) + 1:-len(SUFFIX)])
        except ValueError:
            continue
        if snap < key.snapshot:
            path.unlink(missing_ok=True)
    stale = time.time() - STALE_TMP_S  # a writer still at work renames its file long before this
    for path in folder.glob(f".{key.request_hash}-*.tmp"):
        try:
            if path.stat().st_mtime < stale:
                path.unlink(missing_ok=True)
        except OSError:
            continue


def read_entry(folder: Path, key: CacheKey) -> tuple[dict[str, np.ndarray], dict] | None:
    """(arrays, meta) of the key's file, or None when it is absent or does not read back whole and right.

    The arrays are read-only views of the file mapped into memory (no copy: 16 BEAT speakers' database is
    2 GB); the checksum pass reads every page once. A file is only ever replaced by a rename, never
    rewritten in place, so a mapping stays valid even when a newer file replaces or a user deletes it."""
    path = folder / key.file_name
    try:
        with open(path, "rb") as f:
            size = os.fstat(f.fileno()).st_size
            start = f.read(16)
            if len(start) != 16 or start[:8] != MAGIC:
                return None
            (n,) = struct.unpack("<Q", start[8:])
            if n > size:
                return None
            header = json.loads(f.read(n))
            if header.get("key") != key.as_json():
                return None
            data_start = 16 + n + _pad(16 + n)
            total = int(header["data_bytes"])
            if size != data_start + total or total == 0:
                return None
            mapped = mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ)
    except (OSError, ValueError, KeyError, TypeError, struct.error):
        return None
    data = np.frombuffer(mapped, np.uint8, total, data_start)
    if zlib.crc32(data) != header.get("crc32"):
        return None
    try:
        arrays = {}
        for name, dtype, shape, offset, nbytes in header["arrays"]:
            dt = np.dtype(dtype)
            count = int(np.prod(shape, dtype=np.int64))
            if count * dt.itemsize != nbytes or offset + nbytes > total or offset % ALIGN:
                return None
            arrays[name] = np.frombuffer(mapped, dt, count, data_start + offset).reshape(shape)
    except (ValueError, TypeError):
        return None
    return arrays, header["meta"]
