"""warehouse.store and warehouse.catalog on DuckLake: whole-take commits, failed and killed commits, schemas,
typed empty tables, a moved folder and two writers at once. Hand-made tables where the store is the point;
real processes (killed with SIGKILL, or two `gesturedb ingest` at once) where crashes and concurrency are."""
from __future__ import annotations

import os
import random
import re
import select
import shutil
import signal
import sqlite3
import subprocess
import sys
import time
from dataclasses import replace
from datetime import datetime, timezone
from pathlib import Path

import duckdb
import pyarrow as pa
import pyarrow.compute as pc
import pytest

from pipeline.demo.corpus import DemoTake, write_demo_corpus
from schemas import TABLES, table_spec
from warehouse.catalog import build_catalog, connect, query
from warehouse.views import CATALOG_TABLES, VIEWS
from warehouse.lake import extension_path
from warehouse.store import PER_TAKE_TABLES, Warehouse

ROOT = Path(__file__).resolve().parents[2]
ENV = {**os.environ, "PREFECT_SERVER_ANALYTICS_ENABLED": "false", "DO_NOT_TRACK": "1",
       "PYTHONPATH": os.pathsep.join(filter(None, [str(ROOT), os.environ.get("PYTHONPATH")]))}
SCOTT, KIEKS = "2_scott_0_1_1", "10_kieks_0_1_1"


def _rows(table, rows):
    spec = table_spec(table)
    full = [{n: r.get(n) for n in spec.column_names} for r in rows]
    return pa.Table.from_pylist(full, schema=spec.schema)


def _take_tables(take_id, commit_id, n_words, annotated=False):
    now = datetime.now(timezone.utc)
    tables = {
        "takes": _rows("takes", [{"take_id": take_id, "commit_id": commit_id, "n_frames": 10, "fps": 60,
                                  "duration_s": 1.0, "ingested_at": now, "speaker_name": "scott"}]),
        "words": _rows("words", [{"take_id": take_id, "word_index": i, "word": f"w{i}", "start_s": i * 0.1,
                                  "end_s": i * 0.1 + 0.05, "commit_id": commit_id} for i in range(n_words)]),
        "splits": _rows("splits", [{"take_id": take_id, "split": "train", "start_s": 0.0, "end_s": 1.0,
                                    "split_rule": "beat", "commit_id": commit_id}]),
    }
    if annotated:
        tables["annotations"] = _rows("annotations", [{"take_id": take_id, "kind": "semantic", "label_index": 0,
                                                       "label": "deictic", "start_s": 0.0, "end_s": 0.5,
                                                       "commit_id": commit_id}])
    return tables


def _count(wh, sql):
    return query(wh, sql).column(0)[0].as_py()


def _snapshots(wh) -> dict[int, str | None]:
    """snapshot id -> commit message, every snapshot of the lake."""
    rows = query(wh, "SELECT snapshot_id, commit_message FROM ducklake_snapshots('lake') ORDER BY 1").to_pylist()
    return {r["snapshot_id"]: r["commit_message"] for r in rows}


def _torn_takes(wh) -> list[str]:
    """Every breach of 'a take is whole or absent' ([] when there is none): rows of a take without its takes
    row, a takes row without poses/words/splits/audio rows, rows of another commit than the takes row names,
    poses that are not n_frames long, or a take stored twice."""
    con = connect(wh)
    try:
        takes = {t: (c, n) for t, c, n in con.sql("SELECT take_id, commit_id, n_frames FROM takes").fetchall()}
        problems = [] if len(takes) == con.sql("SELECT count(*) FROM takes").fetchone()[0] else ["takes rows twice"]
        for table in ("poses", "words", "splits", "audio", "annotations"):
            seen = {t: (commits, n) for t, commits, n in con.sql(
                f"SELECT take_id, list(DISTINCT commit_id ORDER BY commit_id), count(*) FROM {table} GROUP BY 1"
            ).fetchall()}
            problems += [f"{table} rows of {t}, which has no takes row" for t in sorted(set(seen) - set(takes))]
            for t, (commit, n_frames) in sorted(takes.items()):
                if t not in seen:
                    if table != "annotations":  # the one table a whole take may lack (BEAT has unlabelled takes)
                        problems.append(f"{t}: takes row of {commit} but no {table} rows")
                elif seen[t][0] != [commit]:
                    problems.append(f"{t}: takes row of {commit} but {table} rows of {seen[t][0]}")
                elif table == "poses" and seen[t][1] != n_frames:
                    problems.append(f"{t}: {seen[t][1]} poses rows, takes says {n_frames} frames")
        return problems
    finally:
        con.close()


