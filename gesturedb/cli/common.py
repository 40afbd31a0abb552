"""Options and checks shared by the commands: --warehouse, --speakers, argument checks, result tables.

Every check runs before a command starts a flow or loads a database, and raises ValueError,
FileNotFoundError, NotADirectoryError or an InputError whose message names the bad path or value;
`gesturedb.cli.main` turns it into one line on stderr.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path


def speakers(text: str) -> list[int]:
    """The --speakers type: comma-separated speaker ids like 2,10."""
    try:
        return [int(s) for s in text.split(",") if s.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"--speakers takes comma-separated speaker ids like 2,10, not {text!r}")


class KindNames:
    """The --kind metavar, `{gesture,phase,audio,text}` from the encoder registry, looked up only when help
    is shown (the registry imports torch)."""

    def __str__(self) -> str:
        from pipeline.encoders.registry import groups

        return "{" + ",".join(groups()) + "}"


def add_kind_option(p: argparse.ArgumentParser, help_text: str) -> None:
    """--kind, repeatable; its values are checked against the registry by `check_kinds`."""
    action = p.add_argument("--kind", action="append", help=help_text)
    action.metavar = KindNames()  # set after add_argument, which formats the metavar once to check it


def add_warehouse_option(p: argparse.ArgumentParser, help_text: str | None = "warehouse folder") -> None:
    p.add_argument("--warehouse", required=True, type=Path, help=help_text)


def add_location_options(p: argparse.ArgumentParser) -> None:
    """--catalog and --data: where a new warehouse's catalog and files go (recorded in its lake.json)."""
    p.add_argument("--catalog", help="catalog database: postgresql://USER:PASSWORD@HOST:PORT/DB (default: "
                                     "WAREHOUSE/catalog.sqlite)")
    p.add_argument("--data", help="files root: s3://BUCKET/PREFIX, with the usual AWS_* settings "
                                  "(AWS_ENDPOINT_URL for S3-compatible stores); default: the WAREHOUSE folder")


def add_runner_option(p: argparse.ArgumentParser) -> None:
    """--runner: where the flow's tasks run."""
    p.add_argument("--runner", default="threads",
                   help="threads (default), dask-local:N (a Dask cluster of N processes here) or "
                        "dask://HOST:PORT (a running Dask scheduler)")


def open_warehouse(args: argparse.Namespace, create: bool = True):
    """The --warehouse of a command that may create it, placed by --catalog/--data when given; `create=False`
    makes the same checks and writes nothing (a new warehouse's lake.json waits for the second call)."""
    from warehouse.store import Warehouse

    new_or_existing_dir("--warehouse", args.warehouse)
    return Warehouse.open(args.warehouse, getattr(args, "catalog", None), getattr(args, "data", None), create=create)


def check_runner(args: argparse.Namespace) -> None:
    """--runner must be one of its forms."""
    from flows.runners import parse_runner

    parse_runner(args.runner, getattr(args, "workers", 0) or 0)


# --- checks -------------------------------------------------------------------------------------------
def at_least(option: str, value: float | None, minimum: float) -> None:
    """Refuse a number below `minimum` (None: the option was not given)."""
    if value is not None and value < minimum:
        raise ValueError(f"{option} must be at least {minimum}, not {value}")


def positive(option: str, value: float | None) -> None:
    """Refuse a number that is not above zero (None: the option was not given)."""
    if value is not None and not value > 0:
        raise ValueError(f"{option} must be greater than 0, not {value}")


def check_kinds(kinds: list[str] | None) -> list[str]:
    """The --kind values, refused unless the encoder registry knows them (all groups when none)."""
    from pipeline.encoders.registry import check_kind_names

    return check_kind_names(kinds)  # groups or kind names, as the flows take them


def existing_dir(option: str, path: Path) -> Path:
    """A folder that must exist."""
    if not path.exists():
        raise FileNotFoundError(f"{option} {path} does not exist")
    if not path.is_dir():
        raise NotADirectoryError(f"{option} {path} is not a folder")
    return path


def existing_file(option: str, path: Path | None) -> Path | None:
    """A file that must exist (None: the option was not given)."""
    if path is None:
        return None
    if not path.exists():
        raise FileNotFoundError(f"{option} {path} does not exist")
    if not path.is_file():
        raise ValueError(f"{option} {path} is not a file")
    return path


