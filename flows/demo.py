"""`gesturedb demo`: write the built-in BEAT-format demo corpus, ingest it, train the small encoders, encode."""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass
from pathlib import Path

from flows.ingest import IngestSummary, run_ingest
from pipeline.demo.corpus import DEMO_TAKES, DemoTake, write_demo_corpus

# The order `takes=N` picks the first N from: any two or more leave speaker 2's held-out take a train take
# to search, and give every speaker with a test take a train take too.
SMALL_ORDER = ("2_scott_0_1_1", "2_scott_0_9_9", "10_kieks_0_9_9", "10_kieks_0_1_1", "2_scott_0_10_10",
               "2_scott_0_57_57", "10_kieks_0_5_5", "10_kieks_0_10_10", "10_kieks_0_65_65")


@dataclass
class DemoResult:
    """What the demo made."""

    ingest: IngestSummary
    encoders: dict[str, str]
    encode: object | None


def demo_takes(takes: int | None = None, seconds: float | None = None) -> tuple[DemoTake, ...]:
    """The demo corpus, or its first `takes` takes in SMALL_ORDER, each cut to at most `seconds`."""
    from dataclasses import replace

    chosen = DEMO_TAKES
    if takes is not None:
        if not 2 <= takes <= len(DEMO_TAKES):
            raise ValueError(f"the demo has 2 to {len(DEMO_TAKES)} takes, not {takes}")
        by_id = {t.take_id: t for t in DEMO_TAKES}
        chosen = tuple(by_id[i] for i in SMALL_ORDER[:takes])
    if seconds is not None:
        chosen = tuple(replace(t, duration_s=min(t.duration_s, float(seconds))) for t in chosen)
    return chosen


def run_demo(warehouse: str | Path, corpus: str | Path | None = None, workers: int = 0, runner: str = "threads",
             quiet: bool = False,
             train: bool = True, steps: int | None = None, takes: int | None = None,
             seconds: float | None = None) -> DemoResult:
    """Generate the demo corpus (default `<warehouse>/demo_corpus`), ingest it, train and encode.

    `takes`, `seconds` and `steps` make a smaller, quicker demo (fewer and shorter takes, fewer training steps).
    """
    warehouse = Path(warehouse)
    corpus = Path(corpus) if corpus else warehouse / "demo_corpus"
    t0 = time.perf_counter()
    written = write_demo_corpus(corpus, demo_takes(takes, seconds))
    if not quiet:
        print(f"demo: wrote {len(written)} BEAT-format takes to {corpus} in {time.perf_counter() - t0:.1f} s",
              file=sys.stderr, flush=True)
    ingest = run_ingest(corpus, warehouse, workers=workers, runner=runner, quiet=quiet)
    if not train:
        return DemoResult(ingest, {}, None)
    from flows.encode import run_encode
    from flows.train import run_train

    encoders = run_train(warehouse, profile="small", steps=steps, quiet=quiet)
    encoded = run_encode(warehouse, workers=workers, runner=runner, quiet=quiet)
    # End to end: gestures for a held-out take's speech, then Table 3 on the test split.
    from flows.evaluate import run_evaluate
    from flows.generate import GenerateRequest, generate

    held_out = corpus / "2" / "2_scott_0_1_1"
    generate(warehouse, GenerateRequest(held_out.with_suffix(".wav"), 2, held_out.with_suffix(".TextGrid"),
                                        out=warehouse / "demo_generation.bvh"), quiet=quiet)
    run_evaluate(warehouse, split="test", max_seconds=30.0, quiet=quiet)
    return DemoResult(ingest, encoders, encoded)