def _contents(wh, table) -> list[dict]:
    """A table's rows in a stable order, without timestamps (when a commit ran); skeletons only those a take
    uses."""
    spec = TABLES[table]
    drop = {n for n, t, _ in spec.columns if pa.types.is_timestamp(t)}
    cols = ", ".join(f'"{c}"' for c in [*spec.column_names, spec.partition] if c and c not in drop)
    where = " WHERE skeleton_id IN (SELECT skeleton_id FROM takes)" if table == "skeletons" else ""
    return query(wh, f'SELECT {cols} FROM "{table}"{where} ORDER BY ALL').to_pylist()


@pytest.mark.slow
def test_commit_replaces_a_take_whole_and_adds_no_duplicates(tmp_path):
    wh = Warehouse(tmp_path / "wh")
    first = wh.commit_take(2, SCOTT, "aaaa", _take_tables(SCOTT, "aaaa", 5, annotated=True))
    wh.commit_take(10, KIEKS, "bbbb", _take_tables(KIEKS, "bbbb", 3))
    codes = _rows("gesture_codes", [{"take_id": SCOTT, "code_index": i, "start_frame": 8 * i, "code": 7,
                                     "encoder_id": "vq-test", "take_commit_id": "aaaa"} for i in range(2)])
    wh.commit_derived(2, SCOTT, "vq-test", {"gesture_codes": codes})
    build_catalog(wh)
    assert _count(wh, "SELECT count(*) FROM words") == 8
    wh.commit_take(2, SCOTT, "aaaa", _take_tables(SCOTT, "aaaa", 5, annotated=True))  # same again
    assert _count(wh, "SELECT count(*) FROM words") == 8
    assert _count(wh, "SELECT count(*) FROM (SELECT take_id, word_index FROM words GROUP BY ALL HAVING count(*) > 1)") == 0
    assert _count(wh, "SELECT count(*) FROM gesture_codes") == 2  # made from this very commit: kept
    changed = wh.commit_take(2, SCOTT, "cccc", _take_tables(SCOTT, "cccc", 7))  # changed source, now unlabelled
    assert query(wh, f"SELECT count(*) AS n, min(commit_id) AS lo, max(commit_id) AS hi FROM words "
                     f"WHERE take_id = '{SCOTT}'").to_pylist() == [{"n": 7, "lo": "cccc", "hi": "cccc"}]
    assert _count(wh, "SELECT count(*) FROM words") == 10
    for table in PER_TAKE_TABLES:  # nothing of the old commit is left anywhere, the other take is untouched
        assert _count(wh, f"SELECT count(*) FROM {table} WHERE take_id = '{SCOTT}' AND commit_id <> 'cccc'") == 0
    assert _count(wh, f"SELECT count(*) FROM annotations WHERE take_id = '{SCOTT}'") == 0
    assert _count(wh, "SELECT count(*) FROM gesture_codes") == 0  # codes of commit aaaa went with it
    assert _count(wh, "SELECT count(*) FROM takes") == 2
    assert query(wh, "SELECT speaker_id FROM takes ORDER BY 1").column(0).to_pylist() == [2, 10]
    assert query(wh, f"SELECT commit_id FROM words WHERE take_id = '{KIEKS}'").column(0).to_pylist() == ["bbbb"] * 3
    # Each take commit is one snapshot that says what it was, and the state before it still reads.
    messages = _snapshots(wh)
    assert messages[first] == f"ingest {SCOTT} aaaa" and messages[changed] == f"ingest {SCOTT} cccc"
    assert _count(wh, f"SELECT count(*) FROM words AT (VERSION => {changed - 1}) WHERE take_id = '{SCOTT}'") == 5
    assert _count(wh, f"SELECT count(*) FROM annotations AT (VERSION => {first})") == 1
    assert _count(wh, f"SELECT count(*) FROM takes AT (VERSION => {first})") == 1


