"""GENEA 2023 (Talking With Hands): `<split>/<role>/{bvh,wav,tsv}/<prefix>_<role>.*` and `<split>/metadata.csv`.

Both agents of a conversation are takes (take id = the file stem, e.g. `trn_2023_v0_000_main-agent`), each with
its speaker from metadata.csv. The split is the folder: trn -> train, val -> val, tst -> test; the test folder
ships the main agent's speech without motion (the challenge's inputs), so a take without BVH there is not one.
"""
from __future__ import annotations

import csv
import re
from pathlib import Path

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
from pipeline.errors import AudioError, BvhError, DatasetError, TextGridError
from pipeline.formats.audio import load_audio
from pipeline.formats.bvh import read_bvh
from pipeline.formats.sources import TakeSource
from pipeline.formats.word_tsv import read_word_tsv
from pipeline.motion.joint_maps import GENEA2023

SPLIT_FOLDERS = {"trn": "train", "val": "val", "tst": "test"}
ROLES = ("main-agent", "interloctr")
_ID = re.compile(r"(\d+)\s*$")


def read_metadata(path: Path) -> dict[str, dict[str, int]]:
    """prefix -> {role: speaker id} from a split's metadata.csv (prefix, fingers, id, fingers, id; header optional)."""
    if not path.is_file():
        raise DatasetError(path, "metadata.csv is missing (prefix, main-agent fingers, main-agent speaker id, "
                                 "interlocutor fingers, interlocutor speaker id)")
    with open(path, newline="", encoding="utf-8-sig") as f:
        rows = [r for r in csv.reader(f) if any(c.strip() for c in r)]
    if rows and not rows[0][0].strip().lower().startswith(("trn", "val", "tst")):
        rows = rows[1:]  # a header row
    out = {}
    for n, row in enumerate(rows, start=1):
        ids = [_ID.search(c) for c in (row[2], row[4])] if len(row) >= 5 else [None]
        if not all(ids):
            raise DatasetError(path, f"row {n} {','.join(row)!r}: expected prefix,fingers,speaker id,fingers,speaker id")
        out[row[0].strip()] = {"main-agent": int(ids[0].group(1)), "interloctr": int(ids[1].group(1))}
    return out


def prepare_genea2023(root: str | Path, speakers: set[int] | None = None) -> list[TakeSource]:
    """The takes of a GENEA 2023 folder: every agent's BVH with its WAV and TSV, split by folder."""
    root = Path(root)
    found = [d for d in SPLIT_FOLDERS if (root / d).is_dir()]
    if not found:
        raise FileNotFoundError(f"{root}: not a GENEA 2023 folder (no {', '.join(SPLIT_FOLDERS)} folders in it)")
    takes = []
    for folder in found:
        metadata = read_metadata(root / folder / "metadata.csv")
        for role in ROLES:
            base = root / folder / role
            stems = {p.stem for sub in ("bvh", "wav", "tsv") for p in (base / sub).glob("*") if p.is_file()}
            for stem in sorted(stems):
                files = {"bvh": base / "bvh" / f"{stem}.bvh", "wav": base / "wav" / f"{stem}.wav",
                         "words": base / "tsv" / f"{stem}.tsv"}
                files = {r: (p if p.is_file() else None) for r, p in files.items()}
                if files["bvh"] is None and folder == "tst":
                    continue  # the challenge's test inputs: speech to generate for, no motion to store
                prefix = stem.removesuffix(f"_{role}")
                speaker = metadata.get(prefix, {}).get(role)
                if speakers is not None and speaker not in speakers:
                    continue
                takes.append(TakeSource(stem, folder, files, meta={
                    "speaker_id": speaker if speaker is not None else 0, "split": SPLIT_FOLDERS[folder],
                    "role": role, "listed": speaker is not None, "metadata": str(root / folder / "metadata.csv")}))
    return sorted(takes, key=lambda t: t.take_id)


def process_genea2023_take(source: TakeSource, options: IngestOptions = IngestOptions(split_rule="folders")
                           ) -> ProcessedTake:
    """Read one GENEA 2023 take; raises an InputError subclass naming the bad file."""
    bvh_path, wav, tsv = source.path("bvh"), source.path("wav"), source.path("words")
    base = Path(str(source.meta["metadata"])).parent / str(source.meta["role"])
    if not source.meta.get("listed"):
        raise DatasetError(str(source.meta["metadata"]), f"{source.take_id} has no row (its speaker is unknown)")
    if bvh_path is None:
        raise BvhError(base / "bvh" / f"{source.take_id}.bvh", "missing BVH file for this take")
    if wav is None:
        raise AudioError(base / "wav" / f"{source.take_id}.wav", "missing WAV file for this take")
    if tsv is None:
        raise TextGridError(base / "tsv" / f"{source.take_id}.tsv", "missing word timings for this take")
    bvh = read_bvh(bvh_path)
    warnings = [TakeWarning(str(bvh_path), "bvh", "dropped an incomplete last data line")] if bvh.incomplete_tail else []
    starts, ends, words = read_word_tsv(tsv)
    speaker = int(source.meta["speaker_id"])
    identity = TakeIdentity(source.take_id, "genea2023", speaker, f"ID_{speaker}", "english", True)
    take = assemble_take(TakeParts(identity, source, bvh, str(bvh_path), GENEA2023, load_audio(wav, SAMPLE_RATE),
                                   str(wav), starts, ends, words, str(tsv), warnings=warnings), options)
    take.splits = [SplitRange(str(source.meta["split"]), 0.0, take.duration_s)]
    return take


GENEA_2023 = register(Recipe(
    name="genea2023", title="GENEA Challenge 2023 (Talking With Hands 16.2M)",
    layout="<root>/{trn,val,tst}/{main-agent,interloctr}/{bvh,wav,tsv}/<prefix>_<role>.*, <root>/<split>/metadata.csv",
    joint_map=GENEA2023, source_fps="30 (BVH Frame Time)", words="tsv/<take>.tsv: start, end, word per line",
    split_rules=("folders",), splits="folders: trn -> train, val -> val, tst -> test",
    prepare=prepare_genea2023, process=process_genea2023_take))
