"""`gesturedb demo`: write the built-in BEAT-format demo corpus and ingest it end to end."""
from __future__ import annotations

import sys
import time
from pathlib import Path

from flows.ingest import IngestSummary, run_ingest
from pipeline.demo_corpus import write_demo_corpus


def run_demo(warehouse: str | Path, corpus: str | Path | None = None, workers: int = 0,
             quiet: bool = False) -> IngestSummary:
    """Generate the demo corpus (default `<warehouse>/demo_corpus`) and ingest it into the warehouse."""
    warehouse = Path(warehouse)
    corpus = Path(corpus) if corpus else warehouse / "demo_corpus"
    t0 = time.perf_counter()
    takes = write_demo_corpus(corpus)
    if not quiet:
        print(f"demo: wrote {len(takes)} BEAT-format takes to {corpus} in {time.perf_counter() - t0:.1f} s",
              file=sys.stderr, flush=True)
    return run_ingest(corpus, warehouse, workers=workers, quiet=quiet)
