"""Read what encoders and the search need from the warehouse as arrays, through the DuckDB catalog."""
from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from pipeline.contract import FRAMES_PER_CODE, frame_to_sample
from pipeline.datasets.processed import Skeleton
from pipeline.encoders.registry import EncoderInput, TrainingSet
from pipeline.motion.joint_maps import joint_map
from warehouse.lake import table_ref
from warehouse.queries import TakeInfo, split_segments
from warehouse.store import Warehouse


def list_takes(wh: Warehouse, speakers: list[int] | None = None, take_ids: list[str] | None = None,
               snapshot: int | None = None) -> list[TakeInfo]:
    """Committed takes (at a snapshot, or now), optionally of some speakers or ids, sorted by take id."""
    sql = f"SELECT take_id, speaker_id, commit_id, n_frames, duration_s FROM {table_ref('takes', snapshot)} WHERE true"
    params: list = []
    if speakers:
        sql += " AND list_contains(?, speaker_id)"
        params.append([int(s) for s in speakers])
    if take_ids is not None:
        sql += " AND list_contains(?, take_id)"
        params.append(list(take_ids))
    con = wh.connection()
    rows = con.execute(sql + " ORDER BY take_id", params).fetchall()
    return [TakeInfo(*r) for r in rows]


def load_poses(wh: Warehouse, take_ids: list[str], snapshot: int | None = None) -> dict[str, np.ndarray]:
    """Upper-body rotation-matrix frames (F, 9 x joints of the take's joint map) float32 of each take."""
    if not take_ids:
        return {}
    con = wh.connection()
    t = con.sql(f"SELECT take_id, rotmat FROM {table_ref('poses', snapshot)} WHERE list_contains($ids, take_id) "
                "ORDER BY take_id, frame", params={"ids": list(take_ids)}).to_arrow_table()
    ids = t.column("take_id").to_numpy(zero_copy_only=False)
    flat = np.array(t.column("rotmat").combine_chunks().flatten().to_numpy(), np.float32)  # writable copy
    frames = flat.reshape(len(ids), -1)
    starts = np.flatnonzero(np.r_[True, ids[1:] != ids[:-1]]) if len(ids) else np.array([], int)
    bounds = np.r_[starts, len(ids)]
    return {str(ids[a]): frames[a:b] for a, b in zip(bounds[:-1], bounds[1:])}


@dataclass
class TrainingData:
    """Motion segments of one split, and a fingerprint of exactly which take commits they came from."""

    segments: list[np.ndarray]
    takes: list[TakeInfo]
    fingerprint: str
    speakers: list[int]
    split: str

    @property
    def n_frames(self) -> int:
        return int(sum(len(s) for s in self.segments))


def training_poses(wh: Warehouse, split: str = "train", speakers: list[int] | None = None,
                   snapshot: int | None = None) -> TrainingData:
    """The pose segments of a split (at a snapshot, or now), for training motion encoders."""
    segs = split_segments(wh.connection(), split, speakers, snapshot)
    if not segs:
        raise ValueError(f"no takes in split {split!r}" + (f" for speakers {speakers}" if speakers else "")
                         + f" in {wh.root}")
    takes = sorted({t for t, _, _ in segs}, key=lambda t: t.take_id)
    poses = load_poses(wh, [t.take_id for t in takes], snapshot)
    segments = [poses[t.take_id][f0:f1] for t, f0, f1 in segs]
    return TrainingData(segments, takes, fingerprint(segs, split), sorted({t.speaker_id for t in takes}), split)


