"""`gesturedb ingest` and `gesturedb schedule`: dataset folders into the warehouse, once or on a cron schedule."""
from __future__ import annotations

import argparse
from pathlib import Path

from gesturedb.cli.common import (
    add_location_options,
    add_runner_option,
    add_warehouse_option,
    at_least,
    check_runner,
    existing_dir,
    open_warehouse,
    speakers,
)

INGEST_DESCRIPTION = ("Ingest every take of the dataset folder SOURCE (--dataset: its layout; BEAT's is "
                      "<SOURCE>/<speaker>/<take>.{bvh,wav,TextGrid,txt,csv}) as a Prefect flow: one task per take, "
                      "each committed atomically; unchanged takes are skipped, changed ones replaced, bad ones "
                      "recorded in ingest_errors while the rest go on. One warehouse holds one dataset.")
DATASETS = ("beat", "beat2", "genea2023", "zeggs")  # pipeline.datasets.RECIPE_MODULES, without importing them
SPLIT_RULES = ("beat", "qpgesture", "csv", "folders", "style")
SCHEDULE_DESCRIPTION = ("Register a Prefect deployment of the ingest flow on a cron schedule and serve it from this "
                        "process. Start `prefect server start` first and set PREFECT_API_URL (README, 'Scheduled "
                        "ingest').")


def add_ingest_options(p: argparse.ArgumentParser) -> None:
    """--warehouse, --catalog, --data, --runner, --workers and --quiet, as ingest and demo take them."""
    add_warehouse_option(p, "warehouse folder (created if absent)")
    add_location_options(p)
    add_runner_option(p)
    p.add_argument("--workers", type=int, default=0, help="threads of --runner threads (default: CPU count)")
    p.add_argument("--quiet", action="store_true", help="print only errors")


def check_ingest_options(args: argparse.Namespace):
    """--workers, --runner and the warehouse (a folder or absent; --catalog/--data as it was made with)."""
    at_least("--workers", args.workers, 0)
    check_runner(args)
    return open_warehouse(args)


def add_dataset_options(p: argparse.ArgumentParser) -> None:
    """--dataset, --split-rule, --overlap, --smplx-model and --rotation-convention, as ingest and schedule take them."""
    p.add_argument("--dataset", choices=DATASETS, default="beat",
                   help="the folder's layout: beat (BEAT v0.2.1, default), beat2 (beat_english_v2.0.0, SMPL-X), "
                        "genea2023 (Talking With Hands), zeggs (README: Datasets)")
    p.add_argument("--split-rule", choices=SPLIT_RULES, default=None,
                   help="default: the dataset's own. BEAT: beat (official tables, as time ranges) or qpgesture "
                        "(QPGesture's name rule: 81_86 excluded, 103 test, 111 val); BEAT2: csv; GENEA 2023: "
                        "folders; ZEGGS: style (per style the last take test, the one before val)")
    p.add_argument("--overlap", choices=["trim", "pad", "refuse"], default="trim",
                   help="when audio and motion lengths differ: trim both (and the words) to the span both cover "
                        "(default); pad the shorter (last pose held, silence); refuse takes that differ by more "
                        "than 1 s (trimming the rest). `gesturedb report alignment` shows every take's lengths")
    p.add_argument("--smplx-model", type=Path, metavar="NPZ",
                   help="beat2: the SMPL-X model file (licensed, never shipped) that gives the skeleton its bone "
                        "lengths; without it rotations are stored and positions (metrics, previews) are unavailable")
    p.add_argument("--rotation-convention", choices=["physical", "qpgesture"], default="physical",
                   help="physical: each joint's Euler channels in file order (default); qpgesture: scipy 'ZXY' "
                        "on BEAT's XYZ triples, as QPGesture's released code did (for its checkpoints)")


def dataset_kwargs(args: argparse.Namespace) -> dict:
    """The flow parameters of the dataset options."""
    return {"dataset": args.dataset, "split_rule": args.split_rule, "overlap": args.overlap,
            "smplx_model": str(args.smplx_model) if args.smplx_model else None,
            "rotation_convention": args.rotation_convention}


