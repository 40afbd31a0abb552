"""Export layouts: gesturedb's per-sequence npz files, one HDF5 file, and BEAT2's folder of SMPL-X archives.

Pure: sequences arrive as arrays (warehouse/exports.py gathers them) and leave as files. Every key, shape, dtype
and unit of the npz and HDF5 layouts is listed in README ("Exports"); the BEAT2 layout is BEAT2's own
(`smplxflame_30/`, `wave16k/`, `textgrid/`, `train_test_split.csv`), so that `ingest --dataset beat2` and BEAT2's
loaders read it back. The formats' registry (names, what --out is, whole takes or sequences) is
pipeline/formats/export_formats.py.
"""
from __future__ import annotations

import csv
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np

from pipeline.contract import FPS, SAMPLE_RATE
from pipeline.formats.audio import write_wav
from pipeline.formats.smplx import SmplxMotion, write_smplx_motion
from pipeline.formats.textgrid import IntervalTier, TextGrid, write_textgrid

LAYOUT_NAME = "gesturedb-export"
LAYOUT_VERSION = 1
MANIFEST = "manifest.csv"
MANIFEST_COLUMNS = ("file", "take_id", "speaker_id", "split", "start_frame", "n_frames", "start_s", "end_s")
ENCODER_GROUPS = ("gesture", "phase", "audio", "text")  # the encoders a sequence's derived arrays come from
PHASE_KEYS = ("phase", "frequency", "amplitude", "offset")
BEAT2_SPLIT_CSV = "train_test_split.csv"
BEAT2_SPLIT_TYPES = ("train", "val", "test", "additional")  # what BEAT2's csv (and its loaders) accept


class NamedJoints(Protocol):
    """What a layout writes of a joint map (pipeline.motion.joint_maps.JointMap is one): formats sit below motion,
    so they name the fields they read rather than import the class."""

    @property
    def name(self) -> str: ...

    @property
    def joints(self) -> tuple[str, ...]: ...  # BEAT names of the upper-body joints the poses hold

    @property
    def source_joints(self) -> tuple[str, ...]: ...  # the same joints as the dataset names them


@dataclass
class ExportSequence:
    """One split range of a take, with every array the npz and HDF5 layouts hold."""

    take_id: str
    speaker_id: int
    split: str
    start_frame: int  # first 60 fps frame of the range in its take
    poses: np.ndarray  # (F, 9 J) float32 row-major local rotation matrices
    joint_map: NamedJoints
    audio: np.ndarray  # (S,) float32 at SAMPLE_RATE, the range's samples
    word_start: np.ndarray  # (W,) float64 seconds from the range start
    word_end: np.ndarray
    words: list[str]
    # derived arrays (codes, code_offset, phase, frequency, amplitude, offset, audio_units, audio_unit_start_s,
    # text_embedding) by key, present only for the encoder groups in `encoder_ids`
    encoded: dict[str, np.ndarray] = field(default_factory=dict)
    encoder_ids: dict[str, str] = field(default_factory=dict)  # group -> encoder_id

    @property
    def name(self) -> str:
        """`<take>_<start_frame>`: the npz file stem and the HDF5 group."""
        return f"{self.take_id}_{self.start_frame}"

    @property
    def n_frames(self) -> int:
        return int(self.poses.shape[0])

    @property
    def start_s(self) -> float:
        return self.start_frame / FPS

    @property
    def end_s(self) -> float:
        return (self.start_frame + self.n_frames) / FPS


def _strings(values) -> np.ndarray:
    """Fixed-width unicode (loads with allow_pickle=False); an empty list stays a (0,) string array."""
    values = [str(v) for v in values]
    return np.array(values, dtype=f"<U{max([1, *map(len, values)])}")


