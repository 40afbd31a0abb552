"""Left/right mirror images of rotation-matrix poses: QPGesture's training augmentation, in feature space.

The released preprocessing (`process/beat_data_to_lmdb.py`) appends to every training take its mirror image,
made by pymo's `Mirror(axis='X')` on the BVH's Euler channels: each Left* joint takes its Right* twin's
angles and vice versa, with the Y and Z rotation channels negated (X kept). For a joint whose rotation is
a product of elementary rotations, negating the angles about two axes while keeping the third is the
reflection R -> M R M with M = diag(+-1) negating one matrix axis: the axis the kept angle turns about.
Under gesturedb's physical convention that is X itself (BEAT's lateral axis); under the `qpgesture`
convention (scipy 'ZXY' fed BEAT's X, Y, Z triples) the X channel's angle turns about Z, so the matrix
axis is Z. `lateral_axis` works this out from a skeleton; `mirror_poses` applies it.
"""
from __future__ import annotations

import numpy as np

AXES = ("x", "y", "z")
# The sequence the qpgesture convention hands each joint's channel-order triple to (pipeline.motion.upper_body).
_QPGESTURE_SEQ = "ZXY"


def _swap_index(joints: tuple[str, ...]) -> np.ndarray:
    """For each joint, the index of its left/right twin (itself for a joint on the trunk)."""
    index = {name: i for i, name in enumerate(joints)}
    out = []
    for name in joints:
        twin = name.replace("Left", "\0").replace("Right", "Left").replace("\0", "Right")
        if twin != name and twin not in index:
            raise ValueError(f"joint {name} has no mirror twin {twin} among {', '.join(joints)}")
        out.append(index.get(twin, index[name]))
    return np.asarray(out, dtype=np.int64)


def mirror_poses(poses: np.ndarray, joints: tuple[str, ...], axis: str) -> np.ndarray:
    """(F, 9 J) poses mirrored: Left*/Right* joints swapped, each matrix conjugated by the reflection of `axis`.

    Entry (i, j) of a joint's row-major 3x3 matrix is multiplied by s_i s_j, s = -1 on `axis`, +1 elsewhere:
    the rows and columns of the reflected axis change sign, the entry where they cross does not."""
    if axis not in AXES:
        raise ValueError(f"mirror axis must be one of {', '.join(AXES)}, got {axis!r}")
    p = np.asarray(poses, dtype=np.float32)
    n_joints = len(joints)
    if p.ndim != 2 or p.shape[1] != 9 * n_joints:
        raise ValueError(f"poses must be (F, {9 * n_joints}) for {n_joints} joints, got {p.shape}")
    s = np.ones(3, dtype=np.float32)
    s[AXES.index(axis)] = -1.0
    signs = (s[:, None] * s[None, :]).reshape(9)
    mats = p.reshape(len(p), n_joints, 9)[:, _swap_index(tuple(joints))]
    return (mats * signs).reshape(p.shape).astype(np.float32)


def lateral_axis(skeleton, convention: str = "physical") -> str:
    """The matrix axis `mirror_poses` reflects for a skeleton's poses, as the released Mirror(axis='X') does.

    The lateral axis is read off the rest offsets of the two upper arms (RightArm and LeftArm under their
    source names): the axis on which they lie on opposite sides. Under the physical convention that axis is
    the matrix axis; under `qpgesture` it is the axis the lateral channel's angle turns about in scipy's
    'ZXY' sequence. ValueError when the skeleton does not say (no bone lengths, no such joints)."""
    jmap = skeleton.joint_map
    try:
        right = skeleton.names.index(jmap.source_joints[jmap.joints.index("RightArm")])
        left = skeleton.names.index(jmap.source_joints[jmap.joints.index("LeftArm")])
    except ValueError:
        raise ValueError(f"skeleton {skeleton.skeleton_id} has no RightArm/LeftArm pair to find its lateral axis "
                         "from: set the mirror axis (x, y or z)") from None
    r, l = (np.asarray(skeleton.offsets[i], dtype=np.float64) for i in (right, left))
    k = int(np.argmax(np.abs(r - l)))
    if not (r[k] * l[k] < 0 and abs(r[k] - l[k]) > 0.5 * (np.abs(r - l).sum())):
        raise ValueError(f"skeleton {skeleton.skeleton_id}: the arms' rest offsets {r.tolist()} and {l.tolist()} "
                         "do not lie on opposite sides of one axis: set the mirror axis (x, y or z)")
    if convention == "physical":
        return AXES[k]
    if convention != "qpgesture":
        raise ValueError(f"unknown rotation convention {convention!r}")
    channels = [c for c in skeleton.channels[right] if c.endswith("rotation")]
    lateral = f"{AXES[k].upper()}rotation"
    if len(channels) != 3 or lateral not in channels:
        raise ValueError(f"skeleton {skeleton.skeleton_id}: joint {skeleton.names[right]} has rotation channels "
                         f"{channels}: set the mirror axis (x, y or z)")
    return _QPGESTURE_SEQ[channels.index(lateral)].lower()
