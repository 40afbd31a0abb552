"""The warehouse as a DuckLake: Parquet data files plus a catalog database, with snapshots and ACID commits.

A lake is a catalog (SQLite file by default, or PostgreSQL) and a data path (a local folder, or S3). Every
table of `schemas/tables.py` is a DuckLake table; a commit writes all of one take's (or one encoder's)
rows in one transaction, retried when another process committed first. Readers never block writers:
each query sees the newest snapshot, or the one it names (`AT (VERSION => n)`).

DuckDB extensions come from their PyPI wheels (`duckdb-extension-*`), never from the network.
"""
from __future__ import annotations

import fcntl
import importlib.util
import json
import os
import random
import time
from collections.abc import Callable
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import TypeVar

import duckdb
import pyarrow as pa

from schemas import TABLES, TableSpec
from warehouse.bulk_files import add_files, local_data_path, remove_files, table_folder, wants_files
from warehouse.location import LakeLocation, S3Settings

ALIAS = "lake"  # the name the lake is attached under in every connection
EXTENSIONS = {"ducklake": "duckdb_extension_ducklake", "sqlite_scanner": "duckdb_extension_sqlite_scanner",
              "httpfs": "duckdb_extension_httpfs", "postgres_scanner": "duckdb_extension_postgres_scanner"}
_COMMIT_RETRIES = 20
_SQLITE_BUSY_MS = 5000
T = TypeVar("T")


def extension_path(name: str) -> Path:
    """The extension binary inside its installed wheel, for the running duckdb version."""
    module = EXTENSIONS[name]
    spec = importlib.util.find_spec(module)
    if spec is None or spec.origin is None:
        raise RuntimeError(f"DuckDB extension {name} is not installed: pip install {module.replace('_', '-')}")
    version = duckdb.__version__
    path = Path(spec.origin).parent / "extensions" / f"v{version}" / f"{name}.duckdb_extension"
    if not path.is_file():
        found = sorted(p.name for p in (Path(spec.origin).parent / "extensions").glob("v*"))
        raise RuntimeError(f"{module} has no build for duckdb {version} (it has {', '.join(found) or 'none'}); "
                           f"install the duckdb version the extension wheels are built for")
    return path


def table_ref(table: str, snapshot: int | None = None, alias: str = "") -> str:
    """A lake table, qualified so that cursors (which have no USE) find it too; as it was at `snapshot` if given."""
    ref = f'{ALIAS}."{table}" {alias}'.rstrip()
    return ref if snapshot is None else f"{ref} AT (VERSION => {int(snapshot)})"


# DuckDB checks an extension file's signature on every LOAD by hashing the whole file (35 MB each: about 0.17 s of
# CPU), and every connection is a database of its own that loads its extensions again. A file that a LOAD of
# this process has checked is loaded unchecked afterwards (13 ms). Allowing unsigned files on those later
# connections gives SQL run there no power it lacks: it can already read and write every file this user can.
_CHECKED: set[Path] = set()


def extension_connection(names: tuple[str, ...]) -> duckdb.DuckDBPyConnection:
    """A new DuckDB connection with each extension of `names` loaded from its wheel (nothing is downloaded); a
    file's signature is checked by its first load in this process."""
    paths = [extension_path(name) for name in names]
    checked = all(p in _CHECKED for p in paths)
    con = duckdb.connect(config={"allow_unsigned_extensions": "true"} if checked else {})
    for path in paths:
        con.execute(f"LOAD '{path}'")
    _CHECKED.update(paths)
    return con


def _sql_type(t: pa.DataType) -> str:
    """DuckDB type of an Arrow type; DuckLake has no fixed-size arrays, so those become plain lists."""
    if pa.types.is_fixed_size_list(t) or pa.types.is_list(t):
        return f"{_sql_type(t.value_type)}[]"
    if pa.types.is_timestamp(t):
        return "TIMESTAMPTZ" if t.tz else "TIMESTAMP"
    simple = {pa.string(): "VARCHAR", pa.binary(): "BLOB", pa.bool_(): "BOOLEAN", pa.int8(): "TINYINT", pa.int16(): "SMALLINT",
              pa.int32(): "INTEGER", pa.int64(): "BIGINT", pa.float32(): "FLOAT", pa.float64(): "DOUBLE"}
    return simple[t]


def table_ddl(spec: TableSpec) -> str:
    """CREATE TABLE of one spec inside the lake; the partition key is a real column here."""
    cols = [f'"{n}" {_sql_type(t)}' for n, t, _ in spec.columns]
    if spec.partition:
        cols.append(f'"{spec.partition}" INTEGER')
    return f'CREATE TABLE IF NOT EXISTS {ALIAS}."{spec.name}" ({", ".join(cols)})'


