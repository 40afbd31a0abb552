"""`gesturedb demo`: the whole pipeline on the built-in demo corpus."""
from __future__ import annotations

import argparse
from pathlib import Path

from gesturedb.cli.common import at_least, new_or_existing_dir, print_result
from gesturedb.cli.ingest import add_ingest_options, check_ingest_options

DESCRIPTION = ("Write a small BEAT-format corpus (speakers 2 and 10, about a minute per take, motion that follows "
               "the audio), ingest it, train the small encoder profiles, encode every take, generate gestures for "
               "the held-out take 2_scott_0_1_1 (WAREHOUSE/demo_generation.bvh) and print the test-split "
               "evaluation table.")
MIN_TAKES, MAX_TAKES = 2, 9  # the held-out take and a train take of its speaker; the whole corpus
MIN_SECONDS = 8.0  # two 4 s search windows per take


def add_parser(subparsers, command: str | None = None) -> None:
    p = subparsers.add_parser("demo", help="the whole pipeline on the built-in demo corpus", description=DESCRIPTION)
    add_ingest_options(p)
    p.add_argument("--corpus", type=Path, help="where to write the corpus (default: WAREHOUSE/demo_corpus)")
    p.add_argument("--ingest-only", action="store_true", help="stop after ingest (no encoder training)")
    p.add_argument("--takes", type=int, help=f"a smaller demo: only this many takes, {MIN_TAKES} to {MAX_TAKES} "
                                             f"(default: all {MAX_TAKES})")
    p.add_argument("--seconds", type=float, help=f"a shorter demo: cut each take to this many seconds "
                                                 f"(at least {MIN_SECONDS:g})")
    p.add_argument("--steps", type=int, help="a quicker demo: override the small profile's training steps")
    p.add_argument("--released", action="store_true",
                   help="QPGesture's released recipe at small sizes: the takes named for its file-name split rule, "
                        "ingest --recipe qpgesture, train --released at the small profiles (schedules scaled to "
                        "their steps), generate --released; then one line per released piece it could not match "
                        "on CPU")
    p.add_argument("--text-model", type=Path, metavar="FOLDER",
                   help="with --released: a local sentence-transformers folder (paraphrase-MiniLM-L6-v2, the "
                        "released text model) for the text encoder")
    p.set_defaults(run=run)


def check(args: argparse.Namespace) -> None:
    check_ingest_options(args)
    new_or_existing_dir("--corpus", args.corpus)
    if args.takes is not None and not MIN_TAKES <= args.takes <= MAX_TAKES:
        raise ValueError(f"--takes must be {MIN_TAKES} to {MAX_TAKES}, not {args.takes}")
    at_least("--seconds", args.seconds, MIN_SECONDS)
    at_least("--steps", args.steps, 1)
    if args.text_model is not None:
        if not args.released:
            raise ValueError("--text-model is for --released (plain `gesturedb train --text-model` otherwise)")
        from pipeline.encoders.text_minilm import check_model_folder

        check_model_folder(args.text_model)


def run(args: argparse.Namespace) -> int:
    """`gesturedb demo`: 1 when a take failed to ingest or encode."""
    check(args)
    from flows.demo import run_demo

    result = run_demo(args.warehouse, args.corpus, workers=args.workers, runner=args.runner, quiet=args.quiet,
                      train=not args.ingest_only, steps=args.steps, takes=args.takes, seconds=args.seconds,
                      released=args.released, text_model=args.text_model)
    if not args.quiet:
        _print_summary(args.warehouse, result)
    for line in result.unmatched:  # what of the released recipe a CPU demo could not match, even with --quiet
        print(f"released, not matched on CPU: {line}")
    failed = result.ingest.count("failed") + (result.encode.count("failed") if result.encode else 0)
    return 1 if failed else 0


def _print_summary(warehouse: Path, result) -> None:
    from warehouse.catalog import query
    from warehouse.store import Warehouse

    wh = Warehouse(warehouse)
    print_result(query(wh, "SELECT * FROM split_minutes"), "table", 40)
    if result.encoders:
        print("encoders:", ", ".join(f"{k} {v}" for k, v in result.encoders.items()))
        print_result(query(wh, "SELECT * FROM codebook_usage"), "table", 10)
        print(f"next: gesturedb stats codes --warehouse {warehouse} --speaker 2 --top 15")
    print(f'      gesturedb sql --warehouse {warehouse} "SELECT * FROM takes"')
