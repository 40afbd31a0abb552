"""Large rows written as Parquet by pyarrow and added to the lake hold exactly what DuckDB's INSERT would store."""
from __future__ import annotations

import shutil

import duckdb
import pyarrow as pa
import pytest

import warehouse.bulk_files as bulk_files
from schemas import TABLES
from warehouse.lake import Replace
from warehouse.store import Warehouse
from warehouse.synthetic_lake import build_warehouse

ALL_BYTES = 0  # every table with rows goes the file way
NO_BYTES = 1 << 62  # none does


def _contents(root, tables=tuple(TABLES)) -> dict[str, pa.Table]:
    """Each table's rows (every column but the clock's), in one order, as DuckDB reads them from the lake."""
    con = Warehouse(root).connection()
    out = {}
    for name in tables:
        names = con.execute(f'SELECT * FROM "{name}" LIMIT 0').to_arrow_table().column_names
        cols = ", ".join(f'"{c}"' for c in names if c != "ingested_at")  # the clock's, not the rows'
        out[name] = con.execute(f'SELECT {cols} FROM "{name}" ORDER BY ALL').to_arrow_table()
    return out


def _our_files(root) -> list:
    return sorted((root / "data").rglob("gesturedb-*.parquet"))


@pytest.fixture(scope="module")
def both_ways(tmp_path_factory):
    """The same synthetic lake (takes, splits, poses, every derived table, encoders) built each way."""
    roots = {}
    with pytest.MonkeyPatch.context() as mp:
        for name, threshold in (("files", ALL_BYTES), ("insert", NO_BYTES)):
            mp.setattr(bulk_files, "BULK_BYTES", threshold)
            roots[name] = tmp_path_factory.mktemp(name) / "wh"
            build_warehouse(roots[name], speakers=2, windows=2)  # 4 takes a speaker: every table has rows
    yield roots
    for root in roots.values():
        Warehouse(root).close()


def test_every_table_reads_the_same_rows_either_way(both_ways):
    files, insert = _contents(both_ways["files"]), _contents(both_ways["insert"])
    assert {n: r.num_rows for n, r in files.items()} == {n: r.num_rows for n, r in insert.items()}
    assert files["takes"].num_rows > 0 and files["gesture_codes"].num_rows > 0 and files["text_context"].num_rows > 0
    assert _our_files(both_ways["files"]) and not _our_files(both_ways["insert"])
    for name in TABLES:  # the same types and the same values, row by row
        assert files[name].equals(insert[name]), name


def _poses(wh: Warehouse, take_id: str, speaker: int, frames: int = 4) -> pa.Table:
    return wh._rows("poses", pa.table({
        "take_id": [take_id] * frames, "frame": pa.array(range(frames), pa.int32()),
        "rotmat": pa.array([[0.5] * 9] * frames, pa.list_(pa.float32())), "commit_id": ["c"] * frames}), speaker)


def test_readers_prune_added_files_by_their_statistics(tmp_path, monkeypatch):
    monkeypatch.setattr(bulk_files, "BULK_BYTES", ALL_BYTES)
    wh = Warehouse(tmp_path / "wh")
    con = wh.connection(create=True)
    from warehouse.lake import commit

    commit(con, [Replace("poses", pa.concat_tables([_poses(wh, "a", 1), _poses(wh, "c", 1)]))])
    commit(con, [Replace("poses", _poses(wh, "b", 2, 6))])
    # one file per commit in the table's folder, each known to the catalog with its row count
    stored = con.execute("SELECT path, record_count FROM __ducklake_metadata_lake.ducklake_data_file "
                         "WHERE end_snapshot IS NULL ORDER BY record_count").fetchall()
    assert [(path.startswith("gesturedb-"), n) for path, n in stored] == [(True, 6), (True, 8)]
    assert [p.parent.name for p in _our_files(tmp_path / "wh")] == ["poses", "poses"]

    def files_read(sql: str) -> int:
        return int(con.execute(f"EXPLAIN ANALYZE {sql}").fetchall()[0][1].split("Total Files Read:")[1].split()[0])

    assert files_read("SELECT sum(frame) FROM poses WHERE speaker_id = 2") == 1
    assert files_read("SELECT sum(frame) FROM poses") == 2
    assert con.execute("SELECT take_id, count(*) FROM poses WHERE speaker_id = 1 GROUP BY 1 ORDER BY 1").fetchall() == [
        ("a", 4), ("c", 4)]


def test_a_moved_lake_reads_its_added_files(both_ways, tmp_path):
    moved = tmp_path / "elsewhere"
    shutil.copytree(both_ways["files"], moved)
    # every table whose rows are in added files (the synthetic lake has no poses: the derived tables)
    added = sorted({p.parent.name for p in _our_files(moved)})
    assert {"gesture_codes", "phase", "text_context"} <= set(added)
    got, expected = _contents(moved, added), _contents(both_ways["files"], added)
    for name in added:
        assert got[name].num_rows > 0 and got[name].equals(expected[name]), name


def test_a_failed_commit_leaves_no_file(tmp_path, monkeypatch):
    monkeypatch.setattr(bulk_files, "BULK_BYTES", ALL_BYTES)
    wh = Warehouse(tmp_path / "wh")
    con = wh.connection(create=True)
    rows = _poses(wh, "t", 3)
    from warehouse.lake import commit

    with pytest.raises(duckdb.Error):
        # the poses file is written and added, then the next statement fails: the transaction rolls back
        commit(con, [Replace("poses", rows), Replace("poses", rows, "no_such_column = 1")])
    assert _our_files(tmp_path / "wh") == []
    assert con.execute("SELECT count(*) FROM poses").fetchone()[0] == 0
    commit(con, [Replace("poses", rows)])
    assert len(_our_files(tmp_path / "wh")) == 1
    assert con.execute("SELECT sum(rotmat[9]) FROM poses WHERE speaker_id = 3").fetchone()[0] == pytest.approx(2.0)
