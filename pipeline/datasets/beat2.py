"""BEAT2 (`beat_english_v2.0.0/`): 30 fps SMPL-X archives, 16 kHz WAV, TextGrids, semantic labels, a split csv.

The archive's 55 axis-angle rotations become a BVH-shaped motion on the SMPL-X kinematic tree (channels
Z, X, Y rotation in degrees, root translation in cm), so resampling, the joint map and BVH output work as for
every other dataset; no body model is needed for rotations. Bone lengths (for positions: metrics, previews)
come from the SMPL-X model file the user names (`--smplx-model`); without it the skeleton's offsets are zero
and the takes say positions are unavailable.
"""
from __future__ import annotations

import csv
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from pipeline.contract import SAMPLE_RATE
from pipeline.datasets.assemble import TakeParts, assemble_take, whole_take
from pipeline.datasets.beat.layout import beat_take_source
from pipeline.datasets.beat.names import take_type_of
from pipeline.datasets.beat.process import beat_identity, take_name
from pipeline.datasets.options import IngestOptions
from pipeline.datasets.processed import ProcessedTake
from pipeline.datasets.recipe import Recipe, register
from pipeline.errors import AudioError, DatasetError, MotionError, TextGridError
from pipeline.formats.annotations import read_semantic_labels
from pipeline.formats.audio import load_audio
from pipeline.formats.bvh import Bvh
from pipeline.formats.smplx import SMPLX_JOINTS, SMPLX_PARENTS, SmplxMotion, read_smplx_motion, smplx_rest_joints
from pipeline.formats.sources import Prepared, TakeSource, prepared, walk_files
from pipeline.formats.textgrid import read_textgrid, word_intervals
from pipeline.motion.joint_maps import SMPLX
from pipeline.motion.rotations import matrix_to_euler

FOLDER = "beat_english_v2.0.0"
SPLIT_CSV = "train_test_split.csv"
SPLIT_TYPES = ("train", "val", "test", "additional")  # BEAT2's csv types; `additional` is EMAGE's extra data
_ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition", "Zrotation", "Xrotation", "Yrotation")
_CHANNELS = ("Zrotation", "Xrotation", "Yrotation")
SMPLX_MODEL_HELP = ("positions need the SMPL-X body model: register at https://smpl-x.is.tue.mpg.de, download "
                    "SMPLX_NEUTRAL_2020.npz and re-ingest with --smplx-model PATH")


def dataset_folder(root: Path) -> Path:
    """The folder that holds `smplxflame_30/`: `root` itself or its `beat_english_v2.0.0/`."""
    for folder in (root, root / FOLDER):
        if (folder / "smplxflame_30").is_dir():
            return folder
    raise DatasetError(root, f"not a BEAT2 folder: no smplxflame_30/ in it or in {FOLDER}/")


def read_split_csv(path: Path) -> dict[str, str]:
    """take id -> split type of BEAT2's `train_test_split.csv`, as published: a header `id,type`, then one
    row per take with type train, val, test or additional (PantoMatrix's loaders read it so)."""
    if not path.is_file():
        raise DatasetError(path, "BEAT2's split list is missing (columns id,type)")
    with open(path, newline="", encoding="utf-8-sig") as f:
        reader = csv.reader(f)
        header = [c.strip() for c in next(reader, [])]
        if "id" not in header or "type" not in header:
            raise DatasetError(path, f"expected the header id,type, got {','.join(header) or 'an empty file'}")
        i, t = header.index("id"), header.index("type")
        out: dict[str, str] = {}
        for n, row in enumerate(reader, start=2):
            if not any(c.strip() for c in row):
                continue
            if len(row) <= max(i, t):
                raise DatasetError(path, f"expected id,type, got {','.join(row)!r}", line=n)
            take, split = row[i].strip(), row[t].strip()
            if split not in SPLIT_TYPES:
                raise DatasetError(path, f"take {take}: unknown split type {split!r}; BEAT2's are "
                                         f"{', '.join(SPLIT_TYPES)}", line=n)
            if out.get(take, split) != split:
                raise DatasetError(path, f"take {take} is listed as {out[take]} and as {split}", line=n)
            out[take] = split
    return out


def prepare_beat2(root: str | Path, speakers: set[int] | None = None) -> Prepared:
    """The takes of a BEAT2 folder: one per `smplxflame_30/*.npz`, with its audio, words, labels and split."""
    root = Path(root)
    if not root.is_dir():
        raise FileNotFoundError(f"source folder {root} does not exist or is not a folder")
    folder = dataset_folder(root)
    for sub, what in (("wave16k", "the takes' 16 kHz WAVs"), ("textgrid", "the takes' TextGrids")):
        if not (folder / sub).is_dir():
            raise DatasetError(folder, f"not a BEAT2 folder: no {sub}/ ({what}) beside smplxflame_30/")
    split_csv = folder / SPLIT_CSV
    splits = read_split_csv(split_csv)
    takes = []
    for npz in sorted((folder / "smplxflame_30").glob("*.npz")):
        if npz.name.startswith("."):
            continue
        take_id = npz.stem
        files = {"motion": npz, "wav": folder / "wave16k" / f"{take_id}.wav",
                 "textgrid": folder / "textgrid" / f"{take_id}.TextGrid", "semantic": folder / "sem" / f"{take_id}.txt"}
        files = {role: (p if p.is_file() else None) for role, p in files.items()}
        files["metadata"] = split_csv  # its split: a changed list is a changed take
        takes.append(beat_take_source(take_id, "", files, {"split": splits.get(take_id), "split_csv": str(split_csv)}))
    unarchived = sorted(set(splits) - {t.take_id for t in takes})
    notes = [(f"{len(unarchived)} take(s) listed in {split_csv} have no smplxflame_30/ archive "
              f"(e.g. {unarchived[0]}): not ingested")] if unarchived else []
    return prepared(takes, walk_files(folder), speakers, read=(split_csv,), notes=notes)


