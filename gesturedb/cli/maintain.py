"""`gesturedb maintain`: merge small files, expire old snapshots (never those encoders were trained on), delete
files no snapshot needs."""
from __future__ import annotations

import argparse

from gesturedb.cli.common import add_warehouse_option, at_least, existing_warehouse

DESCRIPTION = ("Compact the warehouse: merge the small Parquet files that many small commits leave, expire "
               "snapshots older than --keep-days (never one that an encoders row was trained on, nor the newest), "
               "and delete the data files that no remaining snapshot has needed for --grace-minutes.")


def add_parser(subparsers, command: str | None = None) -> None:
    """Register `maintain`."""
    p = subparsers.add_parser("maintain", help="merge small files, expire old snapshots, delete unneeded files",
                              description=DESCRIPTION)
    add_warehouse_option(p)
    p.add_argument("--keep-days", type=float, default=7.0,
                   help="keep every snapshot younger than this many days (default: 7; 0 keeps only protected ones)")
    p.add_argument("--grace-minutes", type=float,
                   help="delete an unneeded file only this long after it became unneeded, so queries already "
                        "reading an expired snapshot finish (default: 15)")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    """`gesturedb maintain`: prints what it merged, expired and deleted."""
    from warehouse.maintenance import maintain

    at_least("--keep-days", args.keep_days, 0)
    at_least("--grace-minutes", args.grace_minutes, 0)
    grace = {} if args.grace_minutes is None else {"grace_minutes": args.grace_minutes}
    report = maintain(existing_warehouse(args.warehouse), keep_days=args.keep_days, **grace)
    print(report.line)
    return 0
