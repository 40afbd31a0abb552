"""Snapshots of the DuckLake warehouse: time travel in SQL, retraining on the rows an encoder saw, maintenance
that keeps those rows, and a reader session that stays open while the ingest re-ingests a take."""
from __future__ import annotations

import os
import subprocess
import sys
import time
from dataclasses import replace
from pathlib import Path

import duckdb
import pytest

from flows.ingest import run_ingest
from flows.train import run_train
from pipeline.demo.corpus import DemoTake, write_demo_corpus
from warehouse.catalog import query
from warehouse.lake import extension_path
from warehouse.maintenance import maintain
from warehouse.models import find_encoder
from warehouse.store import Warehouse

ROOT = Path(__file__).resolve().parents[2]
# training at snapshots, a reader beside an ingest process, maintenance: seconds each, the slow tier
pytestmark = pytest.mark.slow
TAKES = (DemoTake("2_scott_0_9_9", 2, 8.0, 1), DemoTake("2_scott_0_10_10", 2, 8.0, 2))


def _snapshot_count(wh: Warehouse) -> int:
    return query(wh, "SELECT count(*) AS n FROM ducklake_snapshots('lake')").column("n")[0].as_py()


@pytest.fixture(scope="module")
def history(tmp_path_factory, prefect_harness):
    """Ingest, train; change one take's sources and ingest again; what each step left."""
    root = tmp_path_factory.mktemp("snap")
    write_demo_corpus(root / "src", TAKES)
    assert run_ingest(root / "src", root / "wh", workers=1, quiet=True).count("ok") == 2
    wh = Warehouse(root / "wh")
    first = run_train(root / "wh", kinds=["gesture"], steps=6, quiet=True)["gesture"]
    first_snapshot = find_encoder(wh, "", first).train_snapshot
    old_commit = query(wh, "SELECT commit_id FROM takes WHERE take_id = '2_scott_0_10_10'").column(0)[0].as_py()
    # new content for one take: same name, other seed
    write_demo_corpus(root / "src", (DemoTake("2_scott_0_10_10", 2, 8.0, 7),))
    before = _snapshot_count(wh)
    assert run_ingest(root / "src", root / "wh", workers=1, quiet=True).count("ok") == 1
    return root, wh, first, first_snapshot, old_commit, before


def test_the_encoder_row_names_its_snapshot_and_sql_reads_the_past(history):
    _, wh, first, first_snapshot, old_commit, before = history
    assert isinstance(first_snapshot, int) and first_snapshot < before
    now = query(wh, "SELECT commit_id FROM takes WHERE take_id = '2_scott_0_10_10'").column(0)[0].as_py()
    past = query(wh, "SELECT commit_id FROM takes WHERE take_id = '2_scott_0_10_10'", snapshot=first_snapshot)
    assert now != old_commit and past.column(0)[0].as_py() == old_commit
    messages = query(wh, "SELECT commit_message FROM ducklake_snapshots('lake')").column(0).to_pylist()
    assert any(m and m.startswith(f"ingest 2_scott_0_10_10 {now}") for m in messages)


def test_a_rerun_on_unchanged_sources_makes_no_snapshot(history):
    root, wh, *_ = history
    count = _snapshot_count(wh)
    assert run_ingest(root / "src", root / "wh", workers=1, quiet=True).count("skipped") == 2
    assert _snapshot_count(wh) == count


def test_retraining_at_the_first_snapshot_gives_the_same_encoder_even_after_maintain(history):
    root, wh, first, first_snapshot, *_ = history
    changed = run_train(root / "wh", kinds=["gesture"], steps=6, quiet=True)["gesture"]
    assert changed != first  # the re-ingested take changed the training data
    again = run_train(root / "wh", kinds=["gesture"], steps=6, snapshot=first_snapshot, quiet=True)["gesture"]
    assert again == first
    report = maintain(wh, keep_days=0)
    assert report.expired and first_snapshot not in report.expired
    assert first_snapshot in report.protected
    assert run_train(root / "wh", kinds=["gesture"], steps=6, snapshot=first_snapshot, quiet=True)["gesture"] == first
    with pytest.raises(ValueError, match=f"snapshot {report.expired[0]} is not in the warehouse"):
        run_train(root / "wh", kinds=["gesture"], steps=6, snapshot=report.expired[0], quiet=True)


