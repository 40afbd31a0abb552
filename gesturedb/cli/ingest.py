"""`gesturedb ingest` and `gesturedb schedule`: dataset folders into the warehouse, once or on a cron schedule."""
from __future__ import annotations

import argparse
import sys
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
from gesturedb.cli.dataset_options import add_dataset_options, apply_preset, dataset_kwargs, shown

INGEST_DESCRIPTION = ("Ingest every take of the dataset folder SOURCE (its layout: --dataset, or detected from the "
                      "folder; BEAT's is <SOURCE>/<speaker>/<take>.{bvh,wav,TextGrid,txt,csv}) as a Prefect flow: "
                      "one task per take, each committed atomically; unchanged takes are skipped, changed ones "
                      "replaced, bad ones recorded in ingest_errors while the rest go on. Files that are not takes "
                      "(a README, .DS_Store) are skipped and counted. One warehouse holds one dataset.")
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


def check_ingest_options(args: argparse.Namespace, create: bool = True):
    """--workers, --runner and the warehouse (a folder or absent; --catalog/--data as it was made with);
    `create=False` checks them without writing a new warehouse's lake.json."""
    at_least("--workers", args.workers, 0)
    check_runner(args)
    return open_warehouse(args, create=create)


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
    p.add_argument("source", type=Path, help="dataset root folder to watch")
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


def _layout_hint(source: Path, given: str | None) -> str:
    """`; it looks like a BEAT2 folder: ...` when another recipe's layout fits the folder better, else ""."""
    from pipeline.datasets import detection_scores, recipe

    scores = detection_scores(source)
    best = max(scores, key=scores.get)
    if scores[best] == 0 or best == given or scores[best] <= scores.get(given, 0):
        return ""
    return (f"; it looks like a {recipe(best).title} folder: give --dataset {best}, or leave --dataset out")


def _no_takes(args: argparse.Namespace, rec, found) -> str:
    """Why a folder gives nothing to ingest, in one line."""
    if args.take_types is not None and not found.takes:
        return (f"{args.source}: no {rec.title} takes of type(s) {shown(args.take_types)} "
                f"(--take-types{', --recipe ' + args.recipe if args.recipe else ''}): nothing to ingest")
    if args.speakers and found.speakers:
        return (f"{args.source}: no {rec.title} takes of speaker(s) {','.join(map(str, args.speakers))}; it has "
                f"takes of speaker(s) {', '.join(map(str, found.speakers))}")
    others = f" ({len(found.skipped)} file(s) in it, none a take)" if found.skipped else " (it holds no files)"
    return f"{args.source}: no {rec.title} takes in it{others}: nothing to ingest ({rec.layout})"


def check_dataset(args: argparse.Namespace, require_takes: bool = True):
    """The folder has a dataset's layout (--dataset's, or the one detected: args.dataset is set to it), the
    options suit that dataset and, with `require_takes`, it holds takes: what the recipe found (`Prepared`).

    The same checks the flow makes first, made here before Prefect is imported, so that a wrong --dataset or
    folder is refused in a second rather than after the flow machinery has started."""
    from pipeline.datasets import detect_recipe, recipe
    from pipeline.datasets.recipe import keep_take_types
    from pipeline.errors import DatasetError
    from pipeline.formats.sources import holds_files

    given = args.dataset
    if given is None:
        if not holds_files(args.source):
            need = "" if require_takes else "; give --dataset so that the schedule knows its layout"
            raise ValueError(f"{args.source}: the folder is empty (no files in it): nothing to ingest{need}")
        rec = detect_recipe(args.source)
    else:
        rec = recipe(given)
    apply_preset(args, rec)  # the dataset's --recipe, once the dataset is known
    rec.check_split_rule(args.split_rule or rec.split_rules[0])
    if args.smplx_model is not None:
        rec.check_smplx_model(args.smplx_model)
    try:
        found = rec.prepare(args.source, set(args.speakers) if args.speakers else None)
    except (DatasetError, FileNotFoundError) as e:
        hint = _layout_hint(args.source, rec.name) if given else ""
        if not hint:
            raise
        raise ValueError(f"{e}{hint}") from None
    if given is not None and (hint := _layout_hint(args.source, given)):
        raise ValueError(f"{args.source}: not a {rec.title} folder{hint}")
    found = keep_take_types(rec, found, args.take_types)
    if require_takes and not found.takes:
        raise ValueError(_no_takes(args, rec, found))
    args.dataset = rec.name  # the flow, the schedule's deployment and the runs table get the resolved name
    return found


def run(args: argparse.Namespace) -> int:
    """`gesturedb ingest`: 1 when any take failed."""
    existing_dir("source folder", args.source)
    if args.commit_takes < 1:
        raise ValueError(f"--commit-takes {args.commit_takes}: give at least 1")
    check_ingest_options(args, create=False)
    found = check_dataset(args)  # before anything is written: a refused folder leaves no warehouse behind
    wh = check_ingest_options(args)
    if unchanged_rerun(args, wh, found):
        return 0
    from flows.ingest import run_ingest

    summary = run_ingest(args.source, args.warehouse, workers=args.workers, runner=args.runner, speakers=args.speakers,
                         retry_failed=args.retry_failed, quiet=args.quiet, commit_takes=args.commit_takes,
                         **dataset_kwargs(args))
    return 1 if summary.count("failed") else 0


def unchanged_rerun(args: argparse.Namespace, wh, found) -> bool:
    """A re-run on unchanged sources, settled without the flow: every take is skipped, the lake is not
    touched (as the flow would leave it: no snapshot, no runs row), and the output is the flow's."""
    import time

    t0 = time.perf_counter()
    if not wh.exists():
        return False
    from flows.ingest_plan import (
        IngestSummary,
        LakeState,
        all_unchanged,
        ingest_options,
        progress_line,
        skipped_files_line,
    )
    from pipeline.datasets import recipe
    from warehouse.catalog import build_catalog

    build_catalog(wh)  # a lake of an older gesturedb gets its new columns and views, as the flow's run would
    if set(wh.datasets()) - {args.dataset}:
        return False  # the flow refuses it, in its words
    options = ingest_options(recipe(args.dataset), args.split_rule, args.rotation_convention, args.overlap,
                             str(args.smplx_model) if args.smplx_model else None)
    outcomes = all_unchanged(found.takes, LakeState.read(wh, args.retry_failed), options, args.dataset)
    if outcomes is None:
        return False
    summary = IngestSummary(str(wh.root), outcomes, files_skipped=len(found.skipped))
    summary.seconds = time.perf_counter() - t0
    if not args.quiet:
        for note in found.notes:
            print(f"ingest: {note}", file=sys.stderr)
        if found.skipped:
            print(skipped_files_line(args.source, found.skipped), file=sys.stderr)
        for i, outcome in enumerate(outcomes, 1):
            print(progress_line(i, len(outcomes), outcome), file=sys.stderr)
        print(summary.line + " (nothing changed: no flow run)", file=sys.stderr)
    return True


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
    open_warehouse(args, create=False)
    _check_cron(args.cron)
    check_dataset(args, require_takes=False)  # a growing folder may hold no takes yet, but it has a layout
    open_warehouse(args)
    from flows.schedule import serve_ingest

    serve_ingest(str(args.source.resolve()), str(args.warehouse.resolve()), args.cron, args.name,
                 speakers=args.speakers, maintain_keep_days=args.maintain_keep_days, **dataset_kwargs(args))
    return 0