def output_file(option: str, path: Path | None) -> Path | None:
    """A file to write: its folder must exist and it must not be a folder itself."""
    if path is None:
        return None
    if path.is_dir():
        raise ValueError(f"{option} {path} is a folder, not a file name")
    if not path.parent.is_dir():
        raise FileNotFoundError(f"{option} {path}: folder {path.parent} does not exist")
    return path


def new_or_existing_dir(option: str, path: Path | None) -> Path | None:
    """A folder that is created when absent, so only an existing file is refused."""
    if path is not None and path.exists() and not path.is_dir():
        raise NotADirectoryError(f"{option} {path} is a file, not a folder")
    return path


def existing_warehouse(path: Path):
    """The warehouse at --warehouse, refused unless ingest has made one there (catalog.sqlite or lake.json)."""
    from warehouse.store import Warehouse

    wh = Warehouse(path).require()
    from warehouse.catalog import build_catalog

    build_catalog(wh)  # a warehouse of an older schema version gets the new columns once, here
    return wh


def check_audio(option: str, path: Path, min_seconds: float = 0.0) -> None:
    """An audio file whose bytes name a known format, whose header decodes, and at least `min_seconds` long."""
    import soundfile as sf

    from pipeline.errors import AudioError
    from pipeline.formats.audio import sniff_audio_format

    existing_file(option, path)
    sniffed = sniff_audio_format(path)  # reads 12 bytes; an AudioError names the file and the problem
    try:
        info = sf.info(str(path))
    except (sf.LibsndfileError, RuntimeError, ValueError) as exc:
        raise AudioError(path, f"{sniffed} data cannot be decoded ({exc})") from None
    if info.samplerate > 0 and info.frames / info.samplerate < min_seconds:
        raise ValueError(f"{option} {path} is {info.frames / info.samplerate:.2f} s long; "
                         f"at least {min_seconds} s is needed")


def check_textgrid(option: str, path: Path | None) -> None:
    """A TextGrid that parses and has a words tier (None: the option was not given)."""
    from pipeline.formats.textgrid import read_textgrid, word_intervals

    if existing_file(option, path) is not None:
        word_intervals(read_textgrid(path))  # a TextGridError names the file and the problem


def check_encoder_ids(wh, encoder_ids: list[str] | None) -> None:
    """Every --encoder id must be an encoder of this warehouse."""
    from warehouse.models import find_encoder

    for encoder_id in encoder_ids or []:
        find_encoder(wh, "", encoder_id)  # ValueError listing the known ids


def check_split(wh, split: str, speaker_ids: list[int] | None) -> None:
    """The split must hold takes (of these speakers, when given)."""
    from warehouse.queries import split_segments

    if not split_segments(wh.connection(), split, speaker_ids):
        of = f" of speaker(s) {', '.join(map(str, speaker_ids))}" if speaker_ids else ""
        raise ValueError(f"no takes{of} in split {split!r} of warehouse {wh.root}")


# --- output -------------------------------------------------------------------------------------------
TABLE_WIDTH = 200  # characters of a printed table


def _rendered_width(table, max_rows: int) -> int:
    """About how wide DuckDB's box table of `table` is: each column as wide as its name or widest shown value."""
    shown = table.slice(0, max_rows)
    widths = []
    for name, col in zip(shown.column_names, shown.columns):
        values = [len(str(v)) for v in col.to_pylist()[:max_rows]]
        widths.append(max([len(name), len(str(col.type)), *values]) + 3)  # padding and the separator
    return sum(widths) + 1


def print_result(table, fmt: str, max_rows: int) -> None:
    """An Arrow table on stdout as a DuckDB box table, CSV or JSON."""
    if fmt == "csv":
        import pyarrow.csv as pacsv

        pacsv.write_csv(table, sys.stdout.buffer)
    elif fmt == "json":
        import json

        print(json.dumps(table.to_pylist(), default=str, indent=1))
    else:
        import duckdb

        con = duckdb.connect()
        con.register("result", table)
        con.sql("SELECT * FROM result").show(max_rows=max_rows, max_width=TABLE_WIDTH)
        if _rendered_width(table, max_rows) > TABLE_WIDTH:  # DuckDB leaves out middle columns to fit the width
            print(f"({table.num_columns} columns; some are left out above to fit {TABLE_WIDTH} characters: "
                  "--format csv or --format json shows every one)")
