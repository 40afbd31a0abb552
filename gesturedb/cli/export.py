"""`gesturedb export`: a split's sequences as npz files or one HDF5 file, or SMPL-X takes in BEAT2's own layout."""
from __future__ import annotations

import argparse
from pathlib import Path

from gesturedb.cli.common import add_warehouse_option, existing_warehouse, output_file, positive, speakers
from pipeline.formats.export_formats import EXPORT_FORMATS, export_format, formats_where

DESCRIPTION = (
    "Writes one sequence per split range of a take (a take BEAT cuts in halves gives two) with its poses, audio, "
    "words and, once encoded, the newest encoders' codes, phase, audio units and text contexts. --format npz: "
    "OUT/<take>_<start_frame>.npz per sequence and OUT/manifest.csv; h5: one HDF5 file OUT, a group per sequence "
    "(scalars as attributes) and OUT.manifest.csv; beat2: whole SMPL-X takes (a warehouse ingested with --dataset "
    "beat2) as OUT/smplxflame_30/<take>.npz, wave16k/<take>.wav, textgrid/<take>.TextGrid and train_test_split.csv, "
    "which `gesturedb ingest OUT --dataset beat2` and BEAT2's loaders read. README: Exports lists every key.")


def add_parser(subparsers, command: str | None = None) -> None:
    """Register `export`."""
    p = subparsers.add_parser("export", help="write a split as npz, HDF5 or BEAT2 files", description=DESCRIPTION)
    add_warehouse_option(p)
    p.add_argument("--format", choices=list(EXPORT_FORMATS), required=True,
                   help=", ".join(f"{name} ({fmt.help})" for name, fmt in EXPORT_FORMATS.items()))
    p.add_argument("--split", help="the split to export (train, val, test, ...; default: every split)")
    p.add_argument("--speakers", type=speakers, help="only these speakers, e.g. 2,10")
    p.add_argument("--snapshot", type=int, help="export the warehouse as it was at this snapshot "
                                                "(`gesturedb snapshots`; default: now)")
    folders = [name for name, fmt in EXPORT_FORMATS.items() if fmt.out == "folder"]
    files = [name for name, fmt in EXPORT_FORMATS.items() if fmt.out == "file"]
    p.add_argument("--out", type=Path, required=True, metavar="DIR_OR_FILE",
                   help=f"{' and '.join(folders)}: a new or empty folder; {' and '.join(files)}: the file to write")
    p.add_argument("--no-encoded", action="store_true",
                   help=f"{' and '.join(formats_where(False))}: leave out codes, phase, audio units and text contexts")
    p.add_argument("--fps", type=float,
                   help=f"{' and '.join(formats_where(True))}: the archives' frame rate (default: the warehouse's "
                        "60; 30 as BEAT2 ships, every second frame)")
    p.add_argument("--force", action="store_true",
                   help="replace a folder that holds files, or an existing h5 file (only once the new export "
                        "is whole)")
    p.set_defaults(run=run)


def check_out(fmt: str, out: Path, force: bool) -> None:
    """A folder (npz, beat2) that is absent or empty, or an h5 file whose folder exists, unless --force."""
    if export_format(fmt).out == "file":
        output_file("--out", out)
        if out.exists() and not force:
            raise ValueError(f"--out {out} exists; give a new file name, or --force to replace it")
        return
    if out.exists() and not out.is_dir():
        raise NotADirectoryError(f"--out {out} is a file; --format {fmt} writes a folder")
    if out.is_dir() and any(out.iterdir()) and not force:
        raise ValueError(f"--out {out} is not empty; give a new folder, or --force to replace it")


def check_not_over_warehouse(out: Path, warehouse) -> None:
    """--out must not be the warehouse's folder or hold it: replacing --out would delete the warehouse."""
    root = Path(str(warehouse))
    if "://" in str(warehouse) or not root.exists():
        return
    out, root = out.resolve(), root.resolve()
    if root == out or out in root.parents:
        raise ValueError(f"--out {out} holds the warehouse {root}; give another folder")


def run(args: argparse.Namespace) -> int:
    """Check every option, then gather and write the export (into a temporary beside --out, renamed into place
    once it is whole: a failure leaves --out as it was)."""
    from pipeline.contract import FPS

    fmt = export_format(args.format)
    takes, sequences = formats_where(True), formats_where(False)
    if args.fps is not None and not fmt.whole_takes:
        raise ValueError(f"--fps is for --format {' or '.join(takes)} ({' and '.join(sequences)} hold the "
                         f"warehouse's {FPS} fps frames)")
    positive("--fps", args.fps)
    if args.fps is not None and args.fps > FPS:
        raise ValueError(f"--fps {args.fps:g} is above the warehouse's {FPS} fps; choose {FPS} or less")
    if args.no_encoded and fmt.whole_takes:
        raise ValueError(f"--no-encoded is for --format {' or '.join(sequences)} ({' and '.join(takes)} holds no "
                         "encoder output)")
    check_out(args.format, args.out, args.force)
    check_not_over_warehouse(args.out, args.warehouse)
    wh = existing_warehouse(args.warehouse)
    if args.snapshot is not None:
        from warehouse.lake import check_snapshot

        check_snapshot(wh.connection(), args.snapshot)
    from warehouse.exports import export_warehouse

    summary = export_warehouse(wh, args.format, args.out, args.split, args.speakers, args.snapshot,
                               encoded=not args.no_encoded, fps=args.fps or FPS)
    what = "" if fmt.whole_takes else f"{summary.sequences} sequence(s) of "
    encoders = ", ".join(f"{g} {e}" for g, e in summary.encoder_ids.items())
    print(f"wrote {what}{summary.takes} take(s), {summary.seconds:.1f} s, to {summary.path}"
          + (f" (encoders: {encoders})" if encoders else ""))
    return 0
