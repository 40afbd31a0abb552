"""Queries shared by the array reads (`warehouse/features.py`) and the window index and reader.

A committed take as readers see it (`TakeInfo`), the frame ranges of a split at a snapshot
(`split_segments`), and literal row tables to join a batch against (`values_table`). Every table is named
through `warehouse.lake.table_ref`, the one helper for a table as it was at a snapshot (`AT (VERSION => n)`),
qualified so that cursors find it too.
"""
from __future__ import annotations

from dataclasses import dataclass

import duckdb

from pipeline.contract import FPS
from warehouse.lake import table_ref
from warehouse.location import sql_quote


@dataclass(frozen=True)
class TakeInfo:
    """A committed take, as encoders and window readers see it."""

    take_id: str
    speaker_id: int
    commit_id: str
    n_frames: int
    duration_s: float


def split_segments(con: duckdb.DuckDBPyConnection, split: str, speakers: list[int] | None = None,
                   snapshot: int | None = None) -> list[tuple[TakeInfo, int, int]]:
    """The frame ranges [f0, f1) at 60 fps of every take range assigned to a split, by take id and start."""
    sql = (f"SELECT t.take_id, t.speaker_id, t.commit_id, t.n_frames, t.duration_s, s.start_s, s.end_s "
           f"FROM {table_ref('splits', snapshot, 's')} JOIN {table_ref('takes', snapshot, 't')} USING (take_id) "
           "WHERE s.split = ?")
    params: list = [split]
    if speakers:
        sql += " AND list_contains(?, t.speaker_id)"
        params.append([int(s) for s in speakers])
    takes: dict[str, TakeInfo] = {}
    out = []
    for take_id, speaker_id, commit_id, n_frames, duration_s, start_s, end_s in con.execute(
            sql + " ORDER BY t.take_id, s.start_s", params).fetchall():  # a handful of ranges per take
        take = takes.setdefault(take_id, TakeInfo(take_id, int(speaker_id), commit_id, int(n_frames),
                                                  float(duration_s)))
        # round() rounds half to even: a range boundary on a half frame goes to the even frame
        f0, f1 = round(start_s * FPS), min(take.n_frames, round(end_s * FPS))
        if f1 > f0:
            out.append((take, f0, f1))
    return out


def literal(value, sql_type: str) -> str:
    """One SQL literal of type VARCHAR, DOUBLE or BIGINT."""
    if sql_type == "VARCHAR":
        return f"'{sql_quote(str(value))}'"
    return f"{float(value)!r}::DOUBLE" if sql_type == "DOUBLE" else f"{int(value)}::BIGINT"


def values_table(columns: dict[str, tuple[str, list]]) -> str:
    """A subquery of literal rows, one column per item (name: (SQL type, values)).

    Literals, not list parameters or a registered Arrow table: binding a Python list probes imports per value
    and registering a table on a connection with the lake attached costs ~15 ms, per read."""
    rows = zip(*([literal(v, sql_type) for v in values] for sql_type, values in columns.values()))
    values = ", ".join("(" + ", ".join(row) + ")" for row in rows)
    return f"(SELECT * FROM (VALUES {values}) AS v({', '.join(columns)}))"
