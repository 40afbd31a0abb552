"""Read takes' audio from the lake (`audio_pcm`: int16 PCM, 4 s a row), whole or by sample range, at a snapshot.

Ingest stores every take's decoded 16 kHz mono samples in the take's own transaction, so every reader of
audio (training, encoding, evaluation, exports, the PyTorch feed) reads the version of the snapshot it asks
for, from wherever the lake is, and no source file is opened after ingest.
"""
from __future__ import annotations

import duckdb
import numpy as np
import pyarrow as pa

from pipeline.contract import AUDIO_CHUNK_SAMPLES
from pipeline.formats.pcm import binary_pcm16_samples, sample_range
from warehouse.lake import table_ref
from warehouse.location import sql_list, sql_quote


class AudioNotStored(ValueError):
    """A take whose audio the lake does not hold: it was ingested by a gesturedb that kept only the file's path."""


def not_stored(take_ids: list[str], where: str) -> AudioNotStored:
    """The one-line error for takes whose samples the lake lacks, with how to bring the warehouse up to date."""
    few = ", ".join(take_ids[:3]) + (f" and {len(take_ids) - 3} more" if len(take_ids) > 3 else "")
    return AudioNotStored(f"take {few} has no audio in the lake at {where} (ingested before gesturedb stored audio): "
                          "run `gesturedb ingest SOURCE --warehouse ...` again over the same sources; it stores the "
                          "audio of unchanged takes without re-ingesting anything else")


def _query(con: duckdb.DuckDBPyConnection, sql: str, where: str, take_ids: list[str]) -> pa.Table:
    try:
        return con.execute(sql).to_arrow_table()
    except duckdb.CatalogException:  # a snapshot from before the table existed
        raise not_stored(take_ids, where) from None


def take_samples(con: duckdb.DuckDBPyConnection, take_ids: list[str], snapshot: int | None = None,
                 where: str = "the newest snapshot") -> dict[str, np.ndarray]:
    """Every sample of each take (float32, as decoded at ingest, before the overlap rule's cut)."""
    if not take_ids:
        return {}
    ids = sql_list(take_ids)
    t = _query(con, f"SELECT take_id, pcm FROM {table_ref('audio_pcm', snapshot)} WHERE take_id IN ({ids}) "
                    "ORDER BY take_id, chunk", where, take_ids)
    names = t.column("take_id").to_numpy(zero_copy_only=False)
    missing = sorted(set(take_ids) - set(names.tolist()))
    if missing:
        raise not_stored(missing, where)
    out = {}
    bounds = np.flatnonzero(np.r_[True, names[1:] != names[:-1], True])
    pcm = t.column("pcm").combine_chunks()
    for a, b in zip(bounds[:-1], bounds[1:]):  # one slice per take
        out[str(names[a])] = binary_pcm16_samples(pcm.slice(a, b - a))
    return out


def range_samples(con: duckdb.DuckDBPyConnection, take_ids: list[str], starts: np.ndarray, n: int,
                  snapshot: int | None = None, where: str = "the newest snapshot") -> np.ndarray:
    """(len(starts), n) float32: samples [start, start + n) of each take, zeros past its end.

    One query reads just the 4 s rows the ranges touch, so a random batch costs a few rows per range."""
    starts = np.asarray(starts, np.int64)
    out = np.zeros((len(starts), n), np.float32)
    if not len(starts):
        return out
    first, last = starts // AUDIO_CHUNK_SAMPLES, (starts + n - 1) // AUDIO_CHUNK_SAMPLES
    pairs = sorted({(t, int(c)) for t, a, b in zip(take_ids, first, last) for c in range(a, b + 1)})
    values = ", ".join(f"('{sql_quote(t)}', {c})" for t, c in pairs)
    ids = sql_list(sorted(set(take_ids)))
    t = _query(con, f"SELECT a.take_id, a.chunk, a.pcm FROM {table_ref('audio_pcm', snapshot, 'a')} "
                    f"JOIN (VALUES {values}) v(take_id, chunk) USING (take_id, chunk) WHERE a.take_id IN ({ids})",
               where, list(take_ids))
    have = {(tid, int(c)): i for i, (tid, c) in enumerate(zip(t.column("take_id").to_pylist(),
                                                                t.column("chunk").to_pylist()))}
    stored = {tid for tid, _ in have}
    missing = sorted(set(take_ids) - stored)
    if missing:
        raise not_stored(missing, where)
    pcm = t.column("pcm").combine_chunks()
    for row, (take, a, b, s) in enumerate(zip(take_ids, first, last, starts)):  # ranges, a batch's worth
        pieces = [binary_pcm16_samples(pcm.slice(have[(take, c)], 1)) for c in range(a, b + 1) if (take, c) in have]
        if not pieces:
            continue
        whole = np.concatenate(pieces) if len(pieces) > 1 else pieces[0]
        out[row] = sample_range(whole, int(s - a * AUDIO_CHUNK_SAMPLES), n)
    return out


def has_audio(con: duckdb.DuckDBPyConnection, take_ids: list[str] | None = None) -> set[str]:
    """The takes (of `take_ids`, or all) whose samples the lake holds now."""
    try:
        rows = con.execute(f"SELECT DISTINCT take_id FROM {table_ref('audio_pcm')}").fetchall()
    except duckdb.CatalogException:
        return set()
    found = {r[0] for r in rows}
    return found if take_ids is None else found & set(take_ids)