def _skeleton_rows(skeleton_id, take_id, reference):
    """A two-joint skeleton whose reference frame is `reference` (3 channels on each joint)."""
    return _rows("skeletons", [{"skeleton_id": skeleton_id, "joint_index": j, "joint": name, "parent_index": j - 1,
                                "offset": [0.0, float(j), 0.0], "channels": ["Zrotation", "Xrotation", "Yrotation"],
                                "channel_start": 3 * j, "reference_values": reference[3 * j: 3 * j + 3],
                                "frame_time": 1 / 120, "source_take_id": take_id}
                               for j, name in enumerate(("Hips", "Spine"))])


@pytest.mark.slow
def test_a_skeletons_reference_frame_does_not_depend_on_ingest_order(tmp_path):
    # Two takes share one hierarchy but would give different reference frames; whichever order they are
    # committed in, the stored frame is the smallest take id's (2_scott_0_1_1 < 2_scott_0_2_2).
    takes = {"2_scott_0_1_1": [1.0, 2.0, 3.0, 4.0, 5.0, 6.0], "2_scott_0_2_2": [9.0] * 6}
    stored = []
    for order in (sorted(takes), sorted(takes, reverse=True)):
        wh = Warehouse(tmp_path / "-".join(order))
        for take_id in order:
            wh.commit_take(2, take_id, "c" + take_id[-1], _take_tables(take_id, "c" + take_id[-1], 1),
                           ("sk1", _skeleton_rows("sk1", take_id, takes[take_id])))
        stored.append(query(wh, "SELECT joint_index, reference_values, source_take_id FROM skeletons "
                                "ORDER BY joint_index").to_pylist())
    assert stored[0] == stored[1] == [
        {"joint_index": 0, "reference_values": [1.0, 2.0, 3.0], "source_take_id": "2_scott_0_1_1"},
        {"joint_index": 1, "reference_values": [4.0, 5.0, 6.0], "source_take_id": "2_scott_0_1_1"}]
    # that take's sources change: its new reference frame replaces the old one (the other take's never does)
    wh.commit_take(2, "2_scott_0_1_1", "d1", _take_tables("2_scott_0_1_1", "d1", 1),
                   ("sk1", _skeleton_rows("sk1", "2_scott_0_1_1", [7.0] * 6)))
    assert query(wh, "SELECT DISTINCT reference_values FROM skeletons").column(0).to_pylist() == [[7.0] * 3]


