"""Build the Arrow tables of one take commit from a processed take, column by column."""
from __future__ import annotations

import os
from datetime import datetime
from typing import TYPE_CHECKING

import numpy as np
import pyarrow as pa

from pipeline.contract import (
    AUDIO_CHUNK_SAMPLES,
    FRAMES_PER_CODE,
    PCM_SCALE,
    PHASE_CHANNELS,
    PIPELINE_VERSION,
    TEXT_DIM,
)
from pipeline.datasets.options import MISMATCH_LIMIT_S
from pipeline.datasets.processed import ProcessedTake, Skeleton
from pipeline.motion.joint_maps import JointMap
from schemas import table_spec
from schemas.tables import DERIVED_TABLES

if TYPE_CHECKING:  # torch stays unimported for ingest
    from pipeline.encoders.phase_pae import PhaseFeatures


def _table(name: str, columns: dict[str, object]) -> pa.Table:
    spec = table_spec(name)
    arrays = [pa.array(columns[n], type=t) if not isinstance(columns[n], pa.Array) else columns[n]
              for n, t, _ in spec.columns]
    return pa.Table.from_arrays(arrays, schema=spec.schema)


def _repeat(value: object, n: int) -> list:
    return [value] * n


def _rows_of(flat: pa.Array, width: int) -> pa.ListArray:
    """Equal-width rows of a flat array as a list column (poses and signatures are as wide as their joint map)."""
    n = len(flat) // width if width else 0
    return pa.ListArray.from_arrays(pa.array(np.arange(n + 1, dtype=np.int32) * width), flat)


def pcm_chunks(samples: np.ndarray) -> pa.BinaryArray:
    """Float samples as int16 little-endian PCM, AUDIO_CHUNK_SAMPLES per value (the last one shorter; no samples:
    one empty value)."""
    pcm = np.clip(np.rint(np.asarray(samples, np.float32) * PCM_SCALE), -PCM_SCALE, PCM_SCALE - 1).astype("<i2")
    n = len(pcm)
    bounds = np.minimum(np.arange(0, n + AUDIO_CHUNK_SAMPLES, AUDIO_CHUNK_SAMPLES), n)
    if n and bounds[-2] == n:  # n a multiple of the chunk: no empty last chunk
        bounds = bounds[:-1]
    if not n:  # one empty row: the lake holds this take's audio (none), so no later run takes it for missing
        bounds = np.zeros(2, np.int64)
    offsets = pa.py_buffer((bounds * 2).astype(np.int32).tobytes())
    return pa.BinaryArray.from_buffers(pa.binary(), len(bounds) - 1, [None, offsets, pa.py_buffer(pcm.tobytes())])


def joint_map_table(joint_map: JointMap) -> pa.Table:
    """joint_maps rows of one joint map: one per joint."""
    n = joint_map.n_joints
    return _table("joint_maps", {"joint_map": _repeat(joint_map.name, n), "joint_index": np.arange(n, dtype=np.int16),
                                 "joint": list(joint_map.joints), "source_joint": list(joint_map.source_joints),
                                 "pose_dim": _repeat(joint_map.pose_dim, n)})