def sequence_arrays(seq: ExportSequence) -> dict[str, np.ndarray]:
    """Every key of one sequence: arrays, and 0-d arrays for the scalars (HDF5 attributes)."""
    arrays = {
        "poses": np.asarray(seq.poses, np.float32),
        "joints": _strings(seq.joint_map.joints),
        "source_joints": _strings(seq.joint_map.source_joints),
        "audio": np.asarray(seq.audio, np.float32),
        "word_start": np.asarray(seq.word_start, np.float64),
        "word_end": np.asarray(seq.word_end, np.float64),
        "words": _strings(seq.words),
    }
    arrays.update(seq.encoded)
    scalars = {
        "take_id": np.array(seq.take_id), "speaker_id": np.array(seq.speaker_id, np.int32),
        "split": np.array(seq.split), "joint_map": np.array(seq.joint_map.name),
        "fps": np.array(FPS, np.int32), "sample_rate": np.array(SAMPLE_RATE, np.int32),
        "start_frame": np.array(seq.start_frame, np.int64), "start_s": np.array(seq.start_s),
        "end_s": np.array(seq.end_s), "layout": np.array(LAYOUT_NAME), "layout_version": np.array(LAYOUT_VERSION),
        **{f"{g}_encoder_id": np.array(seq.encoder_ids[g]) for g in ENCODER_GROUPS if g in seq.encoder_ids},
    }
    return {**arrays, **scalars}


def _manifest_row(file: str, seq: ExportSequence) -> dict[str, object]:
    return {"file": file, "take_id": seq.take_id, "speaker_id": seq.speaker_id, "split": seq.split,
            "start_frame": seq.start_frame, "n_frames": seq.n_frames, "start_s": repr(seq.start_s),
            "end_s": repr(seq.end_s)}


def write_manifest(path: Path, rows: list[dict[str, object]]) -> Path:
    """The manifest csv: one row per sequence (file or HDF5 group, take, split, frames, seconds)."""
    with open(path, "w", newline="", encoding="utf-8") as f:
        writer = csv.DictWriter(f, fieldnames=MANIFEST_COLUMNS)
        writer.writeheader()
        writer.writerows(rows)
    return path


class NpzWriter:
    """`<out>/<take>_<start_frame>.npz` per sequence, then `<out>/manifest.csv` on close."""

    def __init__(self, out: Path):
        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.rows: list[dict[str, object]] = []

    def add(self, seq: ExportSequence) -> Path:
        """Write one sequence's file."""
        path = self.out / f"{seq.name}.npz"
        with open(path, "wb") as fh:  # a handle keeps np.savez from appending another .npz
            np.savez(fh, **sequence_arrays(seq))
        self.rows.append(_manifest_row(path.name, seq))
        return path

    def close(self, complete: bool = True) -> Path:
        """Write the manifest (not after a failed export: no manifest, no finished export); returns its path."""
        path = self.out / MANIFEST
        return write_manifest(path, self.rows) if complete else path


class H5Writer:
    """One HDF5 file: a group per sequence (datasets for arrays, attributes for scalars) and a manifest beside it."""

    def __init__(self, path: Path, manifest: Path | None = None):
        import h5py

        self.path = Path(path)
        self.manifest = Path(manifest) if manifest is not None else h5_manifest_path(self.path)
        self.file = h5py.File(self.path, "w")
        self.file.attrs.update({"layout": LAYOUT_NAME, "layout_version": LAYOUT_VERSION, "fps": FPS,
                                "sample_rate": SAMPLE_RATE})
        self.rows: list[dict[str, object]] = []

    def add(self, seq: ExportSequence) -> str:
        """Write one sequence's group."""
        import h5py

        group = self.file.create_group(seq.name)
        for key, value in sequence_arrays(seq).items():
            if value.ndim == 0:
                group.attrs[key] = value.item() if value.dtype.kind != "U" else str(value)
            elif value.dtype.kind == "U":
                group.create_dataset(key, data=value.astype(object), dtype=h5py.string_dtype())
            else:
                group.create_dataset(key, data=value)
        self.rows.append(_manifest_row(seq.name, seq))
        return seq.name

    def close(self, complete: bool = True) -> Path:
        """Close the file and, unless the export failed, write the manifest (`<file>.manifest.csv` unless another
        path was given); returns the HDF5 path."""
        self.file.close()
        if complete:
            write_manifest(self.manifest, self.rows)
        return self.path


