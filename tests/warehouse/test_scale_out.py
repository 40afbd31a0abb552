"""Scale-out: the demo corpus through Dask worker processes into a PostgreSQL catalog and S3 data files.

Both servers are real ones started by the session (tests/servers.py); every command runs as a real
`gesturedb` process, as on a machine that shares the warehouse with others.
"""
from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import duckdb
import pytest

# every test here starts servers or worker processes (PostgreSQL, S3, Dask): the slow tier
pytestmark = pytest.mark.slow

REPO = Path(__file__).resolve().parents[2]
TAKES, SECONDS, STEPS = 2, 8.0, 1  # the CLI's smallest demo: 2 takes of 8 s; one training step per encoder


def _env(s3) -> dict[str, str]:
    from prefect.settings import PREFECT_API_URL

    # Idle OpenMP threads sleep instead of spinning: on a busy machine spinning torch threads train several times
    # slower.
    return {"OMP_WAIT_POLICY": "PASSIVE", **os.environ, **s3.env, "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
            "DO_NOT_TRACK": "1",
            "PYTHONPATH": os.pathsep.join(filter(None, [str(REPO), os.environ.get("PYTHONPATH")])),
            **({"PREFECT_API_URL": PREFECT_API_URL.value()} if PREFECT_API_URL.value() else {})}


def _gesturedb(env, *args: str, timeout: float = 400) -> subprocess.CompletedProcess:
    out = subprocess.run([sys.executable, "-m", "gesturedb.cli", *args], capture_output=True, text=True,
                         timeout=timeout, env=env, cwd=REPO)
    assert out.returncode == 0, (args, out.stderr[-3000:])
    assert "Traceback" not in out.stdout + out.stderr
    # e.g. Dask's "Sending large graph": tasks name their encoders by id, they do not carry the models
    assert "UserWarning" not in out.stderr, out.stderr[-3000:]
    return out


def _pg_catalog(uri: str, sql: str) -> list[tuple]:
    """Read DuckLake's own tables in PostgreSQL through the postgres scanner (not through DuckLake)."""
    from warehouse.lake import extension_path

    con = duckdb.connect()
    con.execute(f"LOAD '{extension_path('postgres_scanner')}'")
    con.execute(f"ATTACH '{uri}' AS pg (TYPE postgres, READ_ONLY)")
    return con.execute(sql).fetchall()


def test_demo_on_dask_workers_into_a_postgres_catalog_and_s3_files(tmp_path, prefect_harness, s3_server,
                                                                   postgres_uri, monkeypatch):
    from warehouse.catalog import query
    from warehouse.store import Warehouse

    for name, value in s3_server.env.items():  # this process reads the lake too
        monkeypatch.setenv(name, value)
    env, wh_dir, prefix = _env(s3_server), tmp_path / "wh", "team/lake"
    data = f"s3://{s3_server.bucket}/{prefix}"
    out = _gesturedb(env, "demo", "--warehouse", str(wh_dir), "--catalog", postgres_uri, "--data", data,
                     "--runner", "dask-local:2", "--takes", str(TAKES), "--seconds", str(SECONDS),
                     "--steps", str(STEPS))
    for line in (f"ingest: {TAKES} takes: {TAKES} ok, 0 skipped, 0 failed", "generate: ",
                 "evaluate: speaker 2, split test"):
        assert line in out.stderr

    # The folder holds only the lake file, the demo's sources and its outputs: no catalog, data or models.
    lake = json.loads((wh_dir / "lake.json").read_text())
    assert lake == {"catalog": f"postgres:{postgres_uri}", "files": f"{data}/"}
    assert not (wh_dir / "catalog.sqlite").exists() and not (wh_dir / "data").exists()
    assert not (wh_dir / "models").exists()
    keys = s3_server.keys(prefix)
    parquet = [k for k in keys if k.startswith(f"{prefix}/data/") and k.endswith(".parquet")]
    assert any("/poses/" in k for k in parquet) and any("/gesture_codes/" in k for k in parquet), keys
    # checkpoints of the trained kinds sit beside the data, under models/
    encoders = query(Warehouse(wh_dir), "SELECT kind, checkpoint FROM encoders WHERE checkpoint IS NOT NULL")
    for kind, checkpoint in zip(*(encoders.column(c).to_pylist() for c in ("kind", "checkpoint"))):
        assert f"{prefix}/{checkpoint}" in keys and checkpoint.startswith(f"models/{kind}/")

    # The catalog is PostgreSQL's: DuckLake's snapshot and file tables there, read with another reader.
    snapshots = _pg_catalog(postgres_uri, "SELECT count(*) FROM pg.public.ducklake_snapshot")[0][0]
    pg_files = _pg_catalog(postgres_uri, "SELECT count(*) FROM pg.public.ducklake_data_file")[0][0]
    assert snapshots > TAKES and pg_files > 0

    # Every stage ran from there: rows per take, and the runs table says the Dask cluster made them.
    wh = Warehouse(wh_dir)
    assert query(wh, "SELECT count(*) FROM takes").column(0)[0].as_py() == TAKES
    frames = query(wh, "SELECT sum(n_frames) FROM takes").column(0)[0].as_py()
    assert query(wh, "SELECT count(*) FROM poses").column(0)[0].as_py() == frames
    for table in ("gesture_codes", "phase", "audio_units", "text_context"):
        assert query(wh, f"SELECT count(DISTINCT take_id) FROM {table}").column(0)[0].as_py() == TAKES, table
    runs = {r["flow"]: r["runner"] for r in query(wh, "SELECT flow, runner FROM runs").to_pylist()}
    assert runs["ingest"] == "dask-local:2" and runs["encode"] == "dask-local:2", runs
    assert query(wh, "SELECT count(*) FROM speaker_minutes").column(0)[0].as_py() == 1

    # A second machine: its own folder, the same catalog and bucket; its take lands beside the others and
    # the first folder sees it.
    from pipeline.demo.corpus import DemoTake, write_demo_corpus

    write_demo_corpus(tmp_path / "more", (DemoTake("10_kieks_0_9_9", 10, 4.0, 7),))
    other = tmp_path / "other_machine"
    _gesturedb(env, "ingest", str(tmp_path / "more"), "--warehouse", str(other), "--catalog", postgres_uri,
               "--data", data, "--quiet")
    assert query(wh, "SELECT list(take_id ORDER BY take_id) FROM takes").column(0)[0].as_py() == \
        ["10_kieks_0_9_9", "2_scott_0_1_1", "2_scott_0_9_9"]
    # and that folder now names the lake: a plain command there needs no --catalog or --data
    sql = _gesturedb(env, "sql", "--warehouse", str(other), "--format", "csv",
                     "SELECT count(*) AS n FROM takes")
    assert sql.stdout.split() == ['"n"', "3"]  # pyarrow quotes CSV headers

    # With every source folder gone, the second machine encodes its take's audio from the lake alone.
    shutil.rmtree(tmp_path / "more")
    shutil.rmtree(wh_dir / "demo_corpus")
    _gesturedb(env, "encode", "--warehouse", str(other), "--kind", "audio", "--quiet")
    units = query(wh, "SELECT count(*) FROM audio_units WHERE take_id = '10_kieks_0_9_9'").column(0)[0].as_py()
    assert units and units % 398 == 0  # whole 4 s windows of 398 steps


