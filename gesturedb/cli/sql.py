"""`gesturedb sql`: one read-only SQL statement against the warehouse catalog."""
from __future__ import annotations

import argparse

from gesturedb.cli.common import add_warehouse_option, at_least, existing_warehouse, print_result

DESCRIPTION = "Run one SQL statement on the warehouse (read-only; WAREHOUSE/catalog.sqlite)."


def described() -> str:
    """The description with every table and ready view the lake holds, from their registries."""
    from schemas import TABLES
    from warehouse.views import CATALOG_TABLES, VIEWS

    return (f"{DESCRIPTION} Tables: {', '.join([*TABLES, *CATALOG_TABLES])}. Ready views: {', '.join(VIEWS)}. "
            "What each column holds: SELECT * FROM column_docs WHERE object_name = 'alignment' (table comments: "
            "duckdb_tables(), duckdb_views()).")


class _ListsObjects(argparse.HelpFormatter):
    """Fills in the tables and views only when --help is printed (importing the schemas costs 0.2 s)."""

    def add_text(self, text):
        super().add_text(described() if text == DESCRIPTION else text)


def add_parser(subparsers, command: str | None = None) -> None:
    """Register `sql` and `snapshots` (the command named, or both)."""
    if command in (None, "sql"):
        _add_sql(subparsers)
    if command in (None, "snapshots"):
        _add_snapshots(subparsers)


def _add_sql(subparsers) -> None:
    p = subparsers.add_parser("sql", help="run SQL against the warehouse catalog", description=DESCRIPTION,
                              formatter_class=_ListsObjects)
    p.add_argument("query", help='e.g. "SELECT * FROM split_minutes"')
    add_warehouse_option(p)
    p.add_argument("--format", choices=["table", "csv", "json"], default="table", help="output format")
    p.add_argument("--max-rows", type=int, default=40, help="rows shown in table format")
    past = p.add_mutually_exclusive_group()
    past.add_argument("--snapshot", type=int, help="query the warehouse as it was at this snapshot id")
    past.add_argument("--at", help="query the warehouse as it was at this time, e.g. '2026-12-16 14:00:00+00'")
    p.set_defaults(run=run)


def _add_snapshots(subparsers) -> None:
    s = subparsers.add_parser("snapshots", help="list the warehouse's snapshots and the runs that made them",
                              description="Every snapshot of the warehouse: id, time, what changed and the run "
                                          "that made it (ingest, encode, train, ...). `gesturedb sql --snapshot N` "
                                          "and `gesturedb train --snapshot N` read the warehouse as it was then.")
    add_warehouse_option(s)
    s.add_argument("--format", choices=["table", "csv", "json"], default="table", help="output format")
    s.add_argument("--max-rows", type=int, default=40, help="rows shown in table format")
    s.set_defaults(run=run_snapshots)


def run(args: argparse.Namespace) -> int:
    """`gesturedb sql`: the result on stdout; a DuckDB error is one line on stderr."""
    from warehouse.catalog import query

    import duckdb

    at_least("--max-rows", args.max_rows, 1)
    statements = len(duckdb.extract_statements(args.query)) if args.query.strip() else 0
    if statements > 1:  # DuckDB would run them all and return the last result only
        raise ValueError(f"the query holds {statements} SQL statements; `gesturedb sql` runs one and prints its "
                         "result: run them one at a time")
    wh = existing_warehouse(args.warehouse)
    print_result(query(wh, args.query, snapshot=args.snapshot, at=args.at), args.format, args.max_rows)
    return 0


def run_snapshots(args: argparse.Namespace) -> int:
    """`gesturedb snapshots`: one row per snapshot, oldest first."""
    from warehouse.lake import snapshots

    at_least("--max-rows", args.max_rows, 1)
    wh = existing_warehouse(args.warehouse)
    table = snapshots(wh.connection())
    print_result(table, args.format, max(args.max_rows, table.num_rows) if args.format != "table" else args.max_rows)
    return 0