@pytest.mark.slow
def test_a_commit_that_fails_midway_changes_nothing(tmp_path):
    wh = Warehouse(tmp_path / "wh")
    wh.commit_take(2, SCOTT, "old1", _take_tables(SCOTT, "old1", 4))
    build_catalog(wh)
    snapshots = _snapshots(wh)
    # The commit replaces takes, splits, poses, audio and words before it reaches annotations; a file where
    # DuckLake puts annotations' data folder makes that last write fail, inside the transaction.
    assert (wh.root / "data" / "main" / "words").is_dir()
    blocker = wh.root / "data" / "main" / "annotations"
    blocker.write_text("not a folder")
    with pytest.raises(duckdb.Error, match="annotations"):
        wh.commit_take(2, SCOTT, "new2", _take_tables(SCOTT, "new2", 9, annotated=True))
    assert query(wh, "SELECT count(*) AS n, min(commit_id) AS c FROM words").to_pylist() == [{"n": 4, "c": "old1"}]
    assert query(wh, "SELECT commit_id FROM takes").column(0).to_pylist() == ["old1"]
    assert _count(wh, "SELECT count(*) FROM annotations") == 0
    assert _snapshots(wh) == snapshots  # no snapshot was made
    blocker.unlink()  # the same commit goes through once the disk takes it
    wh.commit_take(2, SCOTT, "new2", _take_tables(SCOTT, "new2", 9, annotated=True))
    assert query(wh, "SELECT count(*) AS n, min(commit_id) AS c FROM words").to_pylist() == [{"n": 9, "c": "new2"}]
    assert _count(wh, "SELECT count(*) FROM annotations WHERE commit_id = 'new2'") == 1


# Two sets of sources for the same five take names: the worker commits A, then B, then A, ... over the top.
KILL_TAKES = (DemoTake("2_scott_0_9_9", 2, 2.0, 11), DemoTake("2_scott_0_10_10", 2, 2.0, 12),
              DemoTake("2_scott_0_11_11", 2, 2.0, 13), DemoTake("10_kieks_0_9_9", 10, 2.0, 14),
              DemoTake("10_kieks_0_10_10", 10, 2.0, 15))
KILLS, MAX_KILLS = 3, 10  # at least 3; more until one of them has landed inside a commit


def _uncommitted_files(wh) -> set[str]:
    """Parquet files under data/ that no snapshot of the catalog names: a transaction wrote them, then never
    committed (DuckLake's own catalog tables, read with sqlite3)."""
    db = sqlite3.connect(f"file:{wh.catalog_path}?mode=ro", uri=True)
    try:
        known = {Path(p).name for (p,) in db.execute("SELECT path FROM ducklake_data_file UNION ALL "
                                                     "SELECT path FROM ducklake_delete_file")}
    finally:
        db.close()
    return {p.name for p in (wh.root / "data").rglob("*.parquet")} - known


def _wait_for_lines(proc: subprocess.Popen, n: int, timeout: float) -> None:
    """Read the process's stdout until it has printed n lines (each one a finished commit)."""
    fd, seen, end = proc.stdout.fileno(), b"", time.monotonic() + timeout
    while seen.count(b"\n") < n:
        ready, _, _ = select.select([fd], [], [], max(0.0, end - time.monotonic()))
        chunk = os.read(fd, 4096) if ready else b""
        if not chunk:
            raise AssertionError(f"worker printed {seen!r} then stopped (exit {proc.poll()}) or timed out")
        seen += chunk