def detect_beat2(root: Path) -> int:
    """2 when the folder (or its beat_english_v2.0.0/) holds smplxflame_30/, else 0."""
    return 2 if any((folder / "smplxflame_30").is_dir() for folder in (root, root / FOLDER)) else 0


def smplx_to_bvh(motion: SmplxMotion, rest_joints: np.ndarray | None) -> Bvh:
    """The archive as a BVH-shaped motion: Z, X, Y Euler degrees per joint; root translation and offsets in cm."""
    n = motion.n_frames
    mats = Rotation.from_rotvec(motion.rotvecs.reshape(-1, 3)).as_matrix().reshape(n, len(SMPLX_JOINTS), 3, 3)
    euler = matrix_to_euler(mats, "ZXY")  # (T, 55, 3) in channel order Z, X, Y
    offsets = np.zeros((len(SMPLX_JOINTS), 3))
    if rest_joints is not None:
        parent = np.maximum(SMPLX_PARENTS, 0)
        offsets = 100.0 * np.where((SMPLX_PARENTS >= 0)[:, None], rest_joints - rest_joints[parent], rest_joints)
    # a BVH lists joints depth first; SMPL-X numbers them breadth first (both hips before the spine)
    order = _depth_first(SMPLX_PARENTS)
    new_index = np.empty_like(order)
    new_index[order] = np.arange(len(order))
    parents = np.where(SMPLX_PARENTS[order] >= 0, new_index[np.maximum(SMPLX_PARENTS[order], 0)], -1)
    columns = np.concatenate([100.0 * motion.trans, euler[:, order].reshape(n, -1)], axis=1)
    return Bvh(names=[SMPLX_JOINTS[j] for j in order], parents=parents.astype(np.int32), offsets=offsets[order],
               channels=[_ROOT_CHANNELS] + [_CHANNELS] * (len(SMPLX_JOINTS) - 1),
               end_site_parents=np.zeros(0, np.int32), end_site_offsets=np.zeros((0, 3)),
               frame_time=1.0 / motion.fps, header_frames=n, motion=columns.astype(np.float32))


def _depth_first(parents: np.ndarray) -> np.ndarray:
    """Joint indices in depth-first order (children in index order), the root first."""
    children: dict[int, list[int]] = {}
    for j, p in enumerate(parents.tolist()):
        children.setdefault(p, []).append(j)
    order, stack = [], list(reversed(children[-1]))
    while stack:  # 55 joints: a loop over the hierarchy, not over frames
        j = stack.pop()
        order.append(j)
        stack.extend(reversed(children.get(j, [])))
    return np.asarray(order)


def process_beat2_take(source: TakeSource, options: IngestOptions = IngestOptions(split_rule="csv")) -> ProcessedTake:
    """Read one BEAT2 take; raises an InputError subclass naming the bad file."""
    name = take_name(source)
    npz, wav, tg = source.path("motion"), source.path("wav"), source.path("textgrid")
    folder = Path(str(source.meta.get("split_csv", SPLIT_CSV))).parent
    if wav is None:
        raise AudioError(folder / "wave16k" / f"{source.take_id}.wav", "missing WAV file for this take")
    if tg is None:
        raise TextGridError(folder / "textgrid" / f"{source.take_id}.TextGrid", "missing TextGrid for this take")
    split = source.meta.get("split")
    if split is None:
        raise DatasetError(str(source.meta.get("split_csv", SPLIT_CSV)), f"take {source.take_id} is not listed")
    motion = read_smplx_motion(npz)
    if motion.n_frames < 2:
        raise MotionError(npz, f"only {motion.n_frames} frame(s)")
    rest = smplx_rest_joints(options.smplx_model, motion.betas) if options.smplx_model else None
    audio = load_audio(wav, SAMPLE_RATE)
    starts, ends, words = word_intervals(read_textgrid(tg), "words")
    labels = [read_semantic_labels(p)] if (p := source.path("semantic")) is not None else []
    return assemble_take(TakeParts(beat_identity(name, "beat2"), source, smplx_to_bvh(motion, rest), str(npz),
                                   SMPLX, audio, str(wav), starts, ends, words, str(tg), labels,
                                   has_positions=rest is not None), options, whole_take(str(split)))


BEAT2 = register(Recipe(
    name="beat2", title="BEAT2 (beat_english_v2.0.0)",
    layout="<root>/[beat_english_v2.0.0/]smplxflame_30/<take>.npz, wave16k/<take>.wav, textgrid/<take>.TextGrid, "
           "sem/<take>.txt, train_test_split.csv (id,type)",
    joint_map=SMPLX, source_fps="mocap_frame_rate of each archive (30)", words="textgrid/<take>.TextGrid",
    split_rules=("csv",), splits="csv: train_test_split.csv's type per take (train, val, test, additional)",
    prepare=prepare_beat2, process=process_beat2_take, detect=detect_beat2,
    take_type=take_type_of, smplx_model_help=SMPLX_MODEL_HELP))
