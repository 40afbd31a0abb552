"""A take's source files by role, what a dataset folder holds (`Prepared`), BEAT's folder layout, and file
fingerprints."""
from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from pipeline.beat.names import is_take_name, speaker_id_of
from pipeline.errors import DatasetError

# File roles of one take; BEAT's `.json` (facial blendshapes) is not used by the gesture pipeline.
ROLES = {".bvh": "bvh", ".wav": "wav", ".textgrid": "textgrid", ".txt": "semantic", ".csv": "emotion"}


@dataclass(frozen=True)
class TakeSource:
    """The source files of one take, by role; a role whose file is absent maps to None."""

    take_id: str
    speaker_dir: str
    files: dict[str, Path | None] = field(hash=False)
    # what a recipe's layout says of the take beyond its files (speaker from metadata, split folder, style)
    meta: dict[str, object] = field(default_factory=dict, hash=False, compare=False)

    def path(self, role: str) -> Path | None:
        """The file of one role (bvh, wav, textgrid, semantic, emotion), or None."""
        return self.files.get(role)

    @property
    def speaker_id(self) -> int:
        """The speaker of the take: the recipe's, else from its BEAT name, else its folder's name, else 0."""
        if isinstance(self.meta.get("speaker_id"), int):
            return int(self.meta["speaker_id"])
        from_name = speaker_id_of(self.take_id)
        if from_name is not None:
            return from_name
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


BEAT_MEDIA = ("bvh", "wav", "textgrid")  # a take has one of these; label files (.txt, .csv) alone are not a take


def scan_beat(root: str | Path, speakers: set[int] | None = None) -> Prepared:
    """The takes under a BEAT root `<root>/<speaker>/<take>.<ext>` and the files that are none of theirs.

    Files of one stem in one folder are one take if one of them is a BVH, WAV or TextGrid; a .txt or .csv
    with no such file beside it (a readme.txt) is not a take, nor is a file of another type (README.md,
    .DS_Store): those are skipped. Raises a DatasetError when the folder has media files but none of them
    is named as BEAT names its takes."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"source folder {root} does not exist or is not a folder")
    files = walk_files(root)
    grouped: dict[tuple[str, str], dict[str, Path]] = {}
    for path in files:
        role = ROLES.get(path.suffix.lower())
        if role is None or path.name.startswith("."):
            continue
        speaker_dir = path.parent.name if path.parent != root else ""
        grouped.setdefault((path.stem, speaker_dir), {})[role] = path
    takes = [TakeSource(stem, spk, {r: found.get(r) for r in ROLES.values()})
             for (stem, spk), found in grouped.items() if any(r in found for r in BEAT_MEDIA)]
    if takes and not any(is_take_name(t.take_id) for t in takes):
        example = next(p for p in takes[0].files.values() if p is not None)
        raise DatasetError(root, f"not a BEAT folder: none of its {len(takes)} BVH/WAV/TextGrid file name(s) is a "
                                 f"BEAT take name <speaker_id>_<name>_<type>_<start>_<end> (e.g. 2_scott_0_1_1), "
                                 f"such as {example.relative_to(root)}")
    return prepared(takes, files, speakers)


def discover_takes(root: str | Path, speakers: set[int] | None = None) -> list[TakeSource]:
    """List the takes under a BEAT root `<root>/<speaker>/<take>.<ext>`, sorted by take id."""
    return scan_beat(root, speakers).takes


def sha256_file(path: str | Path, chunk: int = 1 << 22) -> str:
    """Hex sha256 of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        while block := f.read(chunk):
            h.update(block)
    return h.hexdigest()


RACY_SECONDS = 2.0  # a file changed this close to its ingest may change again within one mtime tick: hash it


def source_hashes(source: TakeSource, known: str | None = None, now: float | None = None) -> tuple[dict, str]:
    """sha256 of each of a take's files, and the stat record (JSON) that lets a later run skip hashing them.

    `known` is the record an earlier ingest stored: a file whose absolute path, size and mtime (ns) are the
    same keeps its recorded hash, as git's index does; any other file is read and hashed. A file modified
    within RACY_SECONDS of `now` is recorded without a reusable stat."""
    previous = json.loads(known) if known else {}
    now = time.time() if now is None else now
    hashes: dict[str, str | None] = {}
    record: dict[str, list] = {}
    for role, path in source.files.items():
        if path is None:
            hashes[role] = None
            continue
        st = os.stat(path)
        stat = [os.path.abspath(path), st.st_size, st.st_mtime_ns]
        old = previous.get(role)
        hashes[role] = old[3] if old and old[:3] == stat and old[3] else sha256_file(path)
        racy = now - st.st_mtime_ns / 1e9 < RACY_SECONDS
        record[role] = [*stat, None if racy else hashes[role]]
    return hashes, json.dumps(record, sort_keys=True)