def test_a_reader_session_stays_open_while_ingest_replaces_a_take(tmp_path, prefect_harness):
    from prefect.settings import PREFECT_API_URL

    takes = tuple(replace(t, duration_s=4.0) for t in TAKES)  # short takes: their length plays no part here
    write_demo_corpus(tmp_path / "src", takes)
    assert run_ingest(tmp_path / "src", tmp_path / "wh", workers=1, quiet=True).count("ok") == 2
    reader = duckdb.connect()  # as a person in the duckdb CLI holds it: attached, read-only, left open
    for ext in ("ducklake", "sqlite_scanner"):
        reader.execute(f"LOAD '{extension_path(ext)}'")
    wh_dir = tmp_path / "wh"
    reader.execute(f"ATTACH 'ducklake:sqlite:{wh_dir}/catalog.sqlite' AS wh (DATA_PATH '{wh_dir}/data/', READ_ONLY)")
    sql = "SELECT commit_id FROM wh.takes WHERE take_id = '2_scott_0_9_9'"
    old = reader.execute(sql).fetchone()[0]
    write_demo_corpus(tmp_path / "src", (DemoTake("2_scott_0_9_9", 2, 4.0, 9),))
    # the session's Prefect test server: the ingest process skips starting a temporary one of its own
    env = {**os.environ, "PYTHONPATH": str(ROOT),
           **({"PREFECT_API_URL": PREFECT_API_URL.value()} if PREFECT_API_URL.value() else {})}
    proc = subprocess.Popen([sys.executable, "-m", "gesturedb.cli", "ingest", str(tmp_path / "src"), "--warehouse",
                             str(wh_dir), "--quiet"], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    answers = set()
    while proc.poll() is None:  # the reader keeps asking while the ingest runs
        answers.add(reader.execute(sql).fetchone()[0])
        assert reader.execute("SELECT count(*) FROM wh.poses WHERE take_id = '2_scott_0_9_9'").fetchone()[0] > 0
        time.sleep(0.02)  # still dozens of reads a second, and the ingest process gets a core of its own
    out, err = proc.communicate()
    assert proc.returncode == 0, err
    new = reader.execute(sql).fetchone()[0]
    assert new != old and answers <= {old, new}


def _files(wh: Warehouse, table: str) -> int:
    return query(wh, f"SELECT count(*) FROM ducklake_list_files('lake', '{table}')").column(0)[0].as_py()


def test_an_ingest_compacts_what_it_wrote_and_maintains_when_asked(tmp_path, prefect_harness):
    takes = (*TAKES, DemoTake("2_scott_0_11_11", 2, 6.0, 3))
    write_demo_corpus(tmp_path / "src", takes)
    assert run_ingest(tmp_path / "src", tmp_path / "wh", workers=2, quiet=True).count("ok") == 3
    wh = Warehouse(tmp_path / "wh")
    # one Parquet file per take was written, and the run's compaction merged them: one per table
    assert _files(wh, "poses") == 1 and _files(wh, "words") == 1
    assert query(wh, "SELECT count(*) FROM poses").column(0)[0].as_py() == sum(
        round(t.duration_s * 60) for t in takes)
    snapshots_before = _snapshot_count(wh)
    # as a scheduled deployment with --maintain-keep-days 0 runs it: a changed take, then maintain
    write_demo_corpus(tmp_path / "src", (DemoTake("2_scott_0_11_11", 2, 6.0, 9),))
    run = run_ingest(tmp_path / "src", tmp_path / "wh", workers=1, quiet=True, maintain_keep_days=0)
    assert run.count("ok") == 1
    # every older snapshot expired but the newest ones (the run's own `runs` row comes after maintain)
    assert _snapshot_count(wh) <= 2 < snapshots_before
    assert _files(wh, "poses") == 1  # the replaced take's rows rewritten away, the rest kept
    assert query(wh, "SELECT count(*) FROM poses").column(0)[0].as_py() == sum(
        round(t.duration_s * 60) for t in takes)
    # the files only expired snapshots used stay on disk for a grace period (a query may still read them)
    on_disk = {p.name for p in (tmp_path / "wh" / "data").rglob("*.parquet")}
    current = set(query(wh, "SELECT data_file FROM ducklake_list_files('lake', 'poses')").column(0).to_pylist())
    assert len(on_disk) > len(current) and {Path(f).name for f in current} <= on_disk
    maintain(wh, keep_days=0, grace_minutes=0)
    kept = {p.name for p in (tmp_path / "wh" / "data" / "main" / "poses").rglob("*.parquet")}
    assert kept == {Path(f).name for f in current}
