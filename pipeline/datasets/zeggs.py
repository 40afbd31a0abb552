"""ZEGGS (Ubisoft La Forge's ZeroEGGS): one speaker, 60 fps BVH and WAV per take in 19 styles, no transcripts.

The dataset unpacks to `data/original/` (raw captures), `data/clean/` (audio and motion trimmed to the acting
and aligned) and `data/info.csv`, one row per capture as published: `audio_filename` (`001_Neutral_0.wav`),
`anim_bvh` (`001_Neutral_0.bvh`, `001_Neutral_0_mirror.bvh` for the mirrored capture), `style`, `validation`
(TRUE/FALSE) and timecodes. A clean take is named after its capture with the length ratio it was written at:
`001_Neutral_0_x_1_0` is `001_Neutral_0.bvh` at ratio 1.0. The style (info.csv's) is stored as the take's
emotion.

Split rules: `info` (the default) is ZEGGS' own, info.csv's `validation` column as its data_pipeline.py reads
it: TRUE -> val, else train (ZEGGS defines no test set). `style` holds out takes of every style: per style, its
last capture by name is test, the one before it val (styles with 3+ captures), the rest train; a capture and its
mirror share their split. A folder without info.csv whose take names carry ZEGGS styles still lands, each take
with a warning: style from its name, split by `style`.
"""
from __future__ import annotations

import csv
import dataclasses
import os
import re
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.contract import SAMPLE_RATE
from pipeline.datasets.assemble import TakeParts, assemble_take, whole_take
from pipeline.datasets.options import IngestOptions
from pipeline.datasets.processed import ProcessedTake, TakeIdentity, TakeWarning
from pipeline.datasets.recipe import Recipe, register
from pipeline.errors import AudioError, BvhError, DatasetError
from pipeline.formats.audio import load_audio
from pipeline.formats.bvh import read_bvh
from pipeline.formats.metadata_csv import csv_records
from pipeline.formats.sources import Prepared, TakeSource, prepared, walk_files
from pipeline.motion.joint_maps import BEAT as BEAT_JOINTS

SPEAKER_ID = 1  # one actress recorded every take
INFO = "info.csv"
# The columns ingest reads of ZEGGS' data/info.csv (ubisoft/ubisoft-laforge-ZeroEGGS; it has timecode columns too)
INFO_COLUMNS = ("audio_filename", "anim_bvh", "style", "validation")
SPLIT_RULES = ("info", "style")
TRUTH = {"true": True, "false": False, "1": True, "0": False}  # pandas reads TRUE/FALSE as booleans
# <nnn>_<Style>_<k>, then _mirror for a mirrored capture, then _x_<ratio> for a clean take (ratio 1.0 -> 1_0)
_NAME = re.compile(r"^(?P<capture>\d{3}_(?P<style>[A-Za-z]+)_\d+)(?P<mirror>_mirror)?(?P<ratio>_x_\d+_\d+)?$")


@dataclass(frozen=True)
class Capture:
    """One row of info.csv."""

    anim: str  # anim_bvh without .bvh: the key a take is matched by
    audio_filename: str
    style: str
    validation: bool
    line: int


def read_info(path: Path) -> dict[str, Capture]:
    """anim_bvh stem -> its row, from ZEGGS' info.csv as published (header audio_filename, ..., style, ...,
    anim_bvh, validation; values may carry trailing spaces)."""
    out: dict[str, Capture] = {}
    for n, value in csv_records(path, INFO_COLUMNS, "not ZEGGS' info.csv"):
        if not value["anim_bvh"] or not value["style"]:
            raise DatasetError(path, f"a row without {'anim_bvh' if not value['anim_bvh'] else 'style'}", line=n)
        if value["validation"].lower() not in TRUTH:
            raise DatasetError(path, f"validation {value['validation']!r}: expected TRUE or FALSE", line=n)
        anim = Path(value["anim_bvh"]).stem
        if anim in out:
            raise DatasetError(path, f"anim_bvh {value['anim_bvh']} has a second row (line {out[anim].line})",
                               line=n)
        out[anim] = Capture(anim, value["audio_filename"], value["style"], TRUTH[value["validation"].lower()], n)
    return out