def _add_ingest(sub) -> None:
    p = sub.add_parser("ingest", help="ingest a dataset folder into the warehouse", description=INGEST_DESCRIPTION)
    p.add_argument("source", type=Path, help="dataset root folder")
    add_ingest_options(p)
    p.add_argument("--speakers", type=speakers, help="only these speaker ids, e.g. 2,10")
    add_dataset_options(p)
    p.add_argument("--retry-failed", action="store_true",
                   help="also retry takes that failed before with the same sources")
    p.add_argument("--commit-takes", type=int, default=32, metavar="N",
                   help="at most N whole takes per transaction (default 32; 1: a snapshot per take)")
    p.set_defaults(run=run)


def _add_schedule(sub) -> None:
    p = sub.add_parser("schedule", help="ingest a growing folder on a cron schedule (needs a Prefect server)",
                       description=SCHEDULE_DESCRIPTION)
    p.add_argument("source", type=Path, help="BEAT root folder to watch")
    add_warehouse_option(p)
    add_location_options(p)
    p.add_argument("--cron", required=True, help='cron expression, e.g. "*/30 * * * *"')
    p.add_argument("--maintain-keep-days", type=float, metavar="DAYS",
                   help="after each ingest that changed something, run `maintain` keeping DAYS of snapshots")
    p.add_argument("--name", help="deployment name (default: ingest-<source path>)")
    p.add_argument("--speakers", type=speakers, help="only these speaker ids")
    add_dataset_options(p)
    p.set_defaults(run=run_schedule)


PARSERS = {"ingest": _add_ingest, "schedule": _add_schedule}


def add_parser(subparsers, command: str | None = None) -> None:
    """Register `command` (default: both of this module's commands)."""
    for name in [command] if command else PARSERS:
        PARSERS[name](subparsers)


def check_dataset(args: argparse.Namespace) -> int:
    """The folder has the --dataset's layout and the options suit that dataset: the number of takes found.

    The same checks the flow makes first, made here before Prefect is imported, so that a wrong --dataset or
    folder is refused in a second rather than after the flow machinery has started."""
    from pipeline.datasets import recipe

    rec = recipe(args.dataset)
    rec.check_split_rule(args.split_rule or rec.split_rules[0])
    if args.smplx_model is not None:
        if rec.name != "beat2":
            raise ValueError(f"--smplx-model is for SMPL-X datasets (beat2), not {rec.name}")
        if not args.smplx_model.is_file():
            raise FileNotFoundError(f"SMPL-X model file {args.smplx_model} not found")
    return len(rec.prepare(args.source, set(args.speakers) if args.speakers else None))


def run(args: argparse.Namespace) -> int:
    """`gesturedb ingest`: 1 when any take failed."""
    existing_dir("source folder", args.source)
    check_ingest_options(args)
    check_dataset(args)
    if args.commit_takes < 1:
        raise ValueError(f"--commit-takes {args.commit_takes}: give at least 1")
    from flows.ingest import run_ingest

    summary = run_ingest(args.source, args.warehouse, workers=args.workers, runner=args.runner, speakers=args.speakers,
                         retry_failed=args.retry_failed, quiet=args.quiet, commit_takes=args.commit_takes,
                         **dataset_kwargs(args))
    return 1 if summary.count("failed") else 0


def _check_cron(cron: str) -> None:
    from prefect.client.schemas.schedules import CronSchedule

    try:
        CronSchedule(cron=cron)
    except ValueError:
        raise ValueError(f'--cron {cron!r} is not a cron expression like "*/30 * * * *"') from None


def run_schedule(args: argparse.Namespace) -> int:
    """`gesturedb schedule`: serve the deployment until stopped."""
    existing_dir("source folder", args.source)
    at_least("--maintain-keep-days", args.maintain_keep_days, 0)
    open_warehouse(args)
    check_dataset(args)  # a growing folder may hold no takes yet, but it must have the dataset's layout
    _check_cron(args.cron)
    from flows.schedule import serve_ingest

    serve_ingest(str(args.source.resolve()), str(args.warehouse.resolve()), args.cron, args.name,
                 speakers=args.speakers, maintain_keep_days=args.maintain_keep_days, **dataset_kwargs(args))
    return 0
