"""The `gesturedb` command: one module per command group, a dispatch table, and one-line errors.

Each module in COMMANDS registers its command(s) with `add_parser(subparsers, name)`, and each command's
parser carries `run`, a function `run(args) -> int` that checks the arguments before it starts a flow.
"""
from __future__ import annotations

import argparse
import logging
import os
import sys

import flows.settings  # noqa: F401  (environment first: telemetry off, no progress bars; before any check's imports)
from gesturedb.cli import demo, encoders, export, generate, ingest, maintain, preview, report, sql, stats

EPILOG = "Run `gesturedb COMMAND --help` for each command's options. README.md has ready SQL queries."
DESCRIPTION = ("Gesture datasets (BEAT, BEAT2, GENEA 2023, ZEGGS): mocap, audio and words -> a DuckLake warehouse "
               "(Parquet files, SQLite catalog, snapshots), for QPGesture-style gesture search.")

# Command name -> the module that registers and runs it, in the order `gesturedb --help` lists them.
COMMANDS = {
    "ingest": ingest,
    "demo": demo,
    "train": encoders,
    "encode": encoders,
    "stats": stats,
    "report": report,
    "generate": generate,
    "evaluate": generate,
    "preview": preview,
    "sql": sql,
    "snapshots": sql,
    "maintain": maintain,
    "export": export,
    "schedule": ingest,
}


def build_parser() -> argparse.ArgumentParser:
    """The argument parser of every subcommand."""
    parser = argparse.ArgumentParser(prog="gesturedb", epilog=EPILOG, description=DESCRIPTION)
    parser.add_argument("--debug", action="store_true",
                        help="on an error, show the full traceback instead of one line")
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    for name, module in COMMANDS.items():
        module.add_parser(sub, name)
    return parser


def is_user_error(exc: BaseException) -> bool:
    """Errors caused by the arguments or the data they name, shown as one line rather than a traceback."""
    from pipeline.errors import InputError
    if isinstance(exc, (InputError, ValueError, FileNotFoundError, NotADirectoryError)):
        return True
    return type(exc).__module__.startswith(("duckdb", "_duckdb"))  # SQL and catalog errors


def one_line(exc: BaseException) -> str:
    """The message of an error on one line (DuckDB's multi-line messages and their ^ markers joined)."""
    lines = [line.strip() for line in str(exc).splitlines()]
    return " ".join(line for line in lines if line.strip("^ ")) or type(exc).__name__


class _HideUserErrorTracebacks(logging.Filter):
    """Drops Prefect's log of a flow or task run that raised a user error: `main` reports it in one line."""

    def filter(self, record: logging.LogRecord) -> bool:
        exc = record.exc_info[1] if record.exc_info else None
        return exc is None or not is_user_error(exc)


def hide_prefect_user_error_tracebacks() -> None:
    """Keep Prefect from logging a traceback for an error that `main` prints as one line (not with --debug)."""
    for name in ("prefect.flow_runs", "prefect.task_runs"):
        logger = logging.getLogger(name)
        if not any(isinstance(f, _HideUserErrorTracebacks) for f in logger.filters):
            logger.addFilter(_HideUserErrorTracebacks())


def command_name(args: argparse.Namespace) -> str:
    """`ingest`, `stats codes`, ...: what error lines start with after `gesturedb`."""
    return getattr(args, "command_name", None) or args.command


def main(argv: list[str] | None = None) -> int:
    """Entry point of the console script: 0 on success, 1 when some takes failed, 2 on a bad argument."""
    args = build_parser().parse_args(argv)
    # Prefect's per-task INFO lines would drown the progress lines; PREFECT_LOGGING_LEVEL=INFO brings them back.
    os.environ.setdefault("PREFECT_LOGGING_LEVEL", "WARNING")
    if not args.debug:
        hide_prefect_user_error_tracebacks()
    try:
        return args.run(args)
    except BrokenPipeError:  # `gesturedb sql ... | head` stopped reading: no traceback for that either
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1
    except Exception as exc:
        if args.debug or not is_user_error(exc):
            raise
        print(f"gesturedb {command_name(args)}: {one_line(exc)}", file=sys.stderr)
        return 2
