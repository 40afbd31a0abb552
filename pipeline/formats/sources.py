"""A take's source files by role, BEAT's folder layout, and file fingerprints."""
from __future__ import annotations

import hashlib
import json
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

from pipeline.beat.names import speaker_id_of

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


def discover_takes(root: str | Path, speakers: set[int] | None = None) -> list[TakeSource]:
    """List the takes under a BEAT root `<root>/<speaker>/<take>.<ext>`, sorted by take id."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"source folder {root} does not exist or is not a folder")
    grouped: dict[tuple[str, str], dict[str, Path]] = {}
    for path in sorted(root.rglob("*")):
        role = ROLES.get(path.suffix.lower())
        if role is None or not path.is_file() or path.name.startswith("."):
            continue
        speaker_dir = path.parent.name if path.parent != root else ""
        if speakers is not None and speaker_id_of(path.stem) not in speakers:
            continue
        grouped.setdefault((path.stem, speaker_dir), {})[role] = path
    takes = [TakeSource(stem, spk, {r: files.get(r) for r in ROLES.values()})
             for (stem, spk), files in grouped.items()]
    return sorted(takes, key=lambda t: t.take_id)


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
