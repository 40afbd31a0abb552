"""The formats `gesturedb export` writes, a registry: what each writes and which options it takes.

The writers are pipeline/formats/exports.py's (numpy, h5py); this module imports nothing, so that the command
line builds --format and checks the options against it before anything heavy loads. A new format is a
`register_format` here, its writer in pipeline/formats/exports.py and its gathering in warehouse/exports.py.
"""
from __future__ import annotations

from dataclasses import dataclass

OUT_KINDS = ("folder", "file")  # ExportFormat.out


@dataclass(frozen=True)
class ExportFormat:
    """One export format: what it writes, what --out names and whether it holds whole takes."""

    name: str
    help: str  # what it writes, for --help
    out: str  # "folder": a new or empty folder; "file": one file
    # whole takes in a dataset's own layout, to ingest again: no encoder output (--no-encoded is moot), at any
    # frame rate up to the warehouse's (--fps). False: one sequence per split range, encoder output included
    whole_takes: bool = False

    def __post_init__(self) -> None:
        if self.out not in OUT_KINDS:
            raise ValueError(f"export format {self.name}: out {self.out!r} is not one of {', '.join(OUT_KINDS)}")


EXPORT_FORMATS: dict[str, ExportFormat] = {}


def register_format(fmt: ExportFormat) -> ExportFormat:
    """Add a format to the registry (or replace the one of its name)."""
    EXPORT_FORMATS[fmt.name] = fmt
    return fmt


def export_format(name: str) -> ExportFormat:
    """The format of this name, or a ValueError naming the formats there are."""
    try:
        return EXPORT_FORMATS[name]
    except KeyError:
        raise ValueError(f"unknown export format {name!r}; formats are {', '.join(EXPORT_FORMATS)}") from None


def formats_where(whole_takes: bool) -> list[str]:
    """The names of the formats that write whole takes (or, False, sequences)."""
    return [name for name, fmt in EXPORT_FORMATS.items() if fmt.whole_takes == whole_takes]


register_format(ExportFormat("npz", "a file per sequence", out="folder"))
register_format(ExportFormat("h5", "one HDF5 file", out="file"))
register_format(ExportFormat("beat2", "BEAT2's SMPL-X layout", out="folder", whole_takes=True))
