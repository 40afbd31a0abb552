"""`gesturedb demo`: write the built-in BEAT-format demo corpus, ingest it, train the small encoders, encode."""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field, replace
from pathlib import Path

from flows.ingest import IngestSummary, run_ingest
from flows.runners import one_cluster_for_all_flows
from pipeline.demo.corpus import DEMO_TAKES, DemoTake, write_demo_corpus
from pipeline.search.options import SearchChoices

# The order `takes=N` picks the first N from: any two or more leave speaker 2's held-out take a train take
# to search, and give every speaker with a test take a train take too.
SMALL_ORDER = ("2_scott_0_1_1", "2_scott_0_9_9", "10_kieks_0_9_9", "10_kieks_0_1_1", "2_scott_0_10_10",
               "2_scott_0_57_57", "10_kieks_0_5_5", "10_kieks_0_10_10", "10_kieks_0_65_65")


# `demo --released`: the same takes named so that QPGesture's file-name rule holds out one test (103) and one
# val (111) take per speaker, and one conversation take (type 1) that the state-0 filter leaves out.
RELEASED_NAMES = {"2_scott_0_1_1": "2_scott_0_103_103", "2_scott_0_57_57": "2_scott_0_111_111",
                  "10_kieks_0_1_1": "10_kieks_0_103_103", "10_kieks_0_5_5": "10_kieks_0_111_111"}
RELEASED_EXTRA = DemoTake("2_scott_1_2_2", 2, 8.0, 2102, annotated=False)


@dataclass
class DemoResult:
    """What the demo made; `unmatched`: with `released`, one line per released piece the CPU demo could not match."""

    ingest: IngestSummary
    encoders: dict[str, str]
    encode: object | None
    unmatched: list[str] = field(default_factory=list)


def demo_takes(takes: int | None = None, seconds: float | None = None,
               released: bool = False) -> tuple[DemoTake, ...]:
    """The demo corpus, or its first `takes` takes in SMALL_ORDER, each cut to at most `seconds`; `released`
    renames them by RELEASED_NAMES and adds RELEASED_EXTRA (a conversation take ingest leaves out)."""
    chosen = DEMO_TAKES
    if takes is not None:
        if not 2 <= takes <= len(DEMO_TAKES):
            raise ValueError(f"the demo has 2 to {len(DEMO_TAKES)} takes, not {takes}")
        by_id = {t.take_id: t for t in DEMO_TAKES}
        chosen = tuple(by_id[i] for i in SMALL_ORDER[:takes])
    if seconds is not None:
        chosen = tuple(replace(t, duration_s=min(t.duration_s, float(seconds))) for t in chosen)
    if released:
        chosen = tuple(replace(t, take_id=RELEASED_NAMES.get(t.take_id, t.take_id)) for t in chosen) + (RELEASED_EXTRA,)
    return chosen


def run_demo(warehouse: str | Path, corpus: str | Path | None = None, workers: int = 0, runner: str = "threads",
             quiet: bool = False,
             train: bool = True, steps: int | None = None, takes: int | None = None,
             seconds: float | None = None, released: bool = False, text_model: str | Path | None = None) -> DemoResult:
    """Generate the demo corpus (default `<warehouse>/demo_corpus`), ingest it, train and encode.

    `takes`, `seconds` and `steps` make a smaller, quicker demo (fewer and shorter takes, fewer training steps).
    `released` runs QPGesture's released recipe at small sizes: ingest with the file-name split rule and state-0
    takes only, `train --released` at the small profiles (schedules scaled to their steps; `text_model`: a
    sentence-transformers folder for the text encoder), `generate --released`; DemoResult.unmatched says
    what of the recipe a CPU demo could not match.
    """
    warehouse = Path(warehouse)
    corpus = Path(corpus) if corpus else warehouse / "demo_corpus"
    t0 = time.perf_counter()
    written = write_demo_corpus(corpus, demo_takes(takes, seconds, released))
    if not quiet:
        print(f"demo: wrote {len(written)} BEAT-format takes to {corpus} in {time.perf_counter() - t0:.1f} s",
              file=sys.stderr, flush=True)
    with one_cluster_for_all_flows(runner, workers) as each_flow_runner:
        return _ingest_train_encode_generate(warehouse, corpus, workers, each_flow_runner, quiet, train, steps,
                                             released, text_model)


