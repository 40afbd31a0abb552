"""GENEA 2023 (Talking With Hands): `<split>/<role>/{bvh,wav,tsv}/<prefix>_<role>.*` and `<split>/metadata.csv`.

Both agents of a conversation are takes (take id = the file stem, e.g. `trn_2023_v0_000_main-agent`), each with
its speaker id (and finger flag) from metadata.csv as published: `prefix,main-agent_id,main-agent_has_fingers,
interloctr_id,interloctr_has_fingers`. The split is the folder: trn -> train, val -> val, tst -> test; the test folder
ships the main agent's speech without motion (the challenge's inputs), so a take without BVH there is not one.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from pipeline.contract import SAMPLE_RATE
from pipeline.datasets.assemble import TakeParts, assemble_take, whole_take
from pipeline.datasets.options import IngestOptions
from pipeline.datasets.processed import ProcessedTake, TakeIdentity, TakeWarning
from pipeline.datasets.recipe import Recipe, register
from pipeline.errors import AudioError, BvhError, DatasetError, TextGridError
from pipeline.formats.audio import load_audio
from pipeline.formats.bvh import read_bvh
from pipeline.formats.metadata_csv import csv_records
from pipeline.formats.sources import Prepared, TakeSource, prepared, walk_files
from pipeline.formats.word_tsv import read_word_tsv
from pipeline.motion.joint_maps import GENEA2023

SPLIT_FOLDERS = {"trn": "train", "val": "val", "tst": "test"}
ROLES = ("main-agent", "interloctr")
KINDS = {"bvh": ".bvh", "wav": ".wav", "tsv": ".tsv"}  # a role's sub-folder -> the extension of its files
# metadata.csv as the challenge publishes it (genea_challenge_2023 dataset/README.md, "Files"; the organisers'
# baseline genea-workshop/2023_ivi_baseline process_data.py reads the same header and column order)
METADATA_COLUMNS = ("prefix", "main-agent_id", "main-agent_has_fingers", "interloctr_id", "interloctr_has_fingers")
# The baseline compares with finger_incl; the dataset README spells it fingers_incl: either is read
FINGERS = {"finger_incl": True, "fingers_incl": True, "finger_excl": False, "fingers_excl": False}


@dataclass(frozen=True)
class Agent:
    """One side of a recording as metadata.csv states it."""

    speaker_id: int  # the actor's numeric id, the same in every split
    has_fingers: bool  # finger motion captured (finger_incl); without it the fingers hold a T-pose


def read_metadata(path: Path) -> dict[str, dict[str, Agent]]:
    """prefix -> {role: Agent} from a split's metadata.csv (header prefix, main-agent_id,
    main-agent_has_fingers, interloctr_id, interloctr_has_fingers, as published)."""
    if not path.is_file():
        raise DatasetError(path, f"metadata.csv is missing (columns {','.join(METADATA_COLUMNS)})")
    out: dict[str, dict[str, Agent]] = {}
    for n, value in csv_records(path, METADATA_COLUMNS, "not GENEA 2023's metadata.csv"):
        agents = {}
        for role in ROLES:
            speaker, fingers = value[f"{role}_id"], value[f"{role}_has_fingers"]
            if not speaker.isdigit():
                raise DatasetError(path, f"{role}_id {speaker!r} is not a numeric speaker id", line=n)
            if fingers not in FINGERS:
                raise DatasetError(path, f"{role}_has_fingers {fingers!r}: expected finger_incl or "
                                         f"finger_excl", line=n)
            agents[role] = Agent(int(speaker), FINGERS[fingers])
        if value["prefix"] in out:
            raise DatasetError(path, f"prefix {value['prefix']} has a second row", line=n)
        out[value["prefix"]] = agents
    return out


def split_folders(root: Path) -> list[Path]:
    """The split folders (trn, val, tst) of a GENEA 2023 root, or the root itself when it is one of them."""
    found = [root / d for d in SPLIT_FOLDERS if (root / d).is_dir()]
    if not found and root.name in SPLIT_FOLDERS and any((root / r).is_dir() for r in ROLES):
        return [root]
    return found


def prepare_genea2023(root: str | Path, speakers: set[int] | None = None) -> Prepared:
    """The takes of a GENEA 2023 folder: every agent's BVH with its WAV and TSV, split by folder."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"source folder {root} does not exist or is not a folder")
    folders = split_folders(root)
    if not folders:
        raise FileNotFoundError(f"{root}: not a GENEA 2023 folder (no {', '.join(SPLIT_FOLDERS)} folders in it)")
    takes, read = [], []
    for split_dir in folders:
        roles = [r for r in ROLES if (split_dir / r).is_dir()]
        if not roles:
            raise DatasetError(split_dir, f"not a GENEA 2023 split: no {' or '.join(f'{r}/' for r in ROLES)} folder")
        metadata_csv = split_dir / "metadata.csv"
        metadata = read_metadata(metadata_csv)
        read.append(metadata_csv)
        for role in roles:
            base = split_dir / role
            if not any((base / kind).is_dir() for kind in KINDS):
                raise DatasetError(base, f"no {', '.join(f'{k}/' for k in KINDS)} folder in it")
            stems = {p.stem for kind, ext in KINDS.items() for p in (base / kind).glob(f"*{ext}")
                     if p.is_file() and not p.name.startswith(".")}
            for stem in sorted(stems):
                files = {"bvh": base / "bvh" / f"{stem}.bvh", "wav": base / "wav" / f"{stem}.wav",
                         "words": base / "tsv" / f"{stem}.tsv"}
                files = {r: (p if p.is_file() else None) for r, p in files.items()}
                if files["bvh"] is None and split_dir.name == "tst":
                    continue  # the challenge's test inputs: speech to generate for, no motion to store
                files["metadata"] = metadata_csv  # the take's speaker: a changed row is a changed take
                agent = metadata.get(stem.removesuffix(f"_{role}"), {}).get(role)
                takes.append(TakeSource(stem, split_dir.name, files, meta={
                    "speaker_id": agent.speaker_id if agent else 0, "has_fingers": agent.has_fingers if agent else None,
                    "split": SPLIT_FOLDERS[split_dir.name], "role": role, "listed": agent is not None,
                    "metadata": str(metadata_csv)}))
    return prepared(takes, walk_files(root), speakers, read=tuple(read))


def detect_genea2023(root: Path) -> int:
    """2 when a trn, val or tst folder holds main-agent/, interloctr/ or metadata.csv (or the folder is one)."""
    splits = [root / d for d in SPLIT_FOLDERS] + ([root] if root.name in SPLIT_FOLDERS else [])
    marks = [s / r for s in splits for r in ROLES] + [s / "metadata.csv" for s in splits]
    return 2 if any(p.exists() for p in marks) else 0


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
    return assemble_take(TakeParts(identity, source, bvh, str(bvh_path), GENEA2023, load_audio(wav, SAMPLE_RATE),
                                   str(wav), starts, ends, words, str(tsv), warnings=warnings), options,
                         whole_take(str(source.meta["split"])))


GENEA_2023 = register(Recipe(
    name="genea2023", title="GENEA Challenge 2023 (Talking With Hands 16.2M)",
    layout="<root>/{trn,val,tst}/{main-agent,interloctr}/{bvh,wav,tsv}/<prefix>_<role>.*, <root>/<split>/metadata.csv",
    joint_map=GENEA2023, source_fps="30 (BVH Frame Time)", words="tsv/<take>.tsv: start, end, word per line",
    split_rules=("folders",), splits="folders: trn -> train, val -> val, tst -> test",
    prepare=prepare_genea2023, process=process_genea2023_take, detect=detect_genea2023))
