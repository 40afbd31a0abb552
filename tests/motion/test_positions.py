"""Chain forward kinematics from rotation matrices against the full-skeleton FK of a BVH motion row."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.datasets.beat.skeleton import beat_skeleton
from pipeline.motion.kinematics import forward_kinematics
from pipeline.motion.positions import POSITION_JOINTS, joint_indices, upper_body_chain, upper_body_positions
from pipeline.motion.upper_body import UPPER_BODY_JOINTS, upper_body_columns, upper_body_rotmat


def test_chain_positions_equal_full_skeleton_fk_relative_to_spine():
    sk = beat_skeleton(10)
    rng = np.random.default_rng(0)
    reference = rng.uniform(-40, 40, sk.n_channels)  # hips turned and moved: the root rotation must carry over
    motion = np.repeat(reference[None], 7, axis=0)
    for jc in upper_body_columns(list(sk.names), list(sk.channels)):  # only the 15 joints move
        motion[:, list(jc.rotation_columns)] = rng.uniform(-60, 60, (7, 3))
    world = forward_kinematics(sk.parents, sk.offsets, sk.channels, motion)
    upper = world[:, [sk.names.index(j) for j in UPPER_BODY_JOINTS]]
    expected = upper[:, 1:] - upper[:, :1]
    rotmat = upper_body_rotmat(list(sk.names), list(sk.channels), motion)
    chain = upper_body_chain(sk.names, sk.parents, sk.offsets, sk.channels, reference)
    got = upper_body_positions(rotmat, chain)
    assert got.shape == (7, 14, 3)
    np.testing.assert_allclose(got, expected, atol=1e-3)  # float32 matrices: ~1e-5 relative
    # Bone lengths stay the OFFSET lengths whatever the rotations: speaker 10's RightHand OFFSET is 21.365 cm.
    hand, fore = joint_indices(["RightHand", "RightForeArm"])
    assert np.linalg.norm(got[:, hand] - got[:, fore], axis=-1) == pytest.approx([21.365116] * 7, abs=1e-3)


def test_identity_rotations_put_joints_at_summed_offsets():
    sk = beat_skeleton(2)
    rotmat = np.tile(np.eye(3).ravel(), (2, 15))
    got = upper_body_positions(rotmat, upper_body_chain(sk.names, sk.parents, sk.offsets))
    # Spine1 sits at Spine1's OFFSET from Spine, Spine2 at the sum of two offsets (speaker 2's numbers).
    assert got[0, POSITION_JOINTS.index("Spine1")] == pytest.approx([0.0, 12.478628, -2.20032])
    assert got[1, POSITION_JOINTS.index("Spine2")] == pytest.approx([0.0, 12.478628 + 12.622911, -2.20032 - 1.104362])


def test_bad_input_names_what_is_wrong():
    sk = beat_skeleton(2)
    chain = upper_body_chain(sk.names, sk.parents, sk.offsets)
    with pytest.raises(ValueError, match="135"):
        upper_body_positions(np.zeros((3, 134)), chain)
    with pytest.raises(ValueError, match="LeftHand"):
        upper_body_chain([n for n in sk.names if n != "LeftHand"], sk.parents[:-1], sk.offsets[:-1])
    with pytest.raises(ValueError, match="Wrist"):
        joint_indices(["Wrist"])