@pytest.mark.slow
def test_killed_commits_leave_only_whole_takes_and_a_rerun_completes_the_warehouse(tmp_path, prefect_harness):
    from flows.ingest import run_ingest

    write_demo_corpus(tmp_path / "a", KILL_TAKES)
    write_demo_corpus(tmp_path / "b", tuple(replace(t, duration_s=2.5, seed=t.seed + 100) for t in KILL_TAKES))
    wh = Warehouse(tmp_path / "wh")
    build_catalog(wh)  # as an ingest run does first
    seed = random.randrange(2 ** 32)
    rng = random.Random(seed)
    k, inside_a_commit = 0, 0
    while k < KILLS or (not inside_a_commit and k < MAX_KILLS):
        uncommitted = _uncommitted_files(wh)
        with open(tmp_path / f"worker{k}.err", "wb") as err:
            proc = subprocess.Popen([sys.executable, "-m", "tests.warehouse.ingest_worker", str(wh.root), str(k),
                                     str(tmp_path / "a"), str(tmp_path / "b")], cwd=ROOT, env=ENV,
                                    stdout=subprocess.PIPE, stderr=err)
            try:
                _wait_for_lines(proc, rng.randint(1, 3), timeout=90)
                time.sleep(rng.uniform(0.0, 0.4))  # a commit takes ~0.3 s: this lands inside one, or between
            finally:
                proc.kill()
                proc.wait(timeout=30)
                proc.stdout.close()
        assert proc.returncode == -signal.SIGKILL, (seed, (tmp_path / f"worker{k}.err").read_text())
        assert _torn_takes(wh) == [], f"after kill {k} (seed {seed})"
        inside_a_commit += len(_uncommitted_files(wh) - uncommitted) > 0  # it had written files, not committed
        k += 1
    assert inside_a_commit, f"none of {k} kills landed inside a commit (seed {seed})"
    committed = wh.committed_commits()
    assert committed, seed

    rerun = run_ingest(tmp_path / "a", wh.root, workers=2, quiet=True)
    clean = Warehouse(tmp_path / "clean")
    first = run_ingest(tmp_path / "a", clean.root, workers=2, quiet=True)
    assert first.count("ok") == len(KILL_TAKES), first.line
    want = clean.committed_commits()
    redo = sorted(t for t in want if committed.get(t) != want[t])  # missing, or holding B's sources
    assert rerun.count("failed") == 0, rerun.line
    assert [o.take_id for o in rerun.outcomes if o.status == "ok"] == redo, seed
    assert [o.take_id for o in rerun.outcomes if o.status == "skipped"] == sorted(set(want) - set(redo)), seed
    assert _torn_takes(wh) == []
    for table in (*PER_TAKE_TABLES, "skeletons"):
        got, expected = _contents(wh, table), _contents(clean, table)
        assert len(got) == len(expected) > 0 and got == expected, (table, seed)


@pytest.mark.slow
def test_commit_refuses_a_table_that_does_not_match_its_schema(tmp_path):
    wh = Warehouse(tmp_path / "wh")
    tables = _take_tables(SCOTT, "x", 1)
    tables["words"] = tables["words"].drop_columns(["end_s"])
    with pytest.raises(ValueError, match="words"):
        wh.commit_take(2, SCOTT, "x", tables)
    assert not wh.exists() and not (tmp_path / "wh").exists()  # refused before the lake was even created
    wh.commit_take(2, SCOTT, "good", _take_tables(SCOTT, "good", 3))
    build_catalog(wh)
    snapshots = _snapshots(wh)
    tables = _take_tables(SCOTT, "bad", 5)
    words = tables["words"]
    i = words.schema.get_field_index("word_index")
    tables["words"] = words.set_column(i, "word_index", pc.cast(words.column(i), pa.int64()))  # INTEGER -> BIGINT
    with pytest.raises(ValueError, match="words"):
        wh.commit_take(2, SCOTT, "bad", tables)
    with pytest.raises(ValueError, match="takes row"):
        wh.commit_take(2, SCOTT, "bad", {"words": _take_tables(SCOTT, "bad", 5)["words"]})
    assert query(wh, "SELECT count(*) AS n, min(commit_id) AS c FROM words").to_pylist() == [{"n": 3, "c": "good"}]
    assert _snapshots(wh) == snapshots


# DuckDB's name for each Arrow type the schemas use, written out here rather than asked of either library.
_DUCKDB_TYPES = {pa.string(): "VARCHAR", pa.binary(): "BLOB", pa.bool_(): "BOOLEAN", pa.int8(): "TINYINT", pa.int16(): "SMALLINT",
                 pa.int32(): "INTEGER", pa.int64(): "BIGINT", pa.float32(): "FLOAT", pa.float64(): "DOUBLE",
                 pa.timestamp("us", tz="UTC"): "TIMESTAMP WITH TIME ZONE"}


def _duckdb_type(t: pa.DataType) -> str:
    # DuckLake has no fixed-size arrays: FLOAT[135] in the schema is FLOAT[] in the lake (the store checks sizes)
    if pa.types.is_fixed_size_list(t) or pa.types.is_list(t):
        return f"{_duckdb_type(t.value_type)}[]"
    return _DUCKDB_TYPES[t]