def training_set(wh: Warehouse, trains_on: str, split: str = "train", speakers: list[int] | None = None,
                 snapshot: int | None = None) -> TrainingSet:
    """A split's pose segments or audio clips (by `trains_on`) at a snapshot (or now), for training a kind."""
    if trains_on == "poses":
        data = training_poses(wh, split, speakers, snapshot)
        skeleton = speaker_skeleton(wh, data.speakers[0]) if data.speakers else None
        return TrainingSet(data.segments, data.fingerprint, data.speakers, split, len(data.takes), skeleton,
                           rotation_convention=take_convention(wh, [t.take_id for t in data.takes], snapshot),
                           all_clips=lambda: all_poses(wh, snapshot))
    segs = split_segments(wh.connection(), split, speakers, snapshot)
    if not segs:
        raise ValueError(f"no takes in split {split!r} in {wh.root}")
    audios: dict[str, np.ndarray] = {}
    clips = []
    for take, f0, f1 in segs:  # a handful of ranges per take; each decodes its file once
        if take.take_id not in audios:
            audios[take.take_id] = take_audio(wh, take.take_id, snapshot)
        clips.append(audios[take.take_id][frame_to_sample(f0): frame_to_sample(f1)])
    return TrainingSet(clips, fingerprint(segs, split), sorted({t.speaker_id for t, _, _ in segs}), split, len(audios))


def all_poses(wh: Warehouse, snapshot: int | None = None) -> list[np.ndarray]:
    """Every committed take's whole poses (all speakers, every split and none), in take id order: what an
    all-takes normaliser (normalizer_scope="all", the released data_mean/data_std) is fitted on."""
    ids = [t.take_id for t in list_takes(wh, snapshot=snapshot)]
    poses = load_poses(wh, ids, snapshot)
    return [poses[i] for i in ids if i in poses]


def take_convention(wh: Warehouse, take_ids: list[str], snapshot: int | None = None) -> str:
    """The rotation convention the takes' matrices were made with; ValueError when they mix conventions."""
    rows = wh.connection().execute(
        f"SELECT DISTINCT coalesce(rotation_convention, 'physical') FROM {table_ref('takes', snapshot)} "
        "WHERE list_contains(?, take_id)", [list(take_ids)]).fetchall()
    found = sorted(r[0] for r in rows)
    if len(found) > 1:
        raise ValueError(f"the training takes mix rotation conventions ({', '.join(found)}): re-ingest them with one")
    return found[0] if found else "physical"


def encoder_input(wh: Warehouse, reads: str, take: TakeInfo) -> EncoderInput:
    """What an encoder kind that `reads` poses, audio or words needs of one committed take."""
    n_codes = take.n_frames // FRAMES_PER_CODE
    if reads == "poses":
        return EncoderInput(poses=take_poses(wh, take), n_codes=n_codes)
    if reads == "audio":
        return EncoderInput(audio=take_audio(wh, take.take_id), n_codes=n_codes)
    return EncoderInput(words=take_words(wh, [take.take_id])[take.take_id], n_codes=n_codes)


def fingerprint(segments: list[tuple[TakeInfo, int, int]], split: str) -> str:
    """Hash of the take commits and frame ranges a model was trained on."""
    h = hashlib.sha256(split.encode())
    for t, f0, f1 in segments:
        h.update(f"{t.take_id}:{t.commit_id}:{f0}:{f1};".encode())
    return h.hexdigest()[:16]


def take_audio(wh: Warehouse, take_id: str, snapshot: int | None = None) -> np.ndarray:
    """A take's audio, 16 kHz mono float32 from the lake (at a snapshot, or now), cut or padded as its take."""
    from warehouse.audio import take_samples

    con = wh.connection()
    rows = con.execute(f"SELECT n_frames, overlap FROM {table_ref('takes', snapshot)} WHERE take_id = ?", [take_id]).fetchall()
    if not rows:
        raise ValueError(f"take {take_id} is not in {wh.root}" + (f" at snapshot {snapshot}" if snapshot else ""))
    n_frames, overlap = rows[0]
    where = f"{wh.root}" + (f" snapshot {snapshot}" if snapshot is not None else "")
    samples = take_samples(con, [take_id], snapshot, where)[take_id]
    if overlap is None:  # a take from before overlap rules: its audio as decoded
        return samples
    n = frame_to_sample(n_frames)  # the take's overlap rule cut its audio to its motion, or padded it with silence
    return samples[:n] if len(samples) >= n else np.concatenate([samples, np.zeros(n - len(samples), samples.dtype)])