def test_ingest_on_a_running_dask_scheduler(tmp_path, prefect_harness, s3_server, monkeypatch):
    """--runner dask://HOST:PORT: a scheduler and a worker started as their own processes, as on a cluster."""
    for name, value in s3_server.env.items():
        monkeypatch.setenv(name, value)
    from pipeline.demo.corpus import DemoTake, write_demo_corpus
    from tests.servers import _free_port
    from warehouse.catalog import query
    from warehouse.store import Warehouse

    env, port = _env(s3_server), _free_port()
    scheduler = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1",
                                  "--port", str(port), "--no-dashboard"], env=env, cwd=REPO,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    worker = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", f"tcp://127.0.0.1:{port}",
                               "--nthreads", "1", "--no-dashboard"], env=env, cwd=REPO,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        takes = (DemoTake("2_scott_0_9_9", 2, 5.0, 1), DemoTake("10_kieks_0_9_9", 10, 5.0, 2))
        write_demo_corpus(tmp_path / "src", takes)
        out = _gesturedb(env, "ingest", str(tmp_path / "src"), "--warehouse", str(tmp_path / "wh"),
                         "--data", f"s3://{s3_server.bucket}/dask-run", "--runner", f"dask://127.0.0.1:{port}")
        assert "ingest: 2 takes: 2 ok, 0 skipped, 0 failed" in out.stderr
        wh = Warehouse(tmp_path / "wh")  # catalog.sqlite here, data files on S3
        assert (tmp_path / "wh" / "catalog.sqlite").is_file() and not (tmp_path / "wh" / "data").exists()
        assert query(wh, "SELECT count(*) FROM takes").column(0)[0].as_py() == 2
        assert query(wh, "SELECT runner FROM runs").column(0).to_pylist() == [f"dask://127.0.0.1:{port}"]
        assert any(k.endswith(".parquet") for k in s3_server.keys("dask-run/data/"))
    finally:
        worker.terminate()
        scheduler.terminate()
        worker.wait(timeout=30)
        scheduler.wait(timeout=30)


def test_two_writers_of_one_shared_object_on_postgres_keep_one_copy(tmp_path, postgres_uri):
    """Without a file lock (PostgreSQL catalog), an exclusive change makes the later of two commits conflict."""
    from warehouse.lake import Replace, apply_changes, connect_lake, is_conflict
    from warehouse.location import LakeLocation

    location = LakeLocation(f"postgres:{postgres_uri}", f"{tmp_path}/files/")
    first, second = connect_lake(location, create=True), connect_lake(location)

    def race(exclusive: bool) -> BaseException | None:
        change = [Replace("runs", _run_row(f"r-{exclusive}"), "run_id = ?", (f"r-{exclusive}",), exclusive)]
        first.execute("BEGIN"), second.execute("BEGIN")
        apply_changes(first, change), apply_changes(second, change)  # both DELETEs match nothing yet
        first.execute("COMMIT")
        try:
            second.execute("COMMIT")
        except duckdb.Error as exc:
            return exc
        return None

    # Plain replace: both commits land, and the object is there twice; that is why `exclusive` exists.
    assert race(exclusive=False) is None
    assert first.execute("SELECT count(*) FROM runs WHERE run_id = 'r-False'").fetchone()[0] == 2
    # Exclusive: the second conflicts (with_retry would run it again, and its DELETE then finds the first's).
    exc = race(exclusive=True)
    assert exc is not None and is_conflict(exc), exc
    assert first.execute("SELECT count(*) FROM runs WHERE run_id = 'r-True'").fetchone()[0] == 1


def _run_row(run_id: str):
    from datetime import datetime, timezone

    from warehouse.rows import table_from_rows

    now = datetime.now(timezone.utc)
    return table_from_rows("runs", [{"run_id": run_id, "flow": "test", "started_at": now, "finished_at": now,
                                     "parameters_json": "{}", "runner": "threads:1", "summary": "",
                                     "first_snapshot": 1, "last_snapshot": 1, "snapshots": 1,
                                     "pipeline_version": "test"}])
