"""A take's source files by role and what a dataset folder holds (`Prepared`), whatever the dataset's layout.

Each recipe (pipeline/datasets/<name>) scans its own layout into these; file fingerprints are in
pipeline/formats/fingerprints.py.
"""
from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path


@dataclass(frozen=True)
class TakeSource:
    """The source files of one take, by role; a role whose file is absent maps to None."""

    take_id: str
    speaker_dir: str
    files: dict[str, Path | None] = field(hash=False)
    # what a recipe's layout says of the take beyond its files (speaker from its name or metadata, split folder,
    # style); `speaker_id` in it is the take's speaker
    meta: dict[str, object] = field(default_factory=dict, hash=False, compare=False)

    def path(self, role: str) -> Path | None:
        """The file of one role (bvh, wav, textgrid, semantic, emotion), or None."""
        return self.files.get(role)

    @property
    def speaker_id(self) -> int:
        """The speaker of the take: the recipe's (in `meta`), else its folder's name when that is a number, else 0."""
        if isinstance(self.meta.get("speaker_id"), int):
            return int(self.meta["speaker_id"])
        return int(self.speaker_dir) if self.speaker_dir.isdigit() else 0


@dataclass
class Prepared:
    """What a recipe's `prepare` found in a dataset folder: its takes, and the files that belong to no take.

    Iterating, `len` and indexing go to the takes, so a Prepared reads like the list of them."""

    takes: list[TakeSource]
    skipped: list[Path] = field(default_factory=list)  # files no take reads: a README, .DS_Store, a stray .txt
    speakers: tuple[int, ...] = ()  # every speaker the folder has takes of, before a --speakers filter
    notes: list[str] = field(default_factory=list)  # what the folder holds beyond its takes, one line each

    def __len__(self) -> int:
        return len(self.takes)

    def __iter__(self):
        return iter(self.takes)

    def __getitem__(self, i):
        return self.takes[i]


def walk_files(root: Path) -> list[Path]:
    """Every file under root, sorted; hidden folders (.git, .ipynb_checkpoints) are not entered."""
    out = []
    for folder, dirs, files in os.walk(root):
        dirs[:] = [d for d in dirs if not d.startswith(".")]
        out += [Path(folder) / name for name in files]
    return sorted(out)


def holds_files(root: Path) -> bool:
    """True when a folder holds a file that is not hidden, at any depth (stops at the first)."""
    for _, dirs, files in os.walk(root):
        dirs[:] = [d for d in dirs if not d.startswith(".")]
        if any(not name.startswith(".") for name in files):
            return True
    return False


def prepared(takes: list[TakeSource], files: list[Path], speakers: set[int] | None = None,
             read: tuple[Path | None, ...] = (), notes: list[str] | None = None) -> Prepared:
    """A folder's takes (of `speakers`, when given), sorted by take id, and the files under it that are not
    takes': neither one of a take's files nor `read` (metadata the recipe read), nor named like a take
    (`<take>.json` beside BEAT's takes: files of a take that ingest does not use)."""
    used = {p for t in takes for p in t.files.values() if p is not None} | {p for p in read if p is not None}
    ids = {t.take_id for t in takes}
    skipped = [p for p in files if p not in used and p.stem not in ids]
    everyone = sorted(takes, key=lambda t: t.take_id)
    chosen = everyone if speakers is None else [t for t in everyone if t.speaker_id in speakers]
    return Prepared(chosen, skipped, tuple(sorted({t.speaker_id for t in everyone})), list(notes or []))