def _ingest_train_encode_generate(warehouse: Path, corpus: Path, workers: int, runner: str, quiet: bool,
                                  train: bool, steps: int | None, released: bool,
                                  text_model: str | Path | None) -> DemoResult:
    """The demo's flows on its corpus, each on `runner`."""
    preset = {"split_rule": "qpgesture", "take_types": [0]} if released else {}
    ingest = run_ingest(corpus, warehouse, workers=workers, runner=runner, quiet=quiet, **preset)
    if not train:
        return DemoResult(ingest, {}, None)
    from flows.encode import run_encode
    from flows.train import run_train

    checkpoints = {"text": str(text_model)} if text_model else None
    encoders = run_train(warehouse, profile="small", steps=steps, quiet=quiet, released=released,
                         checkpoints=checkpoints)
    encoded = run_encode(warehouse, workers=workers, runner=runner, quiet=quiet)
    # End to end: gestures for a held-out take's speech, then Table 3 on the test split.
    from flows.evaluate import run_evaluate
    from flows.generate import GenerateRequest, generate

    held_out = corpus / "2" / (RELEASED_NAMES["2_scott_0_1_1"] if released else "2_scott_0_1_1")
    generate(warehouse, GenerateRequest(held_out.with_suffix(".wav"), 2, held_out.with_suffix(".TextGrid"),
                                        out=warehouse / "demo_generation.bvh", search=SearchChoices(released)),
             quiet=quiet)
    run_evaluate(warehouse, split="test", max_seconds=30.0, quiet=quiet)
    unmatched = released_gaps(warehouse, encoders, text_model) if released else []
    return DemoResult(ingest, encoders, encoded, unmatched)


def released_gaps(warehouse: str | Path, encoders: dict[str, str], text_model: str | Path | None) -> list[str]:
    """One line per piece of the released recipe a CPU demo trains or loads otherwise, from the encoder rows."""
    from warehouse.models import find_encoder
    from warehouse.store import Warehouse

    wh = Warehouse(warehouse)
    config = {g: find_encoder(wh, g, encoders[g]).config for g in ("gesture", "phase") if g in encoders}
    gesture, phase = config.get("gesture", {}), config.get("phase", {})
    marks = " and ".join(map(str, gesture.get("lr_milestones", [])))
    period, mult, cycles = phase.get("restart_period", 1), phase.get("restart_mult", 1), []
    while sum(cycles) < phase.get("steps", 0):  # the cosine cycles the PAE's steps run through
        cycles.append(period * mult ** len(cycles))
    lines = [(f"paper profiles need a GPU: trained the small profiles with the released schedules scaled to their "
              f"steps (VQ-VAE: {gesture.get('steps')} steps, lr x{gesture.get('lr_gamma')} after steps {marks}, for "
              f"500 epochs with milestones 100 and 200; PAE: {phase.get('steps')} steps in warm-restart cycles of "
              f"{', '.join(map(str, cycles))} steps, for cycles of 10, 20, 40 epochs and the epoch-70 checkpoint)"),
             ("vq-wav2vec.pt (fairseq's LibriSpeech weights, which QPGesture loads) is not here: trained the small "
              "vq-wav2vec on the demo audio with its own CPU recipe (give train --vqwav2vec FILE --trust-checkpoint)"),
             "the words are the takes' TextGrid words, not gentle alignments of the BEAT transcripts"]
    if not text_model:
        lines.append("paraphrase-MiniLM-L6-v2 is not installed: used all-MiniLM-L6-v2 (give --text-model FOLDER)")
    return lines
