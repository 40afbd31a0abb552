"""warehouse/queries.py: literal row tables, and a split's frame ranges at a snapshot."""
from __future__ import annotations

import duckdb

from pipeline.contract import FPS
from tests.conftest import ENCODED_TAKES
from warehouse.queries import split_segments, values_table


def test_values_table_is_typed_literal_rows():
    table = values_table({"name": ("VARCHAR", ["o'neil", "b"]), "x": ("DOUBLE", [0.5, 2]),
                          "n": ("BIGINT", [3, 4.0])})
    con = duckdb.connect()
    assert con.execute(f"SELECT * FROM {table} t ORDER BY n").fetchall() == [("o'neil", 0.5, 3), ("b", 2.0, 4)]
    assert [d[1] for d in con.execute(f"SELECT * FROM {table} t").description] == ["VARCHAR", "DOUBLE", "BIGINT"]


def test_split_segments_are_whole_train_takes_of_the_fixture(lake):
    _, con, _, _ = lake
    frames = {t.take_id: int(t.duration_s * FPS) for t in ENCODED_TAKES}
    got = [(take.take_id, f0, f1) for take, f0, f1 in split_segments(con, "train")]
    assert got == [(name, 0, frames[name]) for name in sorted(frames) if name != "2_scott_0_1_1"]
    assert [t.take_id for t, _, _ in split_segments(con, "train", speakers=[10])] == ["10_kieks_0_9_9"]
    assert split_segments(con, "train", speakers=[99]) == []
