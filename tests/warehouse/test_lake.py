"""The DuckLake warehouse foundation: extensions from wheels, one transaction per commit, snapshots, and
real processes writing and reading one lake at the same time."""
from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import duckdb
import pyarrow as pa
import pytest

from schemas import TABLES
from tests.warehouse.lake_worker import words
from warehouse.lake import EXTENSIONS, Replace, commit, connect_lake, extension_path, snapshots, table_ddl
from warehouse.location import LakeLocation

ROOT = Path(__file__).resolve().parents[2]


def test_extensions_load_from_their_wheels_for_this_duckdb():
    for name in EXTENSIONS:
        path = extension_path(name)
        assert path.is_file() and f"v{duckdb.__version__}" in path.parts
    con = duckdb.connect()
    con.execute(f"LOAD '{extension_path('ducklake')}'")
    loaded = {r[0] for r in con.execute("SELECT extension_name FROM duckdb_extensions() WHERE loaded").fetchall()}
    assert "ducklake" in loaded


def test_an_extension_file_is_signature_checked_by_its_first_load_in_a_process(tmp_path, monkeypatch):
    from warehouse import lake

    monkeypatch.setattr(lake, "_CHECKED", set())  # as in a process that has loaded nothing yet
    genuine = extension_path("ducklake")
    tampered = tmp_path / "tampered.duckdb_extension"
    data = bytearray(genuine.read_bytes())
    data[len(data) // 2] ^= 0xFF  # one byte of the code changed: its signature no longer matches
    tampered.write_bytes(bytes(data))
    monkeypatch.setattr(lake, "extension_path", lambda name: tampered if name == "tampered" else genuine)
    with pytest.raises(duckdb.Error, match="signature"):
        lake.extension_connection(("tampered",))
    assert lake._CHECKED == set()  # refused, so not trusted later either
    with pytest.raises(duckdb.Error, match="signature"):
        lake.extension_connection(("tampered",))

    def unsigned_allowed(con) -> bool:
        return con.execute("SELECT current_setting('allow_unsigned_extensions')").fetchone()[0]

    first, second = lake.extension_connection(("ducklake",)), lake.extension_connection(("ducklake",))
    assert (unsigned_allowed(first), unsigned_allowed(second)) == (False, True)  # checked once, then trusted
    for con in (first, second):
        loaded = {r[0] for r in con.execute("SELECT extension_name FROM duckdb_extensions() WHERE loaded").fetchall()}
        assert "ducklake" in loaded
    # a connection that also needs a file no load has checked yet checks every one: the tampered file is refused
    with pytest.raises(duckdb.Error, match="signature"):
        lake.extension_connection(("ducklake", "tampered"))


def test_every_schema_table_exists_with_lists_for_fixed_arrays(tmp_path):
    con = connect_lake(LakeLocation.local(tmp_path / "wh"), create=True)
    tables = {r[0] for r in con.execute("SELECT table_name FROM duckdb_tables() WHERE database_name = 'lake'")
              .fetchall()}
    assert tables == set(TABLES)
    types = dict((r[0], r[1]) for r in con.execute("DESCRIBE poses").fetchall())
    assert types == {"take_id": "VARCHAR", "frame": "INTEGER", "rotmat": "FLOAT[]", "commit_id": "VARCHAR",
                     "speaker_id": "INTEGER"}
    assert "FLOAT[135]" not in table_ddl(TABLES["poses"])
    assert (tmp_path / "wh" / "catalog.sqlite").is_file() and (tmp_path / "wh" / "data").is_dir()


def test_a_commit_replaces_rows_in_one_snapshot_and_old_snapshots_still_read(tmp_path):
    con = connect_lake(LakeLocation.local(tmp_path / "wh"), create=True)
    first = commit(con, [Replace("words", words("2_a_0_1_1", 2, 5, "c1"), "take_id = ?", ("2_a_0_1_1",))],
                   "ingest 1")
    second = commit(con, [Replace("words", words("2_a_0_1_1", 2, 2, "c2"), "take_id = ?", ("2_a_0_1_1",)),
                          Replace("splits", pa.table({"take_id": ["2_a_0_1_1"], "split": ["train"], "start_s": [0.0],
                                                      "end_s": [1.0], "split_rule": ["beat"], "commit_id": ["c2"],
                                                      "speaker_id": pa.array([2], pa.int32())}))],
                    "ingest 2")
    assert second == first + 1  # both tables' changes are one snapshot
    assert con.execute("SELECT count(*), min(commit_id) FROM words").fetchone() == (2, "c2")
    assert con.execute(f"SELECT count(*), min(commit_id) FROM words AT (VERSION => {first})").fetchone() == (5, "c1")
    assert con.execute(f"SELECT count(*) FROM splits AT (VERSION => {first})").fetchone() == (0,)
    messages = {r["snapshot_id"]: r["commit_message"] for r in snapshots(con).to_pylist()}
    assert messages[first] == "ingest 1" and messages[second] == "ingest 2"


def test_a_failed_commit_changes_nothing(tmp_path):
    con = connect_lake(LakeLocation.local(tmp_path / "wh"), create=True)
    commit(con, [Replace("words", words("2_a_0_1_1", 2, 4, "c1"))])
    bad = pa.table({"no_such_column": [1]})
    with pytest.raises(duckdb.Error):
        commit(con, [Replace("words", words("2_a_0_1_1", 2, 1, "c2"), "take_id = ?", ("2_a_0_1_1",)),
                     Replace("words", bad)])
    assert con.execute("SELECT count(*), min(commit_id) FROM words").fetchone() == (4, "c1")


def _worker(*args: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen([sys.executable, "-m", "tests.warehouse.lake_worker", *args], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def _result(proc: subprocess.Popen) -> dict:
    out, err = proc.communicate(timeout=300)
    assert proc.returncode == 0, err
    return json.loads(out.strip().splitlines()[-1])


@pytest.mark.slow
def test_two_processes_commit_into_one_sqlite_catalog_and_a_reader_never_blocks_them(tmp_path):
    root = str(tmp_path / "wh")
    connect_lake(LakeLocation.local(root), create=True).close()
    reader = _worker("read", root, "8")
    writers = [_worker("write", root, str(spk), "3", "4") for spk in (2, 10)]
    results = [_result(w) for w in writers]
    assert [r["done"] for r in results] == [True, True]
    made = [s for r in results for s in r["snapshots"]]
    assert len(set(made)) == 2 * 3 * 4  # every commit got a snapshot of its own
    seen = _result(reader)
    # a take is replaced whole in one transaction: its row count is always 3 or 7, never a mix
    assert seen["queries"] > 10 and set(seen["counts"]) <= {3, 7}
    con = connect_lake(LakeLocation.local(root))
    rows = con.execute("SELECT speaker_id, count(DISTINCT take_id), count(*) FROM words GROUP BY 1 ORDER BY 1")
    assert rows.fetchall() == [(2, 3, 3 * 7), (10, 3, 3 * 7)]  # last round (3) wrote 7 rows per take
    assert {m for m in snapshots(con).column("commit_message").to_pylist() if m} >= {
        f"writer {s} round {r}" for s in (2, 10) for r in range(4)}