def take_tables(take: ProcessedTake, hashes: dict[str, str | None], commit_id: str,
                ingested_at: datetime, source_stat: str | None = None) -> dict[str, pa.Table]:
    """The per-take tables (takes, splits, poses, audio, words, annotations) of one commit."""
    name, tid, al = take.name, take.name.take_id, take.alignment
    n = take.n_frames
    flat = pa.array(np.ascontiguousarray(take.rotmat_60fps, np.float32).ravel(), pa.float32())
    chunks = pcm_chunks(take.audio.samples)
    tables = {
        "takes": _table("takes", {
            "take_id": [tid], "speaker_name": [name.speaker_name], "recording_type": [name.recording_type],
            "language": [name.language], "is_conversation": [name.is_conversation],
            "start_id": [name.start_id], "end_id": [name.end_id], "emotion": [name.emotion],
            "source_fps": [take.bvh_source_fps], "source_frames": [take.source_frames],
            "header_frames": [take.header_frames], "fps": [60], "n_frames": [n],
            "duration_s": [take.duration_s], "audio_duration_s": [take.audio.duration_s],
            "audio_motion_diff_s": [take.audio_motion_diff_s],
            "audio_mismatch": [abs(take.audio_motion_diff_s) > MISMATCH_LIMIT_S],
            "rotation_convention": [take.options.rotation_convention],
            "split_rule": [take.options.split_rule], "skeleton_id": [take.skeleton.skeleton_id],
            "bvh_path": [os.path.abspath(take.source.path("bvh") or take.source.path("motion"))],
            "bvh_sha256": [hashes.get("bvh") or hashes.get("motion")],
            "wav_sha256": [hashes.get("wav")], "textgrid_sha256": [hashes.get("textgrid") or hashes.get("words")],
            "semantic_sha256": [hashes.get("semantic")], "emotion_sha256": [hashes.get("emotion")],
            "pipeline_version": [PIPELINE_VERSION], "commit_id": [commit_id], "ingested_at": [ingested_at],
            "dataset": [name.dataset], "joint_map": [take.joint_map.name], "has_positions": [take.has_positions],
            "source_frame_time": [al.source_frame_time], "motion_s": [al.motion_s],
            "header_motion_s": [al.header_motion_s], "words_duration_s": [al.words_s], "overlap": [al.overlap],
            "source_stat": [source_stat]}),
        "splits": _table("splits", {
            "take_id": _repeat(tid, len(take.splits)), "split": [s.split for s in take.splits],
            "start_s": [s.start_s for s in take.splits], "end_s": [s.end_s for s in take.splits],
            "split_rule": _repeat(take.options.split_rule, len(take.splits)),
            "commit_id": _repeat(commit_id, len(take.splits))}),
        "poses": _table("poses", {
            "take_id": _repeat(tid, n),
            "frame": np.arange(n, dtype=np.int32),
            "rotmat": _rows_of(flat, take.joint_map.pose_dim),
            "commit_id": _repeat(commit_id, n)}),
        "audio": _table("audio", {
            "take_id": [tid], "source_path": [os.path.abspath(take.source.path("wav"))], "sha256": [hashes.get("wav")],
            "source_format": [take.audio.source_format], "source_subtype": [take.audio.source_subtype],
            "source_sample_rate": [take.audio.source_sample_rate],
            "source_channels": [take.audio.source_channels], "sample_rate": [take.audio.sample_rate],
            "n_samples": [int(take.audio.samples.shape[0])], "duration_s": [take.audio.duration_s],
            "commit_id": [commit_id]}),
        "audio_pcm": _table("audio_pcm", {
            "take_id": _repeat(tid, len(chunks)), "chunk": np.arange(len(chunks), dtype=np.int32), "pcm": chunks,
            "commit_id": _repeat(commit_id, len(chunks))}),
        "words": _table("words", {
            "take_id": _repeat(tid, len(take.words)), "word_index": np.arange(len(take.words), dtype=np.int32),
            "word": take.words, "start_s": take.word_starts, "end_s": take.word_ends,
            "commit_id": _repeat(commit_id, len(take.words))}),
    }
    labels = take.annotations
    if labels:
        tables["annotations"] = _table("annotations", {
            "take_id": _repeat(tid, sum(len(a.labels) for a in labels)),
            "kind": [a.kind for a in labels for _ in a.labels],
            "label_index": np.concatenate([np.arange(len(a.labels), dtype=np.int32) for a in labels]),
            "label": [x for a in labels for x in a.labels],
            "start_s": np.concatenate([a.starts for a in labels]),
            "end_s": np.concatenate([a.ends for a in labels]),
            "score": np.concatenate([a.scores for a in labels]),
            "keywords": [x for a in labels for x in a.keywords],
            "commit_id": _repeat(commit_id, sum(len(a.labels) for a in labels))})
    return tables


def skeleton_table(skeleton: Skeleton, source_take_id: str) -> pa.Table:
    """One row per joint of a full hierarchy, with its reference channel values."""
    j = len(skeleton.names)
    widths = np.array([len(c) for c in skeleton.channels])
    starts = np.concatenate([[0], np.cumsum(widths)[:-1]]).astype(np.int16)
    end_sites: list[list[float] | None] = [None] * j
    for parent, offset in zip(skeleton.end_site_parents.tolist(), skeleton.end_site_offsets.tolist()):
        end_sites[parent] = offset
    ref = skeleton.reference_row
    return _table("skeletons", {
        "skeleton_id": _repeat(skeleton.skeleton_id, j), "joint_index": np.arange(j, dtype=np.int16),
        "joint": skeleton.names, "parent_index": skeleton.parents.astype(np.int16),
        "offset": skeleton.offsets.tolist(), "channels": [list(c) for c in skeleton.channels],
        "channel_start": starts, "end_site_offset": end_sites,
        "reference_values": [ref[s:s + w].tolist() for s, w in zip(starts, widths)],
        "frame_time": _repeat(skeleton.frame_time, j), "source_take_id": _repeat(source_take_id, j)})


def table_from_rows(name: str, rows: list[dict]) -> pa.Table:
    """A table from row dicts keyed by its column names."""
    return _table(name, {n: [r[n] for r in rows] for n in table_spec(name).column_names})