@pytest.mark.slow
def test_empty_tables_have_typed_views(tmp_path):
    wh = Warehouse(tmp_path / "wh")
    build_catalog(wh)  # a new lake: tables, docs, views and schema_versions, not one row of data
    snapshots = _snapshots(wh)
    con = connect(wh)
    for name, spec in TABLES.items():
        # Every table has the schema's columns, in order, each with the schema's type; the partition column last.
        expected = [(n, _duckdb_type(t)) for n, t, _ in spec.columns] + ([(spec.partition, "INTEGER")]
                                                                          if spec.partition else [])
        described = [(row[0], row[1]) for row in con.sql(f"DESCRIBE {name}").fetchall()]
        assert described == expected, name
        # no data, but the one row that exclusive commits bump (it starts at 0)
        assert con.sql(f"SELECT count(*) FROM {name}").fetchall() == [(int(name == "commit_lock"),)], name
        comment = con.execute("SELECT comment FROM duckdb_tables() WHERE database_name = 'lake' AND table_name = ?",
                              [name]).fetchone()[0]
        assert comment == f"{spec.doc} (schema v{spec.version})", name
        # every column documented, the partition key too (DuckDB has no comments on a view's columns)
        undocumented = con.execute("SELECT column_name FROM duckdb_columns() WHERE database_name = 'lake' AND "
                                   "table_name = ? AND coalesce(comment, '') = ''", [name]).fetchall()
        assert undocumented == [], (name, undocumented)
    # and by hand, for the column the encoders read: 15 joints x 3 x 3 float32 per frame, a plain list here
    assert dict((r[0], r[1]) for r in con.sql("DESCRIBE poses").fetchall())["rotmat"] == "FLOAT[]"
    for view in VIEWS:  # every ready view runs on the empty lake, every column typed
        assert con.sql(f"SELECT count(*) FROM {view}").fetchall() == [(0,)], view
        types = [r[1] for r in con.sql(f"DESCRIBE {view}").fetchall()]
        assert types and '"NULL"' not in types and "NULL" not in types, (view, types)
    # every column of every view, as DuckDB describes it, has exactly one non-empty doc in column_docs, and
    # column_docs names no column a view does not have; the catalog's own tables are commented too
    described = {(r[0], r[1]) for r in con.sql(
        "SELECT table_name, column_name FROM duckdb_columns() WHERE database_name = 'lake' AND table_name IN "
        f"({', '.join(repr(v) for v in VIEWS)})").fetchall()}
    documented = con.sql("SELECT object_name, column_name, doc FROM column_docs WHERE kind = 'view'").fetchall()
    assert {(o, c) for o, c, _ in documented} == described
    assert len(documented) == len(described) and all(d for _, _, d in documented), documented
    assert ("split_minutes", "speaker_id") in described
    for name in CATALOG_TABLES:
        undocumented = con.execute("SELECT column_name FROM duckdb_columns() WHERE database_name = 'lake' AND "
                                   "table_name = ? AND coalesce(comment, '') = ''", [name]).fetchall()
        assert undocumented == [], (name, undocumented)
    view_docs = dict(con.sql("SELECT view_name, comment FROM duckdb_views() WHERE database_name = 'lake'").fetchall())
    assert all(view_docs[v].startswith(VIEWS[v].doc) for v in VIEWS), view_docs
    assert con.sql("SELECT n FROM commit_lock").fetchall() == [(0,)]
    versions = dict(con.sql("SELECT table_name, version FROM schema_versions").fetchall())
    assert versions == {n: s.version for n, s in TABLES.items()}
    con.close()
    build_catalog(wh)  # current already: no second set of catalog objects, no snapshot
    assert _snapshots(wh) == snapshots


