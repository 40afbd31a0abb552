"""BEAT v0.2.1's folder layout `<root>/<speaker>/<take>.{bvh,wav,TextGrid,txt,csv}`: the scan into takes, and
how surely a folder has that layout."""
from __future__ import annotations

import os
from pathlib import Path

from pipeline.datasets.beat.names import is_take_name, speaker_id_of
from pipeline.errors import DatasetError
from pipeline.formats.sources import Prepared, TakeSource, prepared, walk_files

# File roles of one take; BEAT's `.json` (facial blendshapes) is not used by the gesture pipeline.
ROLES = {".bvh": "bvh", ".wav": "wav", ".textgrid": "textgrid", ".txt": "semantic", ".csv": "emotion"}
BEAT_MEDIA = ("bvh", "wav", "textgrid")  # a take has one of these; label files (.txt, .csv) alone are not a take
_MEDIA_SUFFIXES = (".bvh", ".wav", ".textgrid")


def beat_take_source(stem: str, speaker_dir: str, files: dict[str, Path | None],
                     meta: dict[str, object] | None = None) -> TakeSource:
    """A take of BEAT-named files (BEAT's, BEAT2's): its speaker is the one its name starts with (`2_scott_...` -> 2)
    when it has one, otherwise its folder's number (as TakeSource says)."""
    speaker = speaker_id_of(stem)
    return TakeSource(stem, speaker_dir, files, meta={**(meta or {}), **({} if speaker is None else
                                                                        {"speaker_id": speaker})})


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
    takes = [beat_take_source(stem, spk, {r: found.get(r) for r in ROLES.values()})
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


def _beat_names(folder: Path) -> list[str]:
    """Stems of the BEAT-named media files directly in a folder."""
    try:
        with os.scandir(folder) as entries:
            return [Path(e.name).stem for e in entries if e.is_file()
                    and Path(e.name).suffix.lower() in _MEDIA_SUFFIXES and is_take_name(Path(e.name).stem)]
    except OSError:
        return []


def detect_beat(root: Path) -> int:
    """2: speaker folders named by id holding that speaker's BEAT-named takes (`2/2_scott_0_1_1.bvh`);
    1: BEAT-named BVH/WAV/TextGrid files in the folder or one folder down; 0: none."""
    score = 1 if _beat_names(root) else 0
    try:
        with os.scandir(root) as entries:
            folders = sorted(Path(e.path) for e in entries if e.is_dir() and not e.name.startswith("."))
    except OSError:
        return 0
    for folder in folders:
        names = _beat_names(folder)
        if names and folder.name.isdigit() and any(speaker_id_of(n) == int(folder.name) for n in names):
            return 2
        score = max(score, 1 if names else 0)
    return score
