"""Tests for pipeline.motion.kinematics on hand-computed skeletons and against bvhtoolbox on real files."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.formats.bvh import parse_bvh, read_bvh
from pipeline.motion.kinematics import (
    end_site_positions,
    forward_kinematics,
    forward_kinematics_bvh,
    joint_columns,
    stick_parents,
)
from tests.peers import bvhtoolbox_world_positions

BEAT = "fixtures/beat/synthetic/beat_skeleton_spk2_synthetic_120fps.bvh"

PARENTS = np.array([-1, 0, 1])
OFFSETS = np.array([[0.0, 0, 0], [1, 0, 0], [1, 0, 0]])


def test_chain_with_90_degrees_about_z():
    channels = [("Zrotation", "Xrotation", "Yrotation")] * 3
    motion = np.array([[90, 0, 0, 0, 0, 0, 0, 0, 0],
                       [0, 0, 0, 90, 0, 0, 0, 0, 0]], dtype=np.float32)
    pos, rot = forward_kinematics(PARENTS, OFFSETS, channels, motion, return_rotations=True)
    # Root turned 90 degrees about Z: the chain along +X now points along +Y.
    np.testing.assert_allclose(pos[0], [[0, 0, 0], [0, 1, 0], [0, 2, 0]], atol=1e-12)
    # Only the middle joint turns: its child swings from (2,0,0) to (1,1,0).
    np.testing.assert_allclose(pos[1], [[0, 0, 0], [1, 0, 0], [1, 1, 0]], atol=1e-12)
    assert rot.shape == (2, 3, 3, 3)
    np.testing.assert_allclose(rot[1, 2] @ [1, 0, 0], [0, 1, 0], atol=1e-12)


def test_rotation_order_matters():
    # A joint rotated (X=90, Y=90) with its child 1 unit along +Z.
    offsets = np.array([[0.0, 0, 0], [0, 0, 1]])
    parents = np.array([-1, 0])
    xyz = forward_kinematics(parents, offsets, [("Xrotation", "Yrotation", "Zrotation"), ()],
                             np.array([[90.0, 90.0, 0.0]]))
    # R = Rx(90) Ry(90): Ry sends +Z to +X, Rx keeps +X.
    np.testing.assert_allclose(xyz[0, 1], [1, 0, 0], atol=1e-12)
    zxy = forward_kinematics(parents, offsets, [("Zrotation", "Yrotation", "Xrotation"), ()],
                             np.array([[0.0, 90.0, 90.0]]))
    # Same angles per axis, order Z,Y,X: R = Ry(90) Rx(90); Rx sends +Z to -Y, Ry keeps -Y.
    np.testing.assert_allclose(zxy[0, 1], [0, -1, 0], atol=1e-12)


def test_position_channels_add_to_offset_in_any_order():
    channels = [("Zposition", "Xposition", "Yposition", "Zrotation", "Xrotation", "Yrotation"), ("Xrotation",)]
    offsets = np.array([[1.0, 0, 0], [0, 2, 0]])
    motion = np.array([[3, 10, 20, 90, 0, 0, 0]], dtype=np.float64)
    pos = forward_kinematics(np.array([-1, 0]), offsets, channels, motion)
    np.testing.assert_allclose(pos[0, 0], [11, 20, 3])
    # Child offset (0,2,0) rotated 90 about Z -> (-2,0,0), added to the root position.
    np.testing.assert_allclose(pos[0, 1], [9, 20, 3], atol=1e-12)


def test_joint_columns():
    cols = joint_columns([("Xposition", "Yposition", "Zposition", "Zrotation", "Yrotation", "Xrotation"),
                          ("Yrotation", "Xrotation", "Zrotation")])
    assert cols[0].rotation_columns == (3, 4, 5) and cols[0].rotation_order == "ZYX"
    assert cols[0].position_columns == (0, 1, 2) and cols[0].position_axes == (0, 1, 2)
    assert cols[1].rotation_columns == (6, 7, 8) and cols[1].rotation_order == "YXZ"


def test_end_sites_and_bvh_convenience():
    text = """HIERARCHY
