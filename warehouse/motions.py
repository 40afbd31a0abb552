"""Whole motions out of the lake, on their skeletons: a stored take (its poses and audio) and a stored generation
(its codes, decoded again by the gesture encoder it names), at a snapshot or now. What `gesturedb preview` draws.

A stored take's motion is its poses (the joint map's upper-body rotations at 60 fps) put back into the channels
of its skeleton (pipeline.motion.upper_body.rotmat_to_motion): every other channel keeps the skeleton's
reference frame, as `generate` writes its BVH. A generation's motion is what `generate` wrote: its codes decoded
by its VQ-VAE, cut to its n_frames, on its speaker's skeleton.
"""
from __future__ import annotations

import json
from dataclasses import dataclass

import duckdb
import numpy as np

from pipeline.contract import FPS, SAMPLE_RATE
from pipeline.datasets.processed import Skeleton
from warehouse.features import load_poses, speaker_skeleton, take_audio
from warehouse.lake import table_ref as at
from warehouse.store import Warehouse

LIST_TAKES = "SELECT take_id, speaker_id, duration_s FROM takes"
LIST_GENERATIONS = "SELECT generation_id, speaker_id, mode, created_at FROM generations"


@dataclass(frozen=True)
class StoredMotion:
    """A motion read from the lake: 60 fps channels on a skeleton, what it is, and (a take's) speech."""

    kind: str  # "take" or "generation"
    motion_id: str  # take_id or generation_id
    speaker_id: int
    speaker_name: str | None
    method: str  # "ground truth", or the generation's mode
    skeleton: Skeleton
    motion: np.ndarray  # (F, C) float32 BVH channel values at FPS
    has_positions: bool  # false: the skeleton has no bone lengths (BEAT2 ingested without --smplx-model)
    audio: np.ndarray | None = None  # a take's speech, 16 kHz mono float32, as long as its motion
    fps: float = float(FPS)
    sample_rate: int = SAMPLE_RATE

    @property
    def n_frames(self) -> int:
        return int(self.motion.shape[0])


def _where(wh: Warehouse, snapshot: int | None) -> str:
    return f"warehouse {wh.root}" + (f" at snapshot {snapshot}" if snapshot is not None else "")


def _lists(wh: Warehouse, snapshot: int | None, sql: str) -> str:
    """The `gesturedb sql` command that lists what there is."""
    at_snapshot = f" --snapshot {snapshot}" if snapshot is not None else ""
    return f'`gesturedb sql --warehouse {wh.root}{at_snapshot} "{sql}"` lists them'


def stored_take(wh: Warehouse, take_id: str, snapshot: int | None = None, with_audio: bool = True) -> StoredMotion:
    """A take's motion (and its audio from the lake), as committed at `snapshot` (or now)."""
    from pipeline.motion.joint_maps import joint_map
    from pipeline.motion.upper_body import rotmat_to_motion

    con = wh.connection()
    rows = con.execute(f"SELECT speaker_id, speaker_name, skeleton_id, joint_map, rotation_convention, "
                       f"coalesce(has_positions, true) FROM {at('takes', snapshot)} WHERE take_id = ?",
                       [take_id]).fetchall()
    if not rows:
        raise ValueError(f"take {take_id!r} is not in {_where(wh, snapshot)}; {_lists(wh, snapshot, LIST_TAKES)}")
    speaker, name, skeleton_id, map_name, convention, has_positions = rows[0]
    skeleton = speaker_skeleton(wh, speaker, skeleton_id, snapshot)
    poses = load_poses(wh, [take_id], snapshot).get(take_id)
    if poses is None or len(poses) == 0:
        raise ValueError(f"take {take_id!r} has no poses in {_where(wh, snapshot)}")
    motion = rotmat_to_motion(poses, skeleton.names, skeleton.channels, skeleton.reference_row,
                              convention or "physical", joint_map(map_name))
    audio = take_audio(wh, take_id, snapshot) if with_audio else None
    return StoredMotion("take", take_id, int(speaker), name, "ground truth", skeleton, motion, bool(has_positions),
                        audio)


def stored_generation(wh: Warehouse, generation_id: str, snapshot: int | None = None) -> StoredMotion:
    """A generation's motion: its codes decoded by its gesture encoder, on its speaker's skeleton."""
    from pipeline.encoders.gesture_vqvae import decode_codes
    from pipeline.motion.upper_body import rotmat_to_motion
    from warehouse.features import has_positions
    from warehouse.models import load_encoder

    con = wh.connection()
    try:
        rows = con.execute(f"SELECT speaker_id, mode, params_json, gesture_encoder_id, codes, n_frames "
                           f"FROM {at('generations', snapshot)} WHERE generation_id = ?", [generation_id]).fetchall()
    except duckdb.CatalogException:  # a lake (or a snapshot) from before the first generation has no such table
        rows = []
    if not rows:
        raise ValueError(f"generation {generation_id!r} is not in {_where(wh, snapshot)}; "
                         f"{_lists(wh, snapshot, LIST_GENERATIONS)}")
    speaker, mode, params_json, encoder_id, codes, n_frames = rows[0]
    if speaker is None:
        speaker = json.loads(params_json or "{}").get("speaker")
    skeleton = speaker_skeleton(wh, int(speaker), snapshot=snapshot)
    model = load_encoder(wh, "gesture", encoder_id).model
    rotmat = decode_codes(model, np.asarray(codes, np.int64))[: int(n_frames)]
    motion = rotmat_to_motion(rotmat, skeleton.names, skeleton.channels, skeleton.reference_row,
                              joint_map=skeleton.joint_map)
    name = con.execute("SELECT any_value(speaker_name) FROM takes WHERE speaker_id = ?", [int(speaker)]).fetchone()
    return StoredMotion("generation", generation_id, int(speaker), name[0] if name else None, str(mode), skeleton,
                        motion, has_positions(wh, int(speaker)))
