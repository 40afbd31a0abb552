"""ZEGGS (Ubisoft La Forge's ZeroEGGS): one speaker, 60 fps BVH and WAV per take in 19 styles, no transcripts.

Take names are `<nnn>_<Style>_<k>_x_<a>_<b>`; the style (from `info.csv` where it lists the take, else from the
name) is stored as the take's emotion. ZEGGS defines no test set, so the split rule `style` holds out takes of
every style: its last take by name is test, the one before it val (styles with 3+ takes), the rest train.
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np

from pipeline.contract import SAMPLE_RATE
from pipeline.datasets.recipe import Recipe, register
from pipeline.datasets.take import (
    IngestOptions,
    ProcessedTake,
    SplitRange,
    TakeIdentity,
    TakeParts,
    TakeWarning,
    assemble_take,
)
from pipeline.errors import AudioError, BvhError, DatasetError
from pipeline.formats.audio import load_audio
from pipeline.formats.bvh import read_bvh
from pipeline.formats.sources import TakeSource
from pipeline.motion.joint_maps import BEAT as BEAT_JOINTS

SPEAKER_ID = 1  # one actress recorded every take


def read_styles(path: Path) -> dict[str, str]:
    """take name -> style from info.csv (a file/name column and a style column); {} when there is no info.csv."""
    if not path.is_file():
        return {}
    with open(path, newline="", encoding="utf-8-sig") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        return {}
    columns = {c.strip().lower(): c for c in rows[0] if c}
    name = next((columns[c] for c in ("file", "filename", "name", "take") if c in columns), None)
    style = columns.get("style")
    if name is None or style is None:
        raise DatasetError(path, f"expected a file (or name) column and a style column, got {', '.join(rows[0])}")
    return {Path(r[name].strip()).stem: r[style].strip() for r in rows if r[name]}


def style_of(take_id: str, styles: dict[str, str]) -> str:
    """A take's style: info.csv's, else the second field of its name."""
    parts = take_id.split("_")
    return styles.get(take_id) or (parts[1] if len(parts) > 1 else "unknown")


def style_splits(take_ids: list[str], styles: dict[str, str]) -> dict[str, str]:
    """Split rule `style`: per style, the last take by name is test, the one before val (3+ takes), others train."""
    out, by_style = {}, {}
    for t in sorted(take_ids):
        by_style.setdefault(style_of(t, styles), []).append(t)
    for members in by_style.values():
        for i, t in enumerate(members):
            back = len(members) - i
            out[t] = "test" if back == 1 and len(members) > 1 else "val" if back == 2 and len(members) > 2 else "train"
    return out


def prepare_zeggs(root: str | Path, speakers: set[int] | None = None) -> list[TakeSource]:
    """The takes of a ZEGGS folder: every BVH under it with the WAV of the same name beside it."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"source folder {root} does not exist or is not a folder")
    if speakers is not None and SPEAKER_ID not in speakers:
        return []
    info = next((p for p in (root / "info.csv", root.parent / "info.csv") if p.is_file()), root / "info.csv")
    styles = read_styles(info)
    stems = {}
    for p in sorted(root.rglob("*")):
        if p.suffix.lower() in (".bvh", ".wav") and p.is_file() and not p.name.startswith("."):
            stems.setdefault(p.stem, {})[p.suffix.lower()] = p
    splits = style_splits(list(stems), styles)
    return [TakeSource(stem, "", {"bvh": f.get(".bvh"), "wav": f.get(".wav")},
                       meta={"speaker_id": SPEAKER_ID, "split": splits[stem], "style": style_of(stem, styles)})
            for stem, f in sorted(stems.items())]


def process_zeggs_take(source: TakeSource, options: IngestOptions = IngestOptions(split_rule="style")) -> ProcessedTake:
    """Read one ZEGGS take (no words); raises an InputError subclass naming the bad file."""
    bvh_path, wav = source.path("bvh"), source.path("wav")
    folder = next((p.parent for p in (bvh_path, wav) if p is not None), Path("."))
    if bvh_path is None:
        raise BvhError(folder / f"{source.take_id}.bvh", "missing BVH file for this take")
    if wav is None:
        raise AudioError(folder / f"{source.take_id}.wav", "missing WAV file for this take")
    bvh = read_bvh(bvh_path)
    warnings = [TakeWarning(str(bvh_path), "bvh", "dropped an incomplete last data line")] if bvh.incomplete_tail else []
    identity = TakeIdentity(source.take_id, "zeggs", SPEAKER_ID, "zeggs", "english", False,
                            str(source.meta.get("style", "unknown")).lower())
    none = np.zeros(0)
    take = assemble_take(TakeParts(identity, source, bvh, str(bvh_path), BEAT_JOINTS, load_audio(wav, SAMPLE_RATE),
                                   str(wav), none, none, [], None, warnings=warnings), options)
    take.splits = [SplitRange(str(source.meta["split"]), 0.0, take.duration_s)]
    return take


ZEGGS = register(Recipe(
    name="zeggs", title="ZEGGS (ZeroEGGS)", layout="<root>/**/<take>.bvh + <take>.wav, <root>/info.csv (file, style)",
    joint_map=BEAT_JOINTS, source_fps="60 (BVH Frame Time)", words="none (ZEGGS has no transcripts)",
    split_rules=("style",), splits="style: per style, the last take is test, the one before val, the rest train",
    prepare=prepare_zeggs, process=process_zeggs_take))
