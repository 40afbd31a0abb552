"""A separate process that ingests takes into a warehouse over and over, for the crash test (python -m ...).

    python -m tests.warehouse.ingest_worker WAREHOUSE START SOURCE_A SOURCE_B

Round r commits every take of SOURCE_A (r even) or SOURCE_B (r odd) through the ingest flow's own task
function (`ingest_take`: hash, parse, tables) and its group commit (`GroupCommit`, two takes per
transaction), never skipping, starting at round START with the take list rotated by START. It prints one line
per committed take, flushed, so the test knows commits are under way before it kills the process; it stops by
itself after a few rounds should nobody kill it.
"""
from __future__ import annotations

import sys

ROUNDS = 20


def main(warehouse: str, start: int, roots: list[str]) -> None:
    from flows.ingest import GroupCommit, PreparedTake, ingest_take
    from pipeline.datasets.beat.layout import discover_takes
    from pipeline.datasets.options import IngestOptions
    from warehouse.store import Warehouse

    corpora = [discover_takes(root) for root in roots]
    for r in range(start, start + ROUNDS):
        takes = corpora[r % len(corpora)]
        k = start % len(takes)
        group = GroupCommit(Warehouse(warehouse), quiet=True, total=len(takes), max_takes=2)
        for source in takes[k:] + takes[:k]:
            prepared = ingest_take(source, Warehouse(warehouse), IngestOptions(), {}, {}, "beat")
            if not isinstance(prepared, PreparedTake):
                raise SystemExit(f"{source.take_id}: {prepared.status} {prepared.message}")
            for outcome in group.add(prepared):
                print(f"committed {outcome.take_id} round {r}", flush=True)
        for outcome in group.flush():
            print(f"committed {outcome.take_id} round {r}", flush=True)


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), sys.argv[3:])
