"""The `runs` table: which flow run made which snapshots, with its parameters."""
from __future__ import annotations

import json
from datetime import datetime, timezone

from pipeline.contract import PIPELINE_VERSION
from warehouse.lake import ALIAS
from warehouse.store import Warehouse


def run_snapshots(wh: Warehouse, run_id: str) -> list[int]:
    """Snapshot ids whose commit names this run, oldest first."""
    rows = wh.connection().execute(
        f"SELECT snapshot_id FROM ducklake_snapshots('{ALIAS}') "
        "WHERE json_extract_string(commit_extra_info, '$.run_id') = ? ORDER BY snapshot_id", [run_id]).fetchall()
    return [int(r[0]) for r in rows]


def record_run(wh: Warehouse, flow: str, started_at: datetime, parameters: dict, runner: str,
               summary: str) -> list[int]:
    """Write the run's `runs` row when it made snapshots (a run that changed nothing leaves no trace).

    Returns the run's snapshots, not counting the one of its `runs` row."""
    from warehouse.rows import table_from_rows

    if wh.run_id is None or not wh.exists():
        return []
    made = run_snapshots(wh, wh.run_id)
    if not made:
        return []
    row = {"run_id": wh.run_id, "flow": flow, "started_at": started_at, "finished_at": datetime.now(timezone.utc),
           "parameters_json": json.dumps(parameters, default=str, sort_keys=True), "runner": runner,
           "summary": summary, "first_snapshot": made[0], "last_snapshot": made[-1], "snapshots": len(made),
           "pipeline_version": PIPELINE_VERSION}
    wh.write_global("runs", wh.run_id, table_from_rows("runs", [row]))
    return made
