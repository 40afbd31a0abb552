"""The real BEAT skeletons of speakers 2 (scott) and 10 (kieks) as code constants."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# The numbers below were decoded from pymo's parse of real BEAT BVH files (see the fixtures'
# PROVENANCE.md, "derived/beat_skeleton_offsets_spk2_spk10.json"); they are kept here as literals
# because the shared fixtures folder is absent in a fresh clone. Units: cm, as in the BVH OFFSETs.
# Both speakers share names, parents and channels exactly; only the offsets differ.

Vec3 = tuple[float, float, float]

# (joint, parent joint or None, speaker-2 OFFSET, speaker-10 OFFSET), in BVH file (DFS) order.
_JOINTS: tuple[tuple[str, str | None, Vec3, Vec3], ...] = (
    ("Hips", None, (0.0, 0.0, 0.0), (0.0, 0.0, 0.0)),
    ("Spine", "Hips", (0.0, 6.269896, -2.264934), (0.0, 9.478148, -2.775501)),
    ("Spine1", "Spine", (0.0, 12.478628, -2.20032), (0.0, 11.208902, -1.976433)),
    ("Spine2", "Spine1", (0.0, 12.622911, -1.104362), (0.0, 11.338509, -0.991992)),
    ("Spine3", "Spine2", (0.0, 12.671129, 0.0), (0.0, 11.381817, 0.0)),
    ("Neck", "Spine3", (0.0, 16.291454, 1.629145), (0.0, 14.633766, 1.463377)),
    ("Neck1", "Neck", (0.0, 3.456791, 0.30243), (0.0, 4.974941, 0.435251)),
    ("Head", "Neck1", (0.0, 3.417274, 0.602559), (0.0, 4.918083, 0.86719)),
    ("HeadEnd", "Head", (0.0, 9.72773, -0.0), (0.0, 9.727722, 0.0)),
    ("RightShoulder", "Spine3", (0.0, 11.636753, 5.87917), (0.0, 10.45269, 6.225392)),
    ("RightArm", "RightShoulder", (-19.553394, 8e-06, 0.0), (-18.111942, 4e-06, 0.0)),
    ("RightForeArm", "RightArm", (-30.623638, 1.1e-05, 0.0), (-28.591759, 8e-06, 0.0)),
    ("RightHand", "RightForeArm", (-25.458359, 8e-06, 0.0), (-21.365116, 8e-06, 0.0)),
    ("RightHandMiddle1", "RightHand", (-9.328308, 4e-06, 0.0), (-10.503326, 4e-06, 0.0)),
    ("RightHandMiddle2", "RightHandMiddle1", (-4.931488, 0.0, 0.0), (-5.526688, 0.0, 0.0)),
    ("RightHandMiddle3", "RightHandMiddle2", (-3.177132, 0.0, 0.0), (-3.514343, 0.0, 0.0)),
    ("RightHandMiddle4", "RightHandMiddle3", (-1.92765, 0.0, 0.0), (-2.174561, 0.0, 0.0)),
    ("RightHandRing", "RightHand", (-0.25, -0.25, -0.855603), (-0.25, -0.25, -0.938809)),
    ("RightHandRing1", "RightHandRing", (-8.228668, 4e-06, -0.742586), (-9.254745, 4e-06, -0.835184)),
    ("RightHandRing2", "RightHandRing1", (-4.579102, 0.0, -0.413236), (-5.142273, 0.0, -0.464059)),
    ("RightHandRing3", "RightHandRing2", (-3.089668, 0.0, -0.278823), (-3.387474, 0.0, -0.305698)),
    ("RightHandRing4", "RightHandRing3", (-1.908813, 0.0, -0.172259), (-2.15332, 0.0, -0.194324)),
    ("RightHandPinky", "RightHandRing", (-0.172089, -0.25, -0.87461), (-0.164612, -0.25, -0.957479)),
    ("RightHandPinky1", "RightHandPinky", (-6.812508, 4e-06, -1.523409), (-7.679901, 4e-06, -1.717375)),
    ("RightHandPinky2", "RightHandPinky1", (-3.617294, 0.0, -0.808899), (-4.014572, 0.0, -0.897738)),
    ("RightHandPinky3", "RightHandPinky2", (-2.311783, 0.0, -0.516959), (-2.530914, 0.0, -0.565962)),
    ("RightHandPinky4", "RightHandPinky3", (-1.725502, 0.0, -0.385855), (-1.946533, 0.0, -0.435282)),
    ("RightHandIndex", "RightHand", (-0.25, -0.25, 0.855603), (-0.25, -0.25, 0.938809)),
    ("RightHandIndex1", "RightHandIndex", (-9.013367, 4e-06, 0.8134), (-10.131142, 4e-06, 0.914273)),
    ("RightHandIndex2", "RightHandIndex1", (-4.737785, 0.0, 0.427556), (-5.259697, 0.0, 0.474655)),
    ("RightHandIndex3", "RightHandIndex2", (-2.835075, 0.0, 0.255847), (-3.11467, 0.0, 0.28108)),
    ("RightHandIndex4", "RightHandIndex3", (-1.745514, 0.0, 0.157522), (-1.969109, 0.0, 0.177699)),
    ("RightHandThumb1", "RightHandIndex", (-0.172089, -0.75, 0.87461), (-0.164612, -0.75, 0.957479)),
    ("RightHandThumb2", "RightHandThumb1", (-5.4757, 0.845421, 2.271264), (-6.052307, 0.934448, 2.510436)),
    ("RightHandThumb3", "RightHandThumb2", (-3.582893, 0.553185, 1.486152), (-3.932266, 0.607124, 1.631065)),
    ("RightHandThumb4", "RightHandThumb3", (-2.19529, 0.338943, 0.910584), (-2.476494, 0.382359, 1.027225)),
    ("LeftShoulder", "Spine3", (0.0, 11.636753, 5.87917), (0.0, 10.45269, 6.225392)),
    ("LeftArm", "LeftShoulder", (19.553394, 8e-06, 0.0), (18.111942, 4e-06, 0.0)),
    ("LeftForeArm", "LeftArm", (30.623638, 1.1e-05, 0.0), (28.591759, 8e-06, 0.0)),
    ("LeftHand", "LeftForeArm", (25.458359, 8e-06, 0.0), (21.365116, 8e-06, 0.0)),
    ("LeftHandMiddle1", "LeftHand", (9.327454, 4e-06, 0.0), (9.879738, 4e-06, 0.0)),
    ("LeftHandMiddle2", "LeftHandMiddle1", (4.935944, 0.0, 0.0), (5.155434, 0.0, 0.0)),
    ("LeftHandMiddle3", "LeftHandMiddle2", (3.187286, 0.0, 0.0), (3.305817, 0.0, 0.0)),
    ("LeftHandMiddle4", "LeftHandMiddle3", (1.919037, 0.0, 0.0), (2.005173, 0.0, 0.0)),
    ("LeftHandRing", "LeftHand", (0.25, -0.25, -0.911864), (0.25, -0.25, -1.020439)),
    ("LeftHandRing1", "LeftHandRing", (8.228249, 4e-06, -0.742548), (8.692375, 4e-06, -0.784433)),
    ("LeftHandRing2", "LeftHandRing1", (4.570602, 0.0, -0.412469), (4.773117, 0.0, -0.430744)),
    ("LeftHandRing3", "LeftHandRing2", (3.097679, 0.0, -0.279546), (3.221649, 0.0, -0.290734)),
    ("LeftHandRing4", "LeftHandRing3", (1.900299, 0.0, -0.17149), (1.985573, 0.0, -0.179186)),
    ("LeftHandPinky", "LeftHandRing", (0.16703, -0.25, -0.930643), (0.157272, -0.25, -1.038779)),
    ("LeftHandPinky1", "LeftHandPinky", (6.794594, 4e-06, -1.519404), (7.183098, 4e-06, -1.60628)),
    ("LeftHandPinky2", "LeftHandPinky1", (3.623344, 0.0, -0.810251), (3.768478, 0.0, -0.842705)),
    ("LeftHandPinky3", "LeftHandPinky2", (2.307434, 0.0, -0.515988), (2.365509, 0.0, -0.528975)),
    ("LeftHandPinky4", "LeftHandPinky3", (1.717804, 0.0, -0.384134), (1.794891, 0.0, -0.401373)),
    ("LeftHandIndex", "LeftHand", (0.25, -0.25, 0.911864), (0.25, -0.25, 1.020439)),
    ("LeftHandIndex1", "LeftHandIndex", (8.99826, 4e-06, 0.812038), (9.46228, 4e-06, 0.853912)),
    ("LeftHandIndex2", "LeftHandIndex1", (4.745354, 0.0, 0.428239), (4.93573, 0.0, 0.445419)),
    ("LeftHandIndex3", "LeftHandIndex2", (2.836342, 0.0, 0.255961), (2.934341, 0.0, 0.264806)),
    ("LeftHandIndex4", "LeftHandIndex3", (1.737732, 0.0, 0.15682), (1.815712, 0.0, 0.163857)),
    ("LeftHandThumb1", "LeftHandIndex", (0.16703, -0.75, 0.930643), (0.157272, -0.75, 1.038779)),
    ("LeftHandThumb2", "LeftHandThumb1", (5.434509, 0.839062, 2.254179), (5.630173, 0.86927, 2.335339)),
    ("LeftHandThumb3", "LeftHandThumb2", (3.593353, 0.554794, 1.490485), (3.737183, 0.577003, 1.550144)),
    ("LeftHandThumb4", "LeftHandThumb3", (2.185493, 0.337429, 0.906521), (2.283577, 0.352573, 0.947204)),
    ("RightUpLeg", "Hips", (-8.246678, 0.0, 0.0), (-10.711558, 0.0, 0.0)),
    ("RightLeg", "RightUpLeg", (0.0, -42.827576, 0.0), (0.0, -40.025131, 0.0)),
    ("RightFoot", "RightLeg", (0.0, -43.165855, 0.0), (0.0, -40.242668, 0.0)),
    ("RightForeFoot", "RightFoot", (0.0, -2.559708, 0.0), (0.0, -4.238708, 0.0)),
    ("RightToeBase", "RightForeFoot", (0.0, 0.0, 10.024612), (0.0, 0.0, 16.600136)),
    ("RightToeBaseEnd", "RightToeBase", (0.0, 0.0, 14.750254), (0.0, 0.0, 6.968128)),
    ("LeftUpLeg", "Hips", (8.246678, 0.0, 0.0), (10.711558, 0.0, 0.0)),
    ("LeftLeg", "LeftUpLeg", (0.0, -42.827576, 0.0), (0.0, -40.025131, 0.0)),
    ("LeftFoot", "LeftLeg", (0.0, -43.165855, 0.0), (0.0, -40.242668, 0.0)),
    ("LeftForeFoot", "LeftFoot", (0.0, -2.559708, 0.0), (0.0, -4.238708, 0.0)),
    ("LeftToeBase", "LeftForeFoot", (0.0, 0.0, 10.024612), (0.0, 0.0, 16.600136)),
    ("LeftToeBaseEnd", "LeftToeBase", (0.0, 0.0, 14.330561), (0.0, 0.0, 8.836094)),
)

# (joint that owns the End Site, speaker-2 OFFSET, speaker-10 OFFSET), in file order.
_END_SITES: tuple[tuple[str, Vec3, Vec3], ...] = (
    ("HeadEnd", (0.0, 9.727722, -0.0), (0.0, 9.727722, -0.0)),
    ("RightHandMiddle4", (-1.927643, 0.0, 0.0), (-2.174568, 0.0, 0.0)),
    ("RightHandRing4", (-1.908813, 0.0, -0.172258), (-2.15332, 0.0, -0.194324)),
    ("RightHandPinky4", (-1.725502, 0.0, -0.385856), (-1.946526, 0.0, -0.435282)),
    ("RightHandIndex4", (-1.745514, 0.0, 0.157522), (-1.969109, 0.0, 0.1777)),
    ("RightHandThumb4", (-2.19529, 0.338943, 0.910584), (-2.476494, 0.382359, 1.027225)),
    ("LeftHandMiddle4", (1.919052, 0.0, 0.0), (2.005157, 0.0, 0.0)),
    ("LeftHandRing4", (1.900299, 0.0, -0.17149), (1.985573, 0.0, -0.179186)),
    ("LeftHandPinky4", (1.717804, 0.0, -0.384135), (1.794891, 0.0, -0.401373)),
    ("LeftHandIndex4", (1.737732, 0.0, 0.156819), (1.815712, 0.0, 0.163857)),
    ("LeftHandThumb4", (2.185501, 0.337429, 0.906523), (2.283577, 0.352573, 0.947204)),
    ("RightToeBaseEnd", (0.0, 0.0, 14.75025), (0.0, 0.0, 6.968124)),
    ("LeftToeBaseEnd", (0.0, 0.0, 14.330564), (0.0, 0.0, 8.836094)),
)

# Speaker id -> name as BEAT spells it in its take names (its data-split script lists the same
# 30 names in id order; "tiffnay" is BEAT's spelling).
BEAT_SPEAKER_NAMES: dict[int, str] = {
    1: "wayne", 2: "scott", 3: "solomon", 4: "lawrence", 5: "stewart", 6: "carla", 7: "sophie",
    8: "catherine", 9: "miranda", 10: "kieks", 11: "nidal", 12: "zhao", 13: "lu", 14: "zhang",
    15: "carlos", 16: "jorge", 17: "itoi", 18: "daiki", 19: "jaime", 20: "li", 21: "ayana",
    22: "luqi", 23: "hailing", 24: "kexin", 25: "goto", 26: "reamey", 27: "yingqing",
    28: "tiffnay", 29: "hanieh", 30: "katya",
}

_ROOT_CHANNELS = ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
_JOINT_CHANNELS = ("Xrotation", "Yrotation", "Zrotation")

BEAT_JOINT_NAMES: tuple[str, ...] = tuple(j[0] for j in _JOINTS)
_INDEX = {name: i for i, name in enumerate(BEAT_JOINT_NAMES)}
BEAT_PARENTS: tuple[int, ...] = tuple(-1 if j[1] is None else _INDEX[j[1]] for j in _JOINTS)
BEAT_CHANNELS: tuple[tuple[str, ...], ...] = tuple(
    _ROOT_CHANNELS if p < 0 else _JOINT_CHANNELS for p in BEAT_PARENTS)
# "<Joint>_<Channel>" for each of the 228 motion columns, in file order.
BEAT_CHANNEL_NAMES: tuple[str, ...] = tuple(
    f"{name}_{ch}" for name, chans in zip(BEAT_JOINT_NAMES, BEAT_CHANNELS) for ch in chans)
BEAT_END_SITE_PARENTS: tuple[int, ...] = tuple(_INDEX[e[0]] for e in _END_SITES)
BEAT_SPEAKERS_WITH_SKELETON: tuple[int, ...] = (2, 10)
_SPEAKER_COLUMN = {2: 0, 10: 1}  # which of the two offset columns belongs to a speaker


@dataclass(frozen=True)
class BeatSkeleton:
    """One speaker's BEAT hierarchy: joints in file order, offsets in cm, and its End Sites."""

    speaker_id: int
    names: tuple[str, ...]
    parents: np.ndarray  # (J,) int32, -1 for the root
    offsets: np.ndarray  # (J, 3) float64
    channels: tuple[tuple[str, ...], ...]
    end_site_parents: np.ndarray  # (E,) int32
    end_site_offsets: np.ndarray  # (E, 3) float64

    @property
    def n_channels(self) -> int:
        """Motion columns of one frame (228 for BEAT)."""
        return sum(len(c) for c in self.channels)

    def index(self, name: str) -> int:
        """Index of a joint by name."""
        return self.names.index(name)

    def channel_index(self, joint: str, channel: str) -> int:
        """Column of `<joint>_<channel>` in a motion row."""
        return BEAT_CHANNEL_NAMES.index(f"{joint}_{channel}")


