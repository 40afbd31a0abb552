"""`gesturedb report alignment`: every take's motion, audio and transcript lengths side by side, and a plot."""
from __future__ import annotations

import argparse
from pathlib import Path

from gesturedb.cli.common import add_warehouse_option, at_least, existing_warehouse, output_file, print_result

ALIGNMENT_DESCRIPTION = (
    "Per take: the motion's frame time and frame count (and the BVH's Frames: header against the frames it holds), "
    "the motion, audio and transcript durations, their differences, the frame rate at which the motion would last "
    "as long as the audio (a wrong Frame Time shows here), and the span the take was cut to under its --overlap "
    "rule. The same rows are the view `alignment` (gesturedb sql \"SELECT * FROM alignment\").")


def add_parser(subparsers, command: str | None = None) -> None:
    """Register `report` and its reports."""
    p = subparsers.add_parser("report", help="reports over the warehouse (alignment)",
                              description="Reports over the warehouse.")
    reports = p.add_subparsers(dest="report", required=True, metavar="REPORT")
    a = reports.add_parser("alignment", help="motion, audio and transcript lengths of every take",
                           description=ALIGNMENT_DESCRIPTION)
    add_warehouse_option(a)
    a.add_argument("--plot", type=Path, metavar="PNG",
                   help="where to draw audio and words against motion duration per take (default: "
                        "alignment.png in the current folder)")
    a.add_argument("--no-plot", action="store_true", help="print the table only")
    a.add_argument("--only-mismatched", action="store_true",
                   help="only takes whose audio or words differ from the motion by more than 1 s, or whose "
                        "Frames: header differs from the frames the file holds")
    a.add_argument("--format", choices=["table", "csv", "json"], default="table", help="output format")
    a.add_argument("--max-rows", type=int, default=40, help="rows shown in table format")
    a.set_defaults(run=run_alignment, command_name="report alignment")


def run_alignment(args: argparse.Namespace) -> int:
    """Print the alignment view and write its plot."""
    from warehouse.catalog import query

    at_least("--max-rows", args.max_rows, 1)
    wh = existing_warehouse(args.warehouse)
    where = (" WHERE abs(audio_minus_motion_s) > 1 OR abs(coalesce(words_minus_motion_s, 0)) > 1 "
             "OR header_extra <> 0" if args.only_mismatched else "")
    table = query(wh, f"SELECT * FROM alignment{where}")
    print_result(table, args.format, args.max_rows if args.format == "table" else max(table.num_rows, 1))
    if not args.no_plot and table.num_rows:
        from gesturedb.plots import alignment_plot

        path = output_file("--plot", args.plot or Path("alignment.png"))
        alignment_plot(table.to_pydict(), path)
        print(f"plot: {path}")
    return 0
