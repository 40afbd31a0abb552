"""A take's source files by role, BEAT's folder layout, and file fingerprints."""
from __future__ import annotations

import hashlib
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