def beat_skeleton(speaker_id: int) -> BeatSkeleton:
    """The BEAT skeleton of speaker 2 or 10 (the two whose offsets are known)."""
    if speaker_id not in _SPEAKER_COLUMN:
        known = ", ".join(str(s) for s in BEAT_SPEAKERS_WITH_SKELETON)
        raise ValueError(f"no BEAT skeleton is stored for speaker {speaker_id}; known: {known}")
    col = _SPEAKER_COLUMN[speaker_id]
    return BeatSkeleton(
        speaker_id=speaker_id,
        names=BEAT_JOINT_NAMES,
        parents=np.asarray(BEAT_PARENTS, dtype=np.int32),
        offsets=np.array([j[2 + col] for j in _JOINTS], dtype=np.float64),
        channels=BEAT_CHANNELS,
        end_site_parents=np.asarray(BEAT_END_SITE_PARENTS, dtype=np.int32),
        end_site_offsets=np.array([e[1 + col] for e in _END_SITES], dtype=np.float64),
    )


def speaker_name(speaker_id: int) -> str:
    """BEAT's name for a speaker id (1-30)."""
    try:
        return BEAT_SPEAKER_NAMES[speaker_id]
    except KeyError:
        raise ValueError(f"BEAT has speakers 1-30; got {speaker_id}") from None