def capture_of(take_id: str) -> str:
    """The info.csv key (anim_bvh stem) of a take: its name without the clean take's `_x_<ratio>`."""
    return re.sub(r"_x_\d+_\d+$", "", take_id)


def recording_of(take_id: str) -> str:
    """A capture without its mirror: the unit the `style` rule splits, so that a take and its mirror agree."""
    return capture_of(take_id).removesuffix("_mirror")


def name_style(take_id: str) -> str | None:
    """The style a ZEGGS take name carries (`001_Neutral_0_x_1_0` -> Neutral), or None."""
    m = _NAME.match(take_id)
    return m["style"] if m else None


def style_splits(styles: dict[str, str]) -> dict[str, str]:
    """Split rule `style` over take -> style: per style, the last recording by name is test, the one before
    val (3+ recordings), the others train; every take of a recording (it and its mirror) shares its split."""
    by_style: dict[str, list[str]] = {}
    for take, style in styles.items():
        recordings = by_style.setdefault(style.lower(), [])
        if recording_of(take) not in recordings:
            recordings.append(recording_of(take))
    split = {}
    for recordings in by_style.values():
        recordings.sort()
        for i, r in enumerate(recordings):
            back = len(recordings) - i
            split[r] = "test" if back == 1 and len(recordings) > 1 else "val" if back == 2 and len(recordings) > 2 \
                else "train"
    return {take: split[recording_of(take)] for take in styles}


def zeggs_folders(root: Path) -> tuple[Path, Path | None]:
    """The folder of takes (`root/clean/` when there is one, else root) and info.csv: in the takes' folder,
    in root, or beside the takes' folder (`data/info.csv` for `data/clean/`); None when there is none."""
    takes = root / "clean" if (root / "clean").is_dir() else root
    for folder in (takes, root, takes.parent):
        if (folder / INFO).is_file():
            return takes, folder / INFO
    return takes, None


