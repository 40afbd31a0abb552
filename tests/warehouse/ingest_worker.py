"""A separate process that ingests takes into a warehouse over and over, for the crash test (python -m ...).

    python -m tests.warehouse.ingest_worker WAREHOUSE START SOURCE_A SOURCE_B

Round r commits every take of SOURCE_A (r even) or SOURCE_B (r odd) through the ingest flow's own task
function (`ingest_take.fn`: hash, parse, tables, `Warehouse.commit_take`), never skipping, starting at round
START with the take list rotated by START. It prints one line per commit, flushed, so the test knows commits
are under way before it kills the process; it stops by itself after a few rounds should nobody kill it.
"""
from __future__ import annotations

import sys

ROUNDS = 20


def main(warehouse: str, start: int, roots: list[str]) -> None:
    from flows.ingest import ingest_take
    from pipeline.datasets.take import IngestOptions
    from pipeline.formats.sources import discover_takes
    from warehouse.store import Warehouse

    corpora = [discover_takes(root) for root in roots]
    for r in range(start, start + ROUNDS):
        takes = corpora[r % len(corpora)]
        k = start % len(takes)
        for source in takes[k:] + takes[:k]:
            outcome = ingest_take.fn(source, Warehouse(warehouse), IngestOptions(), {}, {}, "beat")
            if outcome.status != "ok":
                raise SystemExit(f"{source.take_id}: {outcome.status} {outcome.message}")
            print(f"committed {source.take_id} round {r}", flush=True)


if __name__ == "__main__":
    main(sys.argv[1], int(sys.argv[2]), sys.argv[3:])