def error_table(rows: list[dict]) -> pa.Table:
    """ingest_errors rows from dicts with the table's column names."""
    return table_from_rows("ingest_errors", rows)


def _fixed(values: np.ndarray, width: int) -> pa.FixedSizeListArray:
    flat = pa.array(np.ascontiguousarray(values, np.float32).ravel(), pa.float32())
    return pa.FixedSizeListArray.from_arrays(flat, width)


def gesture_code_table(take_id: str, codes: np.ndarray, encoder_id: str, take_commit_id: str) -> pa.Table:
    """gesture_codes rows: one per code, code j starting at frame 8j."""
    n = len(codes)
    index = np.arange(n, dtype=np.int32)
    return _table("gesture_codes", {"take_id": _repeat(take_id, n), "code_index": index,
                                    "start_frame": index * FRAMES_PER_CODE, "code": np.asarray(codes, np.int16),
                                    "encoder_id": _repeat(encoder_id, n), "take_commit_id": _repeat(take_commit_id, n)})


def code_signature_table(encoder_id: str, signatures: np.ndarray) -> pa.Table:
    """code_signatures rows: one per code of a VQ-VAE."""
    n = signatures.shape[0]
    return _table("code_signatures", {"encoder_id": _repeat(encoder_id, n), "code": np.arange(n, dtype=np.int16),
                                      "signature": _rows_of(pa.array(np.ascontiguousarray(signatures, np.float32)
                                                                     .ravel()), signatures.shape[1])})


def phase_table(take_id: str, features: PhaseFeatures, encoder_id: str, take_commit_id: str) -> pa.Table:
    """phase rows: one per 60 fps frame, 8 channels in each list."""
    n = features.phase.shape[0]
    return _table("phase", {"take_id": _repeat(take_id, n), "frame": np.arange(n, dtype=np.int32),
                            "phase": _fixed(features.phase, PHASE_CHANNELS),
                            "frequency": _fixed(features.frequency, PHASE_CHANNELS),
                            "amplitude": _fixed(features.amplitude, PHASE_CHANNELS),
                            "offset": _fixed(features.offset, PHASE_CHANNELS),
                            "encoder_id": _repeat(encoder_id, n), "take_commit_id": _repeat(take_commit_id, n)})


def audio_unit_table(take_id: str, units: np.ndarray, encoder_id: str, take_commit_id: str) -> pa.Table:
    """audio_units rows from a (windows, steps, 2) array."""
    w, s, _ = units.shape
    n = w * s
    return _table("audio_units", {"take_id": _repeat(take_id, n),
                                  "window": np.repeat(np.arange(w, dtype=np.int32), s),
                                  "step": np.tile(np.arange(s, dtype=np.int16), w),
                                  "g0": units[:, :, 0].ravel().astype(np.int16),
                                  "g1": units[:, :, 1].ravel().astype(np.int16),
                                  "encoder_id": _repeat(encoder_id, n), "take_commit_id": _repeat(take_commit_id, n)})


def text_context_table(take_id: str, contexts: tuple[list[str], np.ndarray], encoder_id: str,
                       take_commit_id: str) -> pa.Table:
    """text_context rows: one per gesture unit, from (texts, embeddings)."""
    texts, embeddings = contexts
    n = len(texts)
    return _table("text_context", {"take_id": _repeat(take_id, n), "code_index": np.arange(n, dtype=np.int32),
                                   "text": texts, "embedding": _fixed(embeddings, embeddings.shape[1] if n else TEXT_DIM),
                                   "encoder_id": _repeat(encoder_id, n), "take_commit_id": _repeat(take_commit_id, n)})


# The row builder of each derived table (schemas.tables.DERIVED_TABLES: what an encoder's `encode` fills),
# keyed by table name (the registry names tables, not kinds).
DERIVED_ROW_BUILDERS = {"gesture_codes": gesture_code_table, "phase": phase_table, "audio_units": audio_unit_table,
                        "text_context": text_context_table}
assert set(DERIVED_ROW_BUILDERS) == set(DERIVED_TABLES), "every derived table of schemas/ needs its row builder here"


def derived_table(table: str, take_id: str, value, encoder_id: str, take_commit_id: str) -> pa.Table:
    """The rows of one take in a derived table, from the value an encoder kind's `encode` returned."""
    return DERIVED_ROW_BUILDERS[table](take_id, value, encoder_id, take_commit_id)


def training_output_table(table: str, encoder_id: str, value) -> pa.Table:
    """The rows a kind writes once at training (Fitted.outputs), e.g. code_signatures."""
    return {"code_signatures": code_signature_table}[table](encoder_id, value)