@pytest.mark.slow
def test_catalog_still_works_after_the_warehouse_folder_moves(tmp_path):
    wh = Warehouse(tmp_path / "wh")
    wh.commit_take(2, SCOTT, "a", _take_tables(SCOTT, "a", 3))
    build_catalog(wh)
    wh.close()
    shutil.move(str(tmp_path / "wh"), str(tmp_path / "moved"))
    assert not (tmp_path / "wh").exists()
    moved = Warehouse(tmp_path / "moved")
    assert _count(moved, "SELECT count(*) FROM words") == 3
    assert query(moved, "SELECT takes, minutes FROM split_minutes").to_pylist() == [{"takes": 1, "minutes": 0.017}]
    moved.commit_take(2, SCOTT, "b", _take_tables(SCOTT, "b", 4))  # and it takes new commits where it is now
    moved.close()
    assert query(moved, "SELECT count(*) AS n, min(commit_id) AS c FROM words").to_pylist() == [{"n": 4, "c": "b"}]
    # Plain DuckDB needs nothing of ours: the two extensions (from their wheels: no network here) and an ATTACH.
    new = tmp_path / "moved"
    code = "\n".join([
        "import duckdb",
        "con = duckdb.connect()",
        f"con.execute(\"LOAD '{extension_path('ducklake')}'\")",
        f"con.execute(\"LOAD '{extension_path('sqlite_scanner')}'\")",
        f"con.execute(\"ATTACH 'ducklake:sqlite:{new}/catalog.sqlite' AS wh "
        f"(DATA_PATH '{new}/data/', OVERRIDE_DATA_PATH TRUE)\")",
        "print(con.sql('SELECT count(*), min(commit_id) FROM wh.words').fetchone())",
        "print(con.sql('SELECT sum(takes) FROM wh.split_minutes').fetchone())",
        "print(con.sql('SELECT count(*) FROM wh.words AT (VERSION => 3)').fetchone())",
    ])
    out = subprocess.run([sys.executable, "-c", code], cwd=tmp_path, capture_output=True, text=True, timeout=60)
    assert out.stdout.split("\n")[:3] == ["(4, 'b')", "(1,)", "(3,)"], out.stdout + out.stderr


_INGEST_SNAPSHOT = re.compile(r"ingest (\d+)_\S+ [0-9a-f]+")  # one take (--commit-takes 1): its id and commit


def _speakers_in_commit_order(catalog: Path) -> list[int]:
    """The speaker of each one-take ingest snapshot so far, read from the SQLite catalog as a bystander."""
    try:
        con = sqlite3.connect(f"file:{catalog}?mode=ro", uri=True, timeout=0.2)
        try:
            rows = con.execute("SELECT commit_message FROM ducklake_snapshot_changes ORDER BY snapshot_id").fetchall()
        finally:
            con.close()
    except sqlite3.Error:  # not created yet, or mid-creation
        return []
    return [int(m.group(1)) for (msg,) in rows if msg and (m := _INGEST_SNAPSHOT.fullmatch(msg))]


def _make_commits_interleave(procs: dict[int, subprocess.Popen], catalog: Path, timeout: float = 150.0) -> None:
    """Pause (SIGSTOP) the process that committed last until the other one commits, until the commit order
    changes hands twice, whatever the two start-up times are. A process paused for long may hold the catalog's
    write lock, so it is let go a moment now and then."""
    paused, paused_at, deadline = None, 0.0, time.monotonic() + timeout
    try:
        while time.monotonic() < deadline and any(p.poll() is None for p in procs.values()):
            order = _speakers_in_commit_order(catalog)
            if sum(a != b for a, b in zip(order, order[1:])) >= 2:
                return
            last = order[-1] if order else None
            if last is not None and paused != last:
                if paused is not None:
                    os.kill(procs[paused].pid, signal.SIGCONT)
                os.kill(procs[last].pid, signal.SIGSTOP)
                paused, paused_at = last, time.monotonic()
            elif paused is not None and time.monotonic() - paused_at > 2.0:
                os.kill(procs[paused].pid, signal.SIGCONT)
                time.sleep(0.05)
                paused = None
            time.sleep(0.01)
    finally:
        if paused is not None:
            os.kill(procs[paused].pid, signal.SIGCONT)