def connect_lake(location: LakeLocation, create: bool = False, read_only: bool = False, snapshot: int | None = None,
                 at: str | None = None) -> duckdb.DuckDBPyConnection:
    """A DuckDB connection with the lake attached as `lake` (and USEd); `create` makes its tables.

    `snapshot` (id) or `at` (timestamp) attach the lake as it was then (read-only).
    """
    con = extension_connection(location.extensions)
    if location.sqlite_file is not None:
        location.sqlite_file.parent.mkdir(parents=True, exist_ok=True)
    if location.is_local:
        Path(location.data_path).mkdir(parents=True, exist_ok=True)
    else:
        con.execute(S3Settings.from_env().duckdb_secret())
    options = f"DATA_PATH '{location.data_path}'"
    if location.is_local:
        options += ", OVERRIDE_DATA_PATH TRUE"  # the folder may have moved: its files are relative to it
    if snapshot is not None:
        options += f", SNAPSHOT_VERSION {int(snapshot)}"
    elif at is not None:
        options += f", SNAPSHOT_TIME '{str(at).replace(chr(39), '')}'"
    if read_only or snapshot is not None or at is not None:
        options += ", READ_ONLY"
    if location.sqlite_file is not None:
        # WAL lets readers go on while one process writes; the busy timeout queues writers instead of failing
        options += f", META_JOURNAL_MODE 'WAL', META_BUSY_TIMEOUT {_SQLITE_BUSY_MS}"
    # Two processes creating one new lake at once: the loser's SQLite init fails "database is locked"; again
    with_retry(lambda: con.execute(f"ATTACH 'ducklake:{location.catalog}' AS {ALIAS} ({options})"))
    if create:
        with_retry(lambda: _create_tables(con))
    con.execute(f"USE {ALIAS}")
    return con


def ensure_tables(con: duckdb.DuckDBPyConnection) -> None:
    """Create missing tables and add the columns a newer schema version has (older snapshots still read).

    Runs inside the caller's transaction."""
    for spec in TABLES.values():
        con.execute(table_ddl(spec))
        have = {r[0] for r in con.execute(f'DESCRIBE {ALIAS}."{spec.name}"').fetchall()}
        for name, arrow_type, _ in spec.columns:
            if name not in have:
                con.execute(f'ALTER TABLE {ALIAS}."{spec.name}" ADD COLUMN "{name}" {_sql_type(arrow_type)}')
    con.execute(f"INSERT INTO {ALIAS}.commit_lock SELECT 0 WHERE NOT EXISTS (SELECT 1 FROM {ALIAS}.commit_lock)")


def _create_tables(con: duckdb.DuckDBPyConnection) -> None:
    transaction(con, lambda: ensure_tables(con))


@contextmanager
def _commit_lock(con: duckdb.DuckDBPyConnection):
    """Hold the lake's commit lock (an flock beside a SQLite catalog; none for other catalogs).

    A SQLite catalog fails every transaction that overlaps another one's commit ("database is locked": its
    read snapshot is stale), whatever tables either touched, so optimistic retries starve: a process that
    commits take after take wins every race and the other gives up after `_COMMIT_RETRIES`. Transactions
    one at a time, across processes and threads, never collide; readers take no lock. The kernel drops the
    lock of a process that dies.
    """
    catalog = con.execute("SELECT path FROM duckdb_databases() WHERE database_name = ?", [ALIAS]).fetchone()[0]
    if not catalog.startswith("sqlite:"):
        yield
        return
    path = catalog[len("sqlite:"):] + ".lock"
    fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o666)
    try:
        fcntl.flock(fd, fcntl.LOCK_EX)
        yield
    finally:
        os.close(fd)  # releases the lock


def transaction(con: duckdb.DuckDBPyConnection, work: Callable[[], T]) -> T:
    """Run `work` inside BEGIN .. COMMIT; on any error roll back (when DuckDB has not already) and re-raise."""
    with _commit_lock(con):
        return _transaction(con, work)


def _transaction(con: duckdb.DuckDBPyConnection, work: Callable[[], T]) -> T:
    con.execute("BEGIN")
    try:
        result = work()
        con.execute("COMMIT")
        return result
    except BaseException:
        try:
            con.execute("ROLLBACK")
        except duckdb.TransactionException:
            pass  # a failed COMMIT has already ended the transaction
        raise


def is_conflict(exc: BaseException) -> bool:
    """True for a commit that lost a race with another writer (retrying it is safe)."""
    text = str(exc).lower()
    return isinstance(exc, duckdb.Error) and ("conflict" in text or "database is locked" in text
                                              or "busy" in text)


def with_retry(work: Callable[[], T], retries: int = _COMMIT_RETRIES) -> T:
    """Run a transaction, again after a short random wait whenever another writer committed first."""
    for attempt in range(retries):
        try:
            return work()
        except duckdb.Error as exc:
            if not is_conflict(exc) or attempt == retries - 1:
                raise
            time.sleep(random.uniform(0.01, 0.05) * (attempt + 1))
    raise AssertionError("unreachable")