ROOT A
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT B
  {
    OFFSET 2 0 0
    CHANNELS 3 Zrotation Xrotation Yrotation
    End Site
    {
      OFFSET 0 3 0
    }
  }
}
MOTION
Frames: 1
Frame Time: 0.0333333
5 0 0 0 0 0 -90 0 0
"""
    b = parse_bvh(text)
    pos = forward_kinematics_bvh(b, include_end_sites=True)
    assert pos.shape == (1, 3, 3)
    # End Site (0,3,0) under B rotated -90 about Z -> (3,0,0).
    np.testing.assert_allclose(pos[0], [[5, 0, 0], [7, 0, 0], [10, 0, 0]], atol=1e-12)
    assert stick_parents(b).tolist() == [-1, 0, 1]
    p, r = forward_kinematics(b.parents, b.offsets, b.channels, b.motion, return_rotations=True)
    np.testing.assert_allclose(end_site_positions(b.end_site_parents, b.end_site_offsets, p, r)[0], [[10, 0, 0]],
                               atol=1e-12)


def test_beat_fixture_rest_pose_is_offsets_sum(shared_file):
    b = read_bvh(shared_file(BEAT))
    zero = np.zeros((1, b.n_channels))
    pos = forward_kinematics(b.parents, b.offsets, b.channels, zero)
    # With all channels zero, world position = sum of offsets up the chain.
    expected = np.zeros((b.n_joints, 3))
    for j in range(b.n_joints):
        expected[j] = b.offsets[j] + (expected[b.parents[j]] if b.parents[j] >= 0 else 0)
    np.testing.assert_allclose(pos[0], expected, atol=1e-9)
    full = forward_kinematics_bvh(b)
    assert full.shape == (240, 75, 3) and np.isfinite(full).all()


def _every_kth_frame(text: str, n: int) -> tuple[str, np.ndarray]:
    """The BVH text with only n frames spread over the take (bvhtoolbox's lookups are quadratic in
    frames), by plain line surgery; and the indices of the frames kept."""
    lines = text.splitlines()
    frames_at = next(i for i, line in enumerate(lines) if line.strip().lower().startswith("frames"))
    data = [line for line in lines[frames_at + 2:] if line.strip()]
    keep = np.unique(np.linspace(0, len(data) - 1, n).round().astype(int))
    body = [data[k] for k in keep]
    return "\n".join(lines[:frames_at] + [f"Frames: {len(body)}", lines[frames_at + 1]] + body) + "\n", keep


@pytest.mark.parametrize("relpath", [
    "fixtures/bvh-other/131_01.bvh",  # CMU: ZYX and ZXY joints in one file, mixed CRLF/LF
    "fixtures/bvh-other/test_mocapbank.bvh",
    pytest.param("fixtures/bvh-other/test_freebvh.bvh", marks=pytest.mark.slow),  # mixamo names with colons
    pytest.param(BEAT, marks=pytest.mark.slow),  # the real BEAT speaker-2 skeleton, XYZ rotations (seconds each)
])
def test_world_positions_match_bvhtoolbox(shared_file, relpath):
    path = shared_file(relpath)
    text, keep = _every_kth_frame(path.read_text(), 24)
    names, expected = bvhtoolbox_world_positions(text)
    b = read_bvh(path)
    assert names == b.names
    ours = forward_kinematics(b.parents, b.offsets, b.channels, b.motion[keep])
    assert ours.shape == expected.shape == (len(keep), b.n_joints, 3)
    assert np.ptp(expected, axis=0).max() > 1.0  # the frames kept really move: not a rest-pose comparison
    np.testing.assert_allclose(ours, expected, atol=1e-4 * max(1.0, np.abs(expected).max()), rtol=0)
