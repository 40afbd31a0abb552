"""The Parquet warehouse on disk: atomic per-take commits, skeletons, errors, and reads."""
from __future__ import annotations

import fcntl
import os
import uuid
from contextlib import contextmanager
from pathlib import Path
from typing import Iterator

import pyarrow as pa
import pyarrow.dataset as ds
import pyarrow.parquet as pq

from schemas import TABLES, table_spec
from schemas.tables import DERIVED_TABLES

PER_TAKE_TABLES = tuple(n for n, t in TABLES.items() if t.per_take and n != "takes")


class WarehouseBusy(RuntimeError):
    """Another process holds the warehouse's write lock."""


class Warehouse:
    """One warehouse folder: `<table>/speaker_id=<S>/<file>.parquet` plus `catalog.duckdb`.

    A take commit writes its rows to files named `<take_id>.<commit_id>.parquet`, then replaces the
    single `takes/speaker_id=<S>/<take_id>.parquet` row, which is the commit point: the catalog's views
    only show rows whose commit_id the takes row names, so a take is seen whole or not at all.
    """

    def __init__(self, root: str | Path):
        self.root = Path(root).resolve()

    @property
    def catalog_path(self) -> Path:
        return self.root / "catalog.duckdb"

    def table_dir(self, table: str) -> Path:
        """Folder holding a table's partitions."""
        return self.root / table_spec(table).name

    def partition_dir(self, table: str, speaker_id: int | None = None) -> Path:
        """Folder of one speaker's files of a table (the table folder for unpartitioned tables)."""
        if table_spec(table).partition is None:
            return self.table_dir(table)
        return self.table_dir(table) / f"speaker_id={int(speaker_id)}"

    def files(self, table: str) -> list[Path]:
        """Every Parquet file of a table."""
        pattern = "*.parquet" if table_spec(table).partition is None else "speaker_id=*/*.parquet"
        return sorted(self.table_dir(table).glob(pattern))

    @contextmanager
    def write_lock(self, wait: bool = False) -> Iterator[None]:
        """Hold the warehouse's exclusive write lock (one ingest at a time)."""
        self.root.mkdir(parents=True, exist_ok=True)
        with open(self.root / ".gesturedb.lock", "a+") as f:
            try:
                fcntl.flock(f, fcntl.LOCK_EX | (0 if wait else fcntl.LOCK_NB))
            except BlockingIOError:
                raise WarehouseBusy(f"warehouse {self.root} is being written by another process "
                                    "(lock file .gesturedb.lock)") from None
            try:
                yield
            finally:
                fcntl.flock(f, fcntl.LOCK_UN)

    # --- writes -----------------------------------------------------------------------------------------
    def _write_atomic(self, table: pa.Table, dest: Path) -> None:
        dest.parent.mkdir(parents=True, exist_ok=True)
        tmp = dest.parent / f".{dest.name}.{uuid.uuid4().hex[:8]}.tmp"
        try:
            with open(tmp, "wb") as f:
                pq.write_table(table, f, compression="zstd")
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, dest)
        finally:
            tmp.unlink(missing_ok=True)

    def commit_take(self, speaker_id: int, take_id: str, commit_id: str, tables: dict[str, pa.Table]) -> None:
        """Land one take's tables atomically; the previous commit's files are removed afterwards."""
        if "takes" not in tables:
            raise ValueError("a take commit needs its takes row")
        for name, table in tables.items():
            self._check_schema(name, table)
        for name in PER_TAKE_TABLES:
            if name in tables:
                self._write_atomic(tables[name], self.partition_dir(name, speaker_id) /
                                   f"{take_id}.{commit_id}.parquet")
        self._write_atomic(tables["takes"], self.partition_dir("takes", speaker_id) / f"{take_id}.parquet")
        self._remove_stale(speaker_id, take_id, keep=commit_id)

    def _remove_stale(self, speaker_id: int, take_id: str, keep: str) -> None:
        for name in PER_TAKE_TABLES:
            for path in self.partition_dir(name, speaker_id).glob(f"{take_id}.*.parquet"):
                if path.name != f"{take_id}.{keep}.parquet" and path.name.count(".") == 2:
                    path.unlink(missing_ok=True)

    def write_skeleton(self, speaker_id: int, skeleton_id: str, table: pa.Table) -> bool:
        """Store a skeleton unless that content is already stored; True when written."""
        dest = self.partition_dir("skeletons", speaker_id) / f"{skeleton_id}.parquet"
        if dest.exists():
            return False
        self._write_atomic(table, dest)
        return True

    def record_errors(self, speaker_id: int, take_id: str, table: pa.Table) -> None:
        """Append ingest_errors rows of one take (each call its own file: history is never rewritten)."""
        name = f"{take_id}.{uuid.uuid4().hex[:12]}.parquet"
        self._write_atomic(table, self.partition_dir("ingest_errors", speaker_id) / name)

    def derived_path(self, table: str, speaker_id: int, take_id: str, encoder_id: str, take_commit_id: str) -> Path:
        """File of the rows an encoder made from one take commit."""
        return self.partition_dir(table, speaker_id) / f"{take_id}.{encoder_id}.{take_commit_id}.parquet"

    def write_derived(self, table: str, speaker_id: int, take_id: str, encoder_id: str, take_commit_id: str,
                      rows: pa.Table) -> None:
        """Store an encoder's rows for one take, replacing its rows of earlier commits of that take."""
        if table_spec(table).layout != "derived":
            raise ValueError(f"{table} is not a derived table")
        self._check_schema(table, rows)
        dest = self.derived_path(table, speaker_id, take_id, encoder_id, take_commit_id)
        self._write_atomic(rows, dest)
        for old in dest.parent.glob(f"{take_id}.{encoder_id}.*.parquet"):
            if old != dest:
                old.unlink(missing_ok=True)

    def write_global(self, table: str, name: str, rows: pa.Table, speaker_id: int | None = None) -> Path:
        """Store rows of a table that belongs to no take commit under a file name of the caller's."""
        if table_spec(table).layout != "global":
            raise ValueError(f"{table} is not a global table")
        self._check_schema(table, rows)
        dest = self.partition_dir(table, speaker_id) / f"{name}.parquet"
        self._write_atomic(rows, dest)
        return dest

    def _check_schema(self, name: str, table: pa.Table) -> None:
        spec = table_spec(name)
        if table.schema.remove_metadata() != spec.schema.remove_metadata():
            raise ValueError(f"table {name}: schema does not match schemas/{name} v{spec.version}:\n"
                             f"{table.schema.remove_metadata()}\nexpected\n{spec.schema.remove_metadata()}")

    def vacuum(self) -> int:
        """Delete files of superseded or unfinished commits and temp files left by a crash; returns count."""
        current = self.committed_commits()
        removed = 0
        for name in PER_TAKE_TABLES:
            for path in self.table_dir(name).glob("speaker_id=*/*.parquet"):
                parts = path.name.split(".")
                if len(parts) == 3 and current.get(parts[0]) != parts[1]:
                    path.unlink(missing_ok=True)
                    removed += 1
        for name in DERIVED_TABLES:
            for path in self.table_dir(name).glob("speaker_id=*/*.parquet"):
                parts = path.name.split(".")
                if len(parts) == 4 and current.get(parts[0]) != parts[2]:
                    path.unlink(missing_ok=True)
                    removed += 1
        for tmp in [*self.root.glob("*/speaker_id=*/.*.tmp"), *self.root.glob("*/.*.tmp")]:
            tmp.unlink(missing_ok=True)
            removed += 1
        return removed

    # --- reads ------------------------------------------------------------------------------------------
    def read(self, table: str, columns: list[str] | None = None) -> pa.Table:
        """All files of a table, with speaker_id from the partition folders (no commit filtering)."""
        spec = table_spec(table)
        files = self.files(table)
        schema = spec.schema
        partitioning = None
        if spec.partition is not None:
            schema = schema.append(pa.field(spec.partition, pa.int32()))
            partitioning = ds.partitioning(pa.schema([pa.field(spec.partition, pa.int32())]), flavor="hive")
        if not files:
            empty = schema.empty_table()
            return empty if columns is None else empty.select(columns)
        dataset = ds.dataset([str(f) for f in files], schema=schema, format="parquet", partitioning=partitioning,
                             partition_base_dir=str(self.table_dir(table)))
        return dataset.to_table(columns=columns)

    def committed_commits(self) -> dict[str, str]:
        """take_id -> commit_id of every committed take."""
        t = self.read("takes", ["take_id", "commit_id"])
        return dict(zip(t.column("take_id").to_pylist(), t.column("commit_id").to_pylist()))
