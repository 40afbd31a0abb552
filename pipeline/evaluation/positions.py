"""Upper-body joint positions (cm) from the 135 rotation-matrix values, by forward kinematics of the 15-joint chain.

Every metric sees the 14 joints above Spine relative to Spine: Spine's own position depends only on the hips
and the skeleton, never on the generated rotations, so it is a constant that generated and real motion share.
Only the chain Spine .. Head and the two arms is needed, so the positions come from the rotation matrices
directly (no Euler round trip through a full-skeleton motion row). Matrices are projected to the nearest
rotation first: decoder output is not exactly orthonormal.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pipeline.contract import POSE_DIM, UPPER_BODY_JOINT_COUNT
from pipeline.motion.kinematics import joint_columns
from pipeline.motion.rotations import euler_to_matrix, nearest_rotation
from pipeline.motion.upper_body import UPPER_BODY_JOINTS

# The joints a position array holds, in order: the upper body without its root (Spine).
POSITION_JOINTS: tuple[str, ...] = UPPER_BODY_JOINTS[1:]


@dataclass(frozen=True)
class UpperBodyChain:
    """The 15-joint chain of one skeleton: parent inside the chain, BVH OFFSETs, and the world rotation above it."""

    parents: np.ndarray  # (15,) int: index of the parent in UPPER_BODY_JOINTS order, -1 for Spine
    offsets: np.ndarray  # (15, 3) cm: each joint's OFFSET from its parent (Spine's is unused)
    root_rotation: np.ndarray  # (3, 3): world rotation of Spine's parent (the hips at the reference pose)


def upper_body_chain(names: Sequence[str], parents: Sequence[int], offsets: np.ndarray,
                     channels: Sequence[tuple[str, ...]] | None = None,
                     reference_row: np.ndarray | None = None) -> UpperBodyChain:
    """The chain of a skeleton; with `channels` and `reference_row` the joints above Spine keep their reference
    rotations (as every generated BVH does), otherwise the world rotation above Spine is the identity."""
    names = list(names)
    missing = [j for j in UPPER_BODY_JOINTS if j not in names]
    if missing:
        raise ValueError(f"skeleton lacks upper-body joint(s) {', '.join(missing)}")
    index = [names.index(j) for j in UPPER_BODY_JOINTS]
    parents = np.asarray(parents, dtype=np.int64).reshape(-1)
    chain_parents = np.full(UPPER_BODY_JOINT_COUNT, -1, dtype=np.int64)
    for k, j in enumerate(index[1:], start=1):  # 14 joints: each one's parent must be in the chain
        if parents[j] not in index:
            raise ValueError(f"the parent of {UPPER_BODY_JOINTS[k]} is not an upper-body joint")
        chain_parents[k] = index.index(int(parents[j]))
    root = np.eye(3)
    if channels is not None and reference_row is not None:
        cols = joint_columns(list(channels))
        ref = np.asarray(reference_row, dtype=np.float64).reshape(-1)
        above, j = [], int(parents[index[0]])
        while j >= 0:  # the ancestors of Spine, from its parent up to the root
            above.append(j)
            j = int(parents[j])
        for j in reversed(above):
            c = cols[j]
            if c.rotation_columns:
                root = root @ euler_to_matrix(ref[list(c.rotation_columns)], c.rotation_order)
    offs = np.asarray(offsets, dtype=np.float64).reshape(-1, 3)[index]
    return UpperBodyChain(chain_parents, offs, root)


def upper_body_positions(rotmat: np.ndarray, chain: UpperBodyChain) -> np.ndarray:
    """(F, 14, 3) float64 positions of POSITION_JOINTS relative to Spine, from (F, 135) local rotation matrices."""
    rot = np.asarray(rotmat, dtype=np.float64)
    if rot.ndim != 2 or rot.shape[1] != POSE_DIM:
        raise ValueError(f"expected (F, {POSE_DIM}) rotation features, got shape {rot.shape}")
    n = rot.shape[0]
    local = nearest_rotation(rot.reshape(n, UPPER_BODY_JOINT_COUNT, 3, 3))
    world = np.empty_like(local)
    pos = np.zeros((n, UPPER_BODY_JOINT_COUNT, 3))
    world[:, 0] = chain.root_rotation @ local[:, 0]
    for k in range(1, UPPER_BODY_JOINT_COUNT):  # 14 joints in topological order, vectorised over frames
        p = chain.parents[k]
        pos[:, k] = world[:, p] @ chain.offsets[k] + pos[:, p]
        world[:, k] = world[:, p] @ local[:, k]
    return pos[:, 1:]


def joint_indices(joints: Sequence[str]) -> list[int]:
    """Indices into a positions array (POSITION_JOINTS order) of the named joints."""
    unknown = [j for j in joints if j not in POSITION_JOINTS]
    if unknown:
        raise ValueError(f"unknown joint(s) {', '.join(unknown)}; positions hold {', '.join(POSITION_JOINTS)}")
    return [POSITION_JOINTS.index(j) for j in joints]
