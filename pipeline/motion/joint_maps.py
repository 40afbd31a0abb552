"""Joint maps: which of a dataset's joints stand for the upper-body joints, and so how wide a pose is.

Every dataset's poses are local rotation matrices of its upper-body joints, named by the BEAT names of
UPPER_BODY_JOINTS (Spine .. LeftHand) so that metrics and plots can ask for "RightHand" in any dataset. Where a
dataset has no joint for one of them (SMPL-X has three spine joints and one neck, BEAT four and two), its joint
set is the subset it has, and its pose width is 9 values per joint of that subset.
"""
from __future__ import annotations

from dataclasses import dataclass

UPPER_BODY_JOINTS = (
    "Spine", "Spine1", "Spine2", "Spine3", "Neck", "Neck1", "Head",
    "RightShoulder", "RightArm", "RightForeArm", "RightHand",
    "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand",
)


@dataclass(frozen=True)
class JointMap:
    """A dataset's upper-body joints: `joints` (BEAT names, in UPPER_BODY_JOINTS order) and their source names."""

    name: str
    joints: tuple[str, ...]
    source_joints: tuple[str, ...]

    def __post_init__(self) -> None:
        if len(self.joints) != len(self.source_joints):
            raise ValueError(f"joint map {self.name}: {len(self.joints)} joints but "
                             f"{len(self.source_joints)} source joints")
        unknown = [j for j in self.joints if j not in UPPER_BODY_JOINTS]
        if unknown:
            raise ValueError(f"joint map {self.name}: {', '.join(unknown)} are not upper-body joint names")
        if list(self.joints) != [j for j in UPPER_BODY_JOINTS if j in self.joints]:
            raise ValueError(f"joint map {self.name}: joints must follow the order of UPPER_BODY_JOINTS")

    @property
    def n_joints(self) -> int:
        return len(self.joints)

    @property
    def pose_dim(self) -> int:
        """Values per pose frame: a row-major 3x3 rotation matrix per joint."""
        return 9 * len(self.joints)


def _mirrored(spine: dict[str, str], right: dict[str, str], left_prefix: tuple[str, str]) -> dict[str, str]:
    """Spine joints, then the right arm and the left arm made from it by a name substitution."""
    old, new = left_prefix
    return {**spine, **right, **{k.replace("Right", "Left"): v.replace(old, new) for k, v in right.items()}}


def _joint_map(name: str, pairs: dict[str, str]) -> JointMap:
    ordered = [j for j in UPPER_BODY_JOINTS if j in pairs]
    return JointMap(name, tuple(ordered), tuple(pairs[j] for j in ordered))


# BEAT v0.2.1 and ZEGGS name their joints as the 15 upper-body joints themselves.
BEAT = JointMap("beat", UPPER_BODY_JOINTS, UPPER_BODY_JOINTS)
# SMPL-X (BEAT2): three spine joints, one neck; the collar is the shoulder, the "shoulder" the upper arm.
SMPLX = _joint_map("smplx", _mirrored(
    {"Spine": "spine1", "Spine1": "spine2", "Spine2": "spine3", "Neck": "neck", "Head": "head"},
    {"RightShoulder": "right_collar", "RightArm": "right_shoulder", "RightForeArm": "right_elbow",
     "RightHand": "right_wrist"}, ("right_", "left_")))
# Talking With Hands (GENEA 2023): four spine joints, one neck. The scapula and twist joints between the mapped
# ones are not part of the pose; positions carry them at their reference rotation.
GENEA2023 = _joint_map("genea2023", _mirrored(
    {"Spine": "b_spine0", "Spine1": "b_spine1", "Spine2": "b_spine2", "Spine3": "b_spine3", "Neck": "b_neck0",
     "Head": "b_head"},
    {"RightShoulder": "b_r_shoulder", "RightArm": "b_r_arm", "RightForeArm": "b_r_forearm",
     "RightHand": "b_r_wrist"}, ("b_r_", "b_l_")))

JOINT_MAPS: dict[str, JointMap] = {m.name: m for m in (BEAT, SMPLX, GENEA2023)}


def joint_map(name: str | None) -> JointMap:
    """A joint map by name; None (takes ingested before joint maps existed) is BEAT's."""
    if name is None:
        return BEAT
    try:
        return JOINT_MAPS[name]
    except KeyError:
        raise ValueError(f"unknown joint map {name!r}; joint maps are {', '.join(JOINT_MAPS)}") from None

