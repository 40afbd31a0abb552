"""Upper-body rotation-matrix features (a joint map's joints x 3x3 floats per frame; BEAT's 15: 135) and back."""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from pipeline.errors import BvhError
from pipeline.motion.joint_maps import BEAT, UPPER_BODY_JOINTS, JointMap
from pipeline.motion.kinematics import JointColumns, joint_columns
from pipeline.motion.rotations import euler_to_matrix, matrix_to_euler, nearest_rotation

__all__ = ["UPPER_BODY_JOINTS", "rotmat_to_motion", "upper_body_columns", "upper_body_rotmat"]
CONVENTIONS = ("physical", "qpgesture")
# QPGesture's released code fed each joint's triple, in file (channel) order, to scipy as intrinsic ZXY.
_QPGESTURE_SEQ = "ZXY"


def _check_convention(convention: str) -> None:
    if convention not in CONVENTIONS:
        raise ValueError(f"unknown convention {convention!r}; expected one of {CONVENTIONS}")


def upper_body_columns(
    names: list[str], channels: list[tuple[str, ...]], source: str | None = None, joint_map: JointMap = BEAT
) -> list[JointColumns]:
    """Rotation columns of a joint map's upper-body joints (BEAT's 15 by default), in its order.

    A missing joint or one without exactly 3 distinct rotation axes raises BvhError when
    `source` names a file, ValueError otherwise.
    """
    cols = joint_columns(channels)
    out = []
    for name in joint_map.source_joints:
        if name not in names:
            msg = f"upper-body joint {name!r} is missing from the skeleton"
            raise BvhError(source, msg) if source else ValueError(msg)
        jc = cols[names.index(name)]
        order = jc.rotation_order
        if len(order) != 3 or len(set(order)) != 3:
            msg = f"upper-body joint {name!r} needs 3 rotation channels on distinct axes, has {order!r}"
            raise BvhError(source, msg) if source else ValueError(msg)
        out.append(jc)
    return out


def upper_body_rotmat(
    names: list[str],
    channels: list[tuple[str, ...]],
    motion: np.ndarray,
    convention: str = "physical",
    source: str | None = None,
    joint_map: JointMap = BEAT,
) -> np.ndarray:
    """(F, 9 J) float32: per frame, the joint map's J joints x row-major 3x3 local rotation matrices (BEAT: 135).

    "physical": each joint's triple read in its own channel order (the BVH meaning).
    "qpgesture": scipy Rotation.from_euler('ZXY', triple in channel order, degrees=True),
    which is what QPGesture's released code did with BEAT's X,Y,Z-ordered triples.
    """
    _check_convention(convention)
    motion = np.asarray(motion, dtype=np.float64)
    if motion.ndim == 1:
        motion = motion[None]
    cols = upper_body_columns(names, channels, source, joint_map)
    n_frames = motion.shape[0]
    out = np.empty((n_frames, len(cols), 3, 3))
    for k, jc in enumerate(cols):  # loop over the joints, vectorized over frames
        triple = motion[:, list(jc.rotation_columns)]
        if convention == "physical":
            out[:, k] = euler_to_matrix(triple, jc.rotation_order)
        else:
            out[:, k] = Rotation.from_euler(_QPGESTURE_SEQ, triple, degrees=True).as_matrix()
    return out.reshape(n_frames, joint_map.pose_dim).astype(np.float32)


def rotmat_to_motion(
    rotmat_135: np.ndarray,
    names: list[str],
    channels: list[tuple[str, ...]],
    reference_row: np.ndarray,
    convention: str = "physical",
    joint_map: JointMap = BEAT,
) -> np.ndarray:
    """Inverse of upper_body_rotmat: (F, 9 J) matrices -> (F, C) float32 motion.

    Every channel keeps its reference_row value except the mapped joints' rotation channels, which
    get Euler angles in each joint's own channel order (inverting `convention`). Matrices are
    first projected to the nearest rotation, since decoder output is not exactly orthonormal.
    """
    _check_convention(convention)
    rot = np.asarray(rotmat_135, dtype=np.float64)
    if rot.ndim == 1:
        rot = rot[None]
    if rot.shape[-1] != joint_map.pose_dim:
        raise ValueError(f"expected (F, {joint_map.pose_dim}) rotation features of joint map {joint_map.name}, "
                         f"got shape {rot.shape}")
    ref = np.asarray(reference_row, dtype=np.float64).reshape(-1)
    n_cols = sum(len(c) for c in channels)
    if ref.size != n_cols:
        raise ValueError(f"reference_row has {ref.size} values but channels sum to {n_cols}")
    cols = upper_body_columns(names, channels, joint_map=joint_map)
    n_frames = rot.shape[0]
    mats = nearest_rotation(rot.reshape(n_frames, len(cols), 3, 3))
    out = np.repeat(ref[None], n_frames, axis=0)
    for k, jc in enumerate(cols):  # loop over the joints
        if convention == "physical":
            triple = matrix_to_euler(mats[:, k], jc.rotation_order)
        else:
            triple = matrix_to_euler(mats[:, k], _QPGESTURE_SEQ)
        out[:, list(jc.rotation_columns)] = triple
    return out.astype(np.float32)
