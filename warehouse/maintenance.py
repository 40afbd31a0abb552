"""Lake maintenance: compaction, snapshot expiry that keeps what encoders were trained on, file cleanup."""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path

from warehouse.lake import ALIAS, transaction, with_retry
from warehouse.store import Warehouse


@dataclass
class MaintenanceReport:
    """What one `maintain` run did."""

    files_before: int
    files_after: int
    expired: list[int]
    protected: list[int]
    disk_before: int | None = None  # Parquet files under a local lake's data folder, older snapshots' included
    disk_after: int | None = None
    step_seconds: dict[str, float] = field(default_factory=dict)  # flush, rewrite, merge, expire, cleanup

    @property
    def line(self) -> str:
        disk = (f"; {self.disk_before} -> {self.disk_after} Parquet files on disk"
                if self.disk_before is not None else "")
        steps = ", ".join(f"{name} {seconds:.1f} s" for name, seconds in self.step_seconds.items())
        return (f"maintain: {self.files_before} -> {self.files_after} data files in the current tables (rows "
                f"held in the catalog written out, files with deleted rows rewritten){disk}; expired "
                f"{len(self.expired)} snapshots; kept {len(self.protected)} that encoders were trained on"
                + (f"; {steps}" if steps else ""))


def disk_file_count(wh: Warehouse) -> int | None:
    """Parquet files under a local lake's data folder (what every snapshot still kept needs, and files not
    yet cleaned up); None for a lake on S3."""
    if not wh.location.is_local:
        return None
    return sum(1 for _ in Path(wh.location.data_path).rglob("*.parquet"))


def data_file_count(wh: Warehouse) -> int:
    """Parquet data files the lake's current tables use."""
    con = wh.connection()
    tables = [r[0] for r in con.execute("SELECT table_name FROM duckdb_tables() WHERE database_name = ?",
                                        [ALIAS]).fetchall()]
    return sum(con.execute(f"SELECT count(*) FROM ducklake_list_files('{ALIAS}', ?)", [t]).fetchone()[0]
               for t in tables)


# Files at most this big are merged by the compaction that ends every ingest and encode run; bigger ones
# are left alone, so a run rewrites only about what it wrote, not the whole table again and again.
COMPACT_MAX_FILE_BYTES = 16 * 2**20


def compact(wh: Warehouse) -> None:
    """Merge the small files a run wrote (one per take and table) into few, in one snapshot of the run."""
    con = wh.connection()

    def work() -> None:
        con.execute(f"CALL ducklake_merge_adjacent_files('{ALIAS}', max_file_size => {COMPACT_MAX_FILE_BYTES})")
        con.execute(f"CALL {ALIAS}.set_commit_message('gesturedb', 'compact', extra_info => ?)",
                    [json.dumps({"run_id": wh.run_id}) if wh.run_id else None])

    with_retry(lambda: transaction(con, work))


# Files no snapshot needs any more are deleted only this long after they became unneeded, so a query that
# started on a snapshot just expired (a reader session beside a scheduled ingest) still finds its files.
FILE_GRACE_MINUTES = 15.0


def _step(con, sql: str, params: list | None = None) -> float:
    """One maintenance call in its own transaction, under the commit lock, retried on a conflict; its seconds."""
    t0 = time.perf_counter()
    with_retry(lambda: transaction(con, lambda: con.execute(sql, params or [])))
    return round(time.perf_counter() - t0, 3)


def maintain(wh: Warehouse, keep_days: float = 7.0,
             grace_minutes: float = FILE_GRACE_MINUTES) -> MaintenanceReport:
    """Merge small files and apply deletes, expire snapshots older than `keep_days` except protected ones,
    and delete the files no snapshot has needed for `grace_minutes`."""
    con = wh.connection()
    before, disk_before = data_file_count(wh), disk_file_count(wh)
    steps = {"flush": _step(con, f"CALL ducklake_flush_inlined_data('{ALIAS}')"),
             # every file with deleted rows written anew without them (a replaced take), first
             "rewrite": _step(con, f"CALL ducklake_rewrite_data_files('{ALIAS}', delete_threshold => 0.0)"),
             "merge": _step(con, f"CALL ducklake_merge_adjacent_files('{ALIAS}')")}  # the rewritten ones too
    protected = sorted({int(r[0]) for r in con.execute(
        "SELECT DISTINCT train_snapshot FROM encoders WHERE train_snapshot IS NOT NULL").fetchall()})
    newest = con.execute(f"SELECT max(snapshot_id) FROM ducklake_snapshots('{ALIAS}')").fetchone()[0]
    old = [int(r[0]) for r in con.execute(
        f"SELECT snapshot_id FROM ducklake_snapshots('{ALIAS}') "
        f"WHERE snapshot_time < now() - to_microseconds(CAST(? * 86400e6 AS BIGINT)) ORDER BY 1",
        [float(keep_days)]).fetchall()]
    expire = [s for s in old if s not in protected and s != newest]
    if expire:
        steps["expire"] = _step(con, f"CALL ducklake_expire_snapshots('{ALIAS}', versions => {expire})")
    steps["cleanup"] = _step(con, f"CALL ducklake_cleanup_old_files('{ALIAS}', older_than => "
                                  "now() - to_microseconds(CAST(? * 60e6 AS BIGINT)))", [float(grace_minutes)])
    return MaintenanceReport(before, data_file_count(wh), expire, [p for p in protected if p in old], disk_before,
                             disk_file_count(wh), steps)
