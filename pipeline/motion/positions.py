"""Upper-body joint positions (cm) from rotation-matrix poses, by forward kinematics of the upper-body chain.

Every metric sees the joints above Spine relative to Spine (BEAT's 14): Spine's own position depends only on the hips
and the skeleton, never on the generated rotations, so it is a constant that generated and real motion share.
Only the chain Spine .. Head and the two arms is needed, so the positions come from the rotation matrices
directly (no Euler round trip through a full-skeleton motion row). Matrices are projected to the nearest
rotation first: decoder output is not exactly orthonormal.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from pipeline.motion.joint_maps import BEAT, JointMap
from pipeline.motion.kinematics import joint_columns
from pipeline.motion.rotations import euler_to_matrix, nearest_rotation

# The joints a position array of BEAT's joint map holds, in order: the upper body without its root (Spine).
POSITION_JOINTS: tuple[str, ...] = BEAT.joints[1:]


@dataclass(frozen=True)
class UpperBodyChain:
    """The upper-body chain of one skeleton: parents inside the chain, offsets, and the fixed rotations between.

    A mapped joint whose skeleton parent is not mapped (GENEA's scapula and twist joints sit between shoulder,
    arm and hand) hangs from its nearest mapped ancestor through the joints in between, at their reference
    rotations: `pre_rotations[k]` is their product and `offsets[k]` the whole way in the ancestor's frame."""

    joints: tuple[str, ...]  # BEAT names of the chain's joints, joints[0] the root (Spine)
    parents: np.ndarray  # (J,) int: index of the parent in the chain, -1 for the root
    offsets: np.ndarray  # (J, 3) cm: from the parent to the joint, in the parent's frame (the root's is unused)
    pre_rotations: np.ndarray  # (J, 3, 3): rotation of the unmapped joints between parent and joint
    root_rotation: np.ndarray  # (3, 3): world rotation of the root's parent (the hips at the reference pose)

    @property
    def position_joints(self) -> tuple[str, ...]:
        """The joints of a positions array: all but the root."""
        return self.joints[1:]


def upper_body_chain(names: Sequence[str], parents: Sequence[int], offsets: np.ndarray,
                     channels: Sequence[tuple[str, ...]] | None = None,
                     reference_row: np.ndarray | None = None, joint_map: JointMap = BEAT) -> UpperBodyChain:
    """The chain of a skeleton; with `channels` and `reference_row` the joints above the root and the unmapped
    joints inside the chain keep their reference rotations (as every generated BVH does), otherwise identity."""
    names = list(names)
    missing = [j for j in joint_map.source_joints if j not in names]
    if missing:
        raise ValueError(f"skeleton lacks upper-body joint(s) {', '.join(missing)}")
    index = [names.index(j) for j in joint_map.source_joints]
    parents = np.asarray(parents, dtype=np.int64).reshape(-1)
    offs = np.asarray(offsets, dtype=np.float64).reshape(-1, 3)
    reference = _reference_rotations(len(names), channels, reference_row)
    n = len(index)
    chain_parents = np.full(n, -1, dtype=np.int64)
    chain_offsets, pre = offs[index].copy(), np.repeat(np.eye(3)[None], n, axis=0)
    for k, j in enumerate(index[1:], start=1):  # walk up to the nearest mapped ancestor
        between, a = [], int(parents[j])
        while a >= 0 and a not in index:
            between.append(a)
            a = int(parents[a])
        if a < 0:
            raise ValueError(f"{joint_map.joints[k]} ({names[j]}) does not hang from another upper-body joint")
        chain_parents[k] = index.index(a)
        rot, off = np.eye(3), np.zeros(3)
        for b in reversed(between):  # from the ancestor's child down to the joint's parent
            off = off + rot @ offs[b]
            rot = rot @ reference[b]
        chain_offsets[k] = off + rot @ offs[j]
        pre[k] = rot
    root = np.eye(3)
    a = int(parents[index[0]])
    while a >= 0:  # the ancestors of the root, from its parent up
        root = reference[a] @ root
        a = int(parents[a])
    return UpperBodyChain(tuple(joint_map.joints), chain_parents, chain_offsets, pre, root)


def _reference_rotations(n_joints: int, channels, reference_row) -> np.ndarray:
    """(J, 3, 3) local rotation of every joint in the reference frame; identity without one."""
    out = np.repeat(np.eye(3)[None], n_joints, axis=0)
    if channels is None or reference_row is None:
        return out
    ref = np.asarray(reference_row, dtype=np.float64).reshape(-1)
    for j, c in enumerate(joint_columns(list(channels))):
        if c.rotation_columns:
            out[j] = euler_to_matrix(ref[list(c.rotation_columns)], c.rotation_order)
    return out


def upper_body_positions(rotmat: np.ndarray, chain: UpperBodyChain) -> np.ndarray:
    """(F, J-1, 3) float64 positions of the chain's joints relative to its root, from (F, 9 J) local rotations."""
    rot = np.asarray(rotmat, dtype=np.float64)
    n_joints = len(chain.joints)
    if rot.ndim != 2 or rot.shape[1] != 9 * n_joints:
        raise ValueError(f"expected (F, {9 * n_joints}) rotation features, got shape {rot.shape}")
    n = rot.shape[0]
    local = nearest_rotation(rot.reshape(n, n_joints, 3, 3))
    world = np.empty_like(local)
    pos = np.zeros((n, n_joints, 3))
    world[:, 0] = chain.root_rotation @ local[:, 0]
    for k in range(1, n_joints):  # joints in topological order, vectorised over frames
        p = chain.parents[k]
        pos[:, k] = world[:, p] @ chain.offsets[k] + pos[:, p]
        world[:, k] = world[:, p] @ chain.pre_rotations[k] @ local[:, k]
    return pos[:, 1:]


def joint_indices(joints: Sequence[str], available: Sequence[str] = POSITION_JOINTS) -> list[int]:
    """Indices into a positions array (holding `available`, BEAT's POSITION_JOINTS by default) of the named joints."""
    available = list(available)
    unknown = [j for j in joints if j not in available]
    if unknown:
        raise ValueError(f"unknown joint(s) {', '.join(unknown)}; positions hold {', '.join(available)}")
    return [available.index(j) for j in joints]