@pytest.mark.slow
def test_two_processes_ingest_different_speakers_into_one_warehouse_at_once(tmp_path, prefect_harness):
    from prefect.settings import PREFECT_API_URL

    # both clients of the session's Prefect test server: neither starts a temporary one of its own
    api = {"PREFECT_API_URL": PREFECT_API_URL.value()} if PREFECT_API_URL.value() else {}
    takes = tuple(DemoTake(f"{spk}_{name}_0_{i}_{i}", spk, 2.0, spk * 100 + i)
                  for spk, name in ((2, "scott"), (10, "kieks")) for i in range(9, 25))
    write_demo_corpus(tmp_path / "src", takes)
    wh = Warehouse(tmp_path / "wh")  # absent: both processes create it, too
    procs = {spk: subprocess.Popen(
        [sys.executable, "-m", "gesturedb.cli", "ingest", str(tmp_path / "src"), "--warehouse", str(wh.root),
         "--speakers", str(spk), "--workers", "1", "--commit-takes", "1"], cwd=ROOT, stdout=subprocess.DEVNULL,
        stderr=(tmp_path / f"err-{spk}.txt").open("w"),  # a file, not a pipe nobody reads while they run
        env={**ENV, "PREFECT_HOME": str(tmp_path / f"prefect-{spk}"), **api}) for spk in (2, 10)}
    # One process may start seconds before the other and finish alone: pausing the one ahead makes them overlap
    _make_commits_interleave(procs, wh.catalog_path)
    for spk, proc in procs.items():
        proc.wait(timeout=180)
        err = (tmp_path / f"err-{spk}.txt").read_text()
        assert proc.returncode == 0, err
        assert "ingest: 16 takes: 16 ok, 0 skipped, 0 failed" in err, err
    assert query(wh, "SELECT speaker_id, count(*) AS n, count(DISTINCT take_id) AS takes FROM takes "
                     "GROUP BY 1 ORDER BY 1").to_pylist() == [{"speaker_id": 2, "n": 16, "takes": 16},
                                                              {"speaker_id": 10, "n": 16, "takes": 16}]
    assert _torn_takes(wh) == []
    assert query(wh, "SELECT speaker_id, count(*) AS n FROM skeletons GROUP BY 1 ORDER BY 1").to_pylist() == [
        {"speaker_id": 2, "n": 75}, {"speaker_id": 10, "n": 75}]  # one skeleton each, stored once
    # Every take is a snapshot of its own (--commit-takes 1), and the two processes' commits interleave: they
    # ran at once.
    ingests = [m for m in _snapshots(wh).values() if m and _INGEST_SNAPSHOT.fullmatch(m)]
    assert sorted(m.split()[1] for m in ingests) == sorted(t.take_id for t in takes)
    order = [int(_INGEST_SNAPSHOT.fullmatch(m).group(1)) for m in ingests]
    assert sum(a != b for a, b in zip(order, order[1:])) >= 2, order


@pytest.mark.slow
def test_errors_are_appended_never_rewritten(tmp_path):
    from warehouse.rows import error_table

    wh = Warehouse(tmp_path / "wh")
    row = {"take_id": "2_scott_0_1_1", "file": "x.bvh", "stage": "bvh", "error_class": "BvhError",
           "message": "bad", "severity": "error", "attempt_commit_id": "a", "pipeline_version": "1",
           "at": datetime.now(timezone.utc)}
    wh.record_errors(2, "2_scott_0_1_1", error_table([row]))
    wh.record_errors(2, "2_scott_0_1_1", error_table([row]))
    build_catalog(wh)
    assert _count(wh, "SELECT count(*) FROM ingest_errors") == 2
    assert _count(wh, "SELECT sum(events) FROM error_summary") == 2