@dataclass(frozen=True)
class Replace:
    """Rows for one table, replacing those that match `where` (SQL over the table's columns) first.

    `exclusive`: an object other writers may write at the same time (a skeleton that many takes share, an
    encoder): the commit then bumps `commit_lock`, so DuckLake sees two such commits conflict and one
    retries, and its DELETE removes the other's copy. Without it, two commits whose DELETE matched nothing
    would both land (DuckLake checks conflicts per table, and deleting nothing is no conflict).
    """

    table: str
    rows: pa.Table
    where: str | None = None
    params: tuple = ()
    exclusive: bool = False
    # (table, where, params): skip this change when `table` already has a row matching `where`, decided inside
    # the transaction, so that a retried commit decides again against what the other commit stored
    unless: tuple[str, str, tuple] | None = None


def apply_changes(con: duckdb.DuckDBPyConnection, changes: list[Replace], message: str | None = None,
                  run_id: str | None = None, written: list[Path] | None = None) -> None:
    """The statements of one commit, inside the caller's transaction.

    Large rows of a local lake go in as Parquet files written by pyarrow (`warehouse/bulk_files.py`); their
    paths are appended to `written`, which the caller removes if the transaction fails."""
    if any(change.exclusive for change in changes):
        con.execute(f"UPDATE {ALIAS}.commit_lock SET n = n + 1")
    data_path = local_data_path(con, ALIAS) if written is not None else None
    for i, change in enumerate(changes):
        if change.unless is not None:
            table, where, params = change.unless
            if con.execute(f'SELECT count(*) FROM {ALIAS}."{table}" WHERE {where}', list(params)).fetchone()[0]:
                continue
        if change.where:
            con.execute(f'DELETE FROM {ALIAS}."{change.table}" WHERE {change.where}', list(change.params))
        if data_path is not None and wants_files(change.rows):
            add_files(con, ALIAS, table_folder(con, ALIAS, data_path, change.table), change.table, change.rows,
                      written)
        elif change.rows.num_rows:
            name = f"_rows_{i}"
            con.register(name, change.rows)
            cols = ", ".join(f'"{c}"' for c in change.rows.column_names)
            con.execute(f'INSERT INTO {ALIAS}."{change.table}" ({cols}) SELECT {cols} FROM {name}')
            con.unregister(name)
    if message or run_id:
        extra = json.dumps({"run_id": run_id}) if run_id else None
        con.execute(f"CALL {ALIAS}.set_commit_message('gesturedb', ?, extra_info => ?)", [message, extra])


def commit(con: duckdb.DuckDBPyConnection, changes: list[Replace] | Callable[[], list[Replace]],
           message: str | None = None, run_id: str | None = None) -> int:
    """Apply every change in one transaction (retried on conflict); returns the new snapshot id.

    `changes` may be a function that decides them inside the transaction (it reads what the transaction sees,
    and decides again on a retry). The snapshot's commit message says what changed; its extra info names the
    flow run (the `runs` table)."""
    decide = changes if callable(changes) else (lambda: changes)

    def attempt() -> None:
        written: list[Path] = []
        try:
            transaction(con, lambda: apply_changes(con, decide(), message, run_id, written))
        except BaseException:
            remove_files(written)  # never part of the lake: the transaction that added them rolled back
            raise

    with_retry(attempt)
    return int(con.execute(f"FROM {ALIAS}.last_committed_snapshot()").fetchone()[0])  # ours, not a later one


def current_snapshot(con: duckdb.DuckDBPyConnection) -> int:
    """The id of the newest snapshot of the lake."""
    return int(con.execute(f"SELECT max(snapshot_id) FROM ducklake_snapshots('{ALIAS}')").fetchone()[0])


def check_snapshot(con: duckdb.DuckDBPyConnection, snapshot: int) -> int:
    """The snapshot id if the lake still has it, else a ValueError naming the ones it has."""
    known = [r[0] for r in con.execute(f"SELECT snapshot_id FROM ducklake_snapshots('{ALIAS}')").fetchall()]
    if int(snapshot) not in known:
        raise ValueError(f"snapshot {snapshot} is not in the warehouse (it has {min(known)}..{max(known)}, "
                         "minus expired ones; `gesturedb snapshots` lists them)")
    return int(snapshot)


def snapshots(con: duckdb.DuckDBPyConnection) -> pa.Table:
    """Every snapshot: id, time, changes, the commit message, and the flow run that made it (`runs`)."""
    return con.sql(f"""
        SELECT s.snapshot_id, s.snapshot_time, CAST(s.changes AS VARCHAR) AS changes, s.commit_message,
               json_extract_string(s.commit_extra_info, '$.run_id') AS run_id, r.flow
        FROM ducklake_snapshots('{ALIAS}') s
        LEFT JOIN {ALIAS}.runs r ON r.run_id = json_extract_string(s.commit_extra_info, '$.run_id')
        ORDER BY s.snapshot_id""").to_arrow_table()