def take_words(wh: Warehouse, take_ids: list[str]) -> dict[str, tuple[np.ndarray, np.ndarray, list[str]]]:
    """Word intervals (starts, ends, words) of each take, in time order; takes without words get empty arrays."""
    con = wh.connection()
    t = con.execute("SELECT take_id, start_s, end_s, word FROM words WHERE list_contains(?, take_id) "
                    "ORDER BY take_id, word_index", [list(take_ids)]).fetchnumpy()
    out = {tid: (np.zeros(0), np.zeros(0), []) for tid in take_ids}
    ids = np.asarray(t["take_id"], dtype=object)
    for tid in np.unique(ids) if len(ids) else []:
        m = ids == tid
        out[str(tid)] = (np.asarray(t["start_s"][m], np.float64), np.asarray(t["end_s"][m], np.float64),
                         [str(w) for w in np.asarray(t["word"], dtype=object)[m]])
    return out


def speaker_skeleton(wh: Warehouse, speaker_id: int, skeleton_id: str | None = None,
                     snapshot: int | None = None) -> Skeleton:
    """The skeleton most of a speaker's takes use (or the one named), now or at a past snapshot."""
    con = wh.connection()
    found = con.execute(f"SELECT skeleton_id, any_value(joint_map) FROM {table_ref('takes', snapshot)} WHERE speaker_id = ? "
                        "AND (skeleton_id = ? OR ? IS NULL) GROUP BY 1 ORDER BY count(*) DESC, 1 LIMIT 1",
                        [int(speaker_id), skeleton_id, skeleton_id]).fetchall()
    if not found and skeleton_id is None:
        raise ValueError(f"speaker {speaker_id} has no committed takes in {wh.root}")
    skeleton_id, map_name = found[0] if found else (skeleton_id, None)
    rows = con.sql(f"SELECT * FROM {table_ref('skeletons', snapshot)} WHERE skeleton_id = $id ORDER BY joint_index",
                   params={"id": skeleton_id}).to_arrow_table().to_pylist()
    if not rows:
        raise ValueError(f"skeleton {skeleton_id} not found in {wh.root}")
    ends = [(r["joint_index"], r["end_site_offset"]) for r in rows if r["end_site_offset"] is not None]
    return Skeleton(
        skeleton_id=skeleton_id, names=[r["joint"] for r in rows],
        parents=np.array([r["parent_index"] for r in rows], np.int32),
        offsets=np.array([r["offset"] for r in rows], np.float64),
        channels=[tuple(r["channels"]) for r in rows],
        end_site_parents=np.array([j for j, _ in ends], np.int32),
        end_site_offsets=np.array([o for _, o in ends], np.float64).reshape(-1, 3),
        reference_row=np.concatenate([np.asarray(r["reference_values"], np.float32) for r in rows]),
        frame_time=float(rows[0]["frame_time"]), joint_map=joint_map(map_name))


def has_positions(wh: Warehouse, speaker_id: int) -> bool:
    """Whether a speaker's skeleton has bone lengths (BEAT2 takes need --smplx-model for them)."""
    row = wh.connection().execute("SELECT bool_and(coalesce(has_positions, true)) FROM takes WHERE speaker_id = ?",
                                  [int(speaker_id)]).fetchone()
    return bool(row[0]) if row and row[0] is not None else True


def take_poses(wh: Warehouse, take: TakeInfo) -> np.ndarray:
    """One take's poses (F, 9 x its joint map's joints; BEAT: 135) float32, in frame order."""
    return load_poses(wh, [take.take_id])[take.take_id]