def h5_manifest_path(path: Path) -> Path:
    """`<file>.manifest.csv` beside an HDF5 export."""
    path = Path(path)
    return path.with_name(path.name + "." + MANIFEST)


# ---------------------------------------------------------------- BEAT2
# (the archive of a take's stored poses is made in pipeline/motion/smplx_poses.py: it needs the motion stage)

def word_tier(starts: np.ndarray, ends: np.ndarray, words: list[str], duration_s: float) -> IntervalTier:
    """A `words` IntervalTier covering [0, duration_s]: the words, empty intervals in the gaps between them."""
    order = np.argsort(np.asarray(starts, np.float64), kind="stable")
    s = np.clip(np.asarray(starts, np.float64)[order], 0.0, duration_s)
    e = np.clip(np.asarray(ends, np.float64)[order], s, duration_s)
    e = np.minimum(e, np.r_[s[1:], duration_s])  # overlapping words would make a tier that runs backwards
    n = len(s)
    lo, hi = np.empty(2 * n + 1), np.empty(2 * n + 1)
    lo[0::2], hi[0::2] = np.r_[0.0, e], np.r_[s, duration_s]  # gap k: from the end of word k-1 to word k
    lo[1::2], hi[1::2] = s, e
    labels = np.full(2 * n + 1, "", dtype=object)
    labels[1::2] = [str(words[i]) for i in order]
    keep = hi - lo > 1e-9  # no zero-length gaps between abutting words
    keep[1::2] = True  # a word stays even when it has no length
    return IntervalTier("words", lo[keep], hi[keep], list(labels[keep]), 0.0, float(duration_s))


@dataclass
class Beat2Take:
    """One take of a BEAT2 export: its archive, its speech and words, and its split type."""

    take_id: str
    split: str
    motion: SmplxMotion
    audio: np.ndarray  # (S,) float32 at SAMPLE_RATE
    word_start: np.ndarray
    word_end: np.ndarray
    words: list[str]


class Beat2Writer:
    """`<out>/smplxflame_30/<take>.npz`, `wave16k/<take>.wav`, `textgrid/<take>.TextGrid`; the split csv on close."""

    def __init__(self, out: Path):
        self.out = Path(out)
        for sub in ("smplxflame_30", "wave16k", "textgrid"):
            (self.out / sub).mkdir(parents=True, exist_ok=True)
        self.rows: list[tuple[str, str]] = []

    def add(self, take: Beat2Take) -> Path:
        """Write one take's three files; returns the archive's path."""
        if take.split not in BEAT2_SPLIT_TYPES:
            raise ValueError(f"take {take.take_id} is in split {take.split!r}, which BEAT2's {BEAT2_SPLIT_CSV} "
                             f"cannot say (its types are {', '.join(BEAT2_SPLIT_TYPES)})")
        archive = write_smplx_motion(self.out / "smplxflame_30" / f"{take.take_id}.npz", take.motion)
        write_wav(self.out / "wave16k" / f"{take.take_id}.wav", np.asarray(take.audio, np.float32), SAMPLE_RATE,
                  "PCM_16")
        duration = max(len(take.audio) / SAMPLE_RATE, take.motion.n_frames / take.motion.fps)
        tier = word_tier(take.word_start, take.word_end, take.words, duration)
        write_textgrid(self.out / "textgrid" / f"{take.take_id}.TextGrid", TextGrid(0.0, duration, {"words": tier}))
        self.rows.append((take.take_id, take.split))
        return archive

    def close(self) -> Path:
        """Write `train_test_split.csv` (id,type); returns the export folder."""
        with open(self.out / BEAT2_SPLIT_CSV, "w", newline="", encoding="utf-8") as f:
            writer = csv.writer(f)
            writer.writerow(("id", "type"))
            writer.writerows(self.rows)
        return self.out