def prepare_zeggs(root: str | Path, speakers: set[int] | None = None) -> Prepared:
    """The takes of a ZEGGS folder: every BVH (or WAV) under it, with the WAV of its name or info.csv's
    audio_filename beside it, matched to its info.csv row by anim_bvh."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"source folder {root} does not exist or is not a folder")
    folder, info_csv = zeggs_folders(root)
    info = read_info(info_csv) if info_csv else {}
    files = walk_files(folder)
    stems: dict[str, dict[str, Path]] = {}
    for p in files:
        if p.suffix.lower() in (".bvh", ".wav") and not p.name.startswith("."):
            stems.setdefault(p.stem, {})[p.suffix.lower()] = p
    if info_csv is None and stems and not any(name_style(s) for s in stems):
        raise DatasetError(folder, f"not a ZEGGS folder: no {INFO} in it or beside it, and no take name carries a "
                                   f"ZEGGS style (<nnn>_<Style>_<k>, e.g. 001_Neutral_0_x_1_0), such as "
                                   f"{min(stems)}")
    styles = {}
    for stem in stems:
        row = info.get(capture_of(stem))
        styles[stem] = row.style if row else name_style(stem) or "unknown"
    by_style = style_splits(styles)
    takes = []
    for stem, found in sorted(stems.items()):
        row = info.get(capture_of(stem))
        bvh, wav = found.get(".bvh"), found.get(".wav")
        if wav is None and row is not None and row.audio_filename and bvh is not None:
            shared = bvh.parent / row.audio_filename  # original/'s mirrored captures share their capture's WAV
            wav = shared if shared.is_file() else None
        takes.append(TakeSource(stem, "", {"bvh": bvh, "wav": wav, "metadata": info_csv}, meta={
            "speaker_id": SPEAKER_ID, "style": styles[stem], "split_style": by_style[stem],
            "split_info": None if row is None else "val" if row.validation else "train",
            "info": str(info_csv) if info_csv else None, "folder": str(folder)}))
    return prepared(takes, files, speakers, read=(info_csv,))


def detect_zeggs(root: Path) -> int:
    """2: an info.csv with ZEGGS' anim_bvh column in the folder or beside it; 1: BVH/WAV files named as ZEGGS
    names its takes (in the folder or its clean/); 0: neither."""
    folder, info_csv = zeggs_folders(root)
    if info_csv is not None:
        try:
            with open(info_csv, newline="", encoding="utf-8-sig") as f:
                if "anim_bvh" in [c.strip() for c in next(csv.reader(f), [])]:
                    return 2
        except (OSError, UnicodeDecodeError):
            pass
    try:
        with os.scandir(folder) as entries:
            return int(any(e.is_file() and Path(e.name).suffix.lower() in (".bvh", ".wav")
                           and name_style(Path(e.name).stem) for e in entries))
    except OSError:
        return 0


def _split(source: TakeSource, rule: str, warnings: list[TakeWarning], file: str) -> tuple[str, str]:
    """(split, the rule that gave it) of a take, adding a warning for what its folder could not say."""
    if rule not in SPLIT_RULES:
        raise ValueError(f"unknown split rule {rule!r} for ZEGGS; choose one of {', '.join(SPLIT_RULES)}")
    info, style = source.meta.get("info"), source.meta["style"]
    if info is None:
        warnings.append(TakeWarning(file, "dataset", f"no {INFO} in {source.meta['folder']} or beside it: style "
                                    f"{style!r} read from the take name, split by the style rule (ZEGGS' own "
                                    f"split, info.csv's validation column, is unknown)"))
        return str(source.meta["split_style"]), "style"
    if source.meta["split_info"] is None:
        if rule == "info":
            raise DatasetError(info, f"no row has anim_bvh {capture_of(source.take_id)}.bvh (take "
                                     f"{source.take_id}): its split (the validation column) is unknown")
        warnings.append(TakeWarning(file, "dataset", f"not listed in {info}: style {style!r} read from the take "
                                                     f"name"))
    return str(source.meta["split_info" if rule == "info" else "split_style"]), rule


def process_zeggs_take(source: TakeSource, options: IngestOptions = IngestOptions(split_rule="info")) -> ProcessedTake:
    """Read one ZEGGS take (no words); raises an InputError subclass naming the bad file."""
    bvh_path, wav = source.path("bvh"), source.path("wav")
    folder = next((p.parent for p in (bvh_path, wav) if p is not None), Path("."))
    if bvh_path is None:
        raise BvhError(folder / f"{source.take_id}.bvh", "missing BVH file for this take")
    if wav is None:
        raise AudioError(folder / f"{source.take_id}.wav", "missing WAV file for this take")
    warnings: list[TakeWarning] = []
    split, rule = _split(source, options.split_rule, warnings, str(bvh_path))
    m = _NAME.match(source.take_id)
    if m is not None and not m["ratio"]:
        warnings.append(TakeWarning(str(bvh_path), "dataset", "a raw capture (original/): its audio and motion are "
                                    "not trimmed to the acting and aligned, as clean/'s <take>_x_1_0 files are"))
    bvh = read_bvh(bvh_path)
    if bvh.incomplete_tail:
        warnings.append(TakeWarning(str(bvh_path), "bvh", "dropped an incomplete last data line"))
    identity = TakeIdentity(source.take_id, "zeggs", SPEAKER_ID, "zeggs", "english", False,
                            str(source.meta.get("style", "unknown")).lower())
    none = np.zeros(0)
    # the takes and splits rows say which rule the split came from (style, when info.csv could not say)
    stated = options if rule == options.split_rule else dataclasses.replace(options, split_rule=rule)
    return assemble_take(TakeParts(identity, source, bvh, str(bvh_path), BEAT_JOINTS, load_audio(wav, SAMPLE_RATE),
                                   str(wav), none, none, [], None, warnings=warnings), stated, whole_take(split))


ZEGGS = register(Recipe(
    name="zeggs", title="ZEGGS (ZeroEGGS)",
    layout="<root>/[clean/]<take>.bvh + <take>.wav, info.csv (audio_filename, anim_bvh, style, validation) in "
           "<root> or beside the takes' folder",
    joint_map=BEAT_JOINTS, source_fps="60 (BVH Frame Time)", words="none (ZEGGS has no transcripts)",
    split_rules=SPLIT_RULES,
    splits="info: info.csv's validation column (TRUE -> val, else train), as ZEGGS' data_pipeline.py; style: per "
           "style the last capture is test, the one before val, the rest train",
    prepare=prepare_zeggs, process=process_zeggs_take, detect=detect_zeggs))
