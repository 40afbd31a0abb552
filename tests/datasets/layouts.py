"""Small synthetic datasets in the real folder layouts of BEAT2, GENEA 2023 and ZEGGS, for ingest tests.

Every writer is deterministic in its seed and each take's content depends only on (seed, take name), so
adding or removing takes leaves the others byte-identical. Motion is a rest pose plus sums of three slow
sines per channel (0.15-1.2 Hz), so resampling between 30, 60 and 120 fps is meaningful. Audio is
"speech": a voiced tone plus noise under a raised-sine envelope for each word of the take's transcript,
silence (a -54 dB noise floor) between words; words start at 0.3 s and end at least 0.2 s before the end.

Layouts written (all names as the real datasets spell them):

- BEAT2: <root>/beat_english_v2.0.0/{smplxflame_30/<take>.npz, wave16k/<take>.wav,
  textgrid/<take>.TextGrid, train_test_split.csv}. No sem/ or emo/ folders (see write_beat2).
- GENEA 2023: <root>/<split>/{main-agent,interloctr}/{bvh,wav,tsv}/<prefix>_<role>.<ext> and
  <root>/<split>/metadata.csv; the main agent's BVH is left out in the splits named by omit_main_bvh
  ("tst" by default), as in the real test inputs.
- ZEGGS: <root>/clean/<take>.{bvh,wav} and <root>/info.csv in ZEGGS' published columns (ZEGGS_INFO_HEADER).

The synthetic SMPL-X model (write_smplx_model) stands in for the licensed SMPLX_NEUTRAL_2020.npz: its
joints at betas = 0 are exactly SMPLX_REST_JOINTS (metres, y up, facing +z, the body's left at +x).
"""
from __future__ import annotations

import re
import zlib
from pathlib import Path

import numpy as np

from pipeline.contract import SAMPLE_RATE
from pipeline.datasets.beat.skeleton import beat_skeleton
from pipeline.demo.speech import Intervals
from pipeline.formats.audio import write_wav
from pipeline.formats.bvh import Bvh, write_bvh
from pipeline.formats.textgrid import TextGrid, contiguous_tier, write_textgrid

__all__ = [
    "BEAT2_DIR",
    "BEAT2_FPS",
    "BEAT2_TAKES",
    "GENEA_FPS",
    "GENEA_JOINTS",
    "GENEA_PREFIXES",
    "GENEA_SAMPLE_RATE",
    "SMPLX_JOINT_NAMES",
    "SMPLX_MODEL_VERTICES",
    "SMPLX_PARENTS",
    "SMPLX_REST_JOINTS",
    "ZEGGS_FPS",
    "ZEGGS_INFO_HEADER",
    "ZEGGS_JOINTS",
    "ZEGGS_SAMPLE_RATE",
    "ZEGGS_TAKES",
    "ZEGGS_VALIDATION",
    "corrupt_beat2_npz",
    "corrupt_genea_tsv",
    "overstate_bvh_frames",
    "truncate_file",
    "write_beat2",
    "write_genea2023",
    "write_smplx_model",
    "write_zeggs",
    "zeggs_info_row",
]

# ---------------------------------------------------------------- dataset facts (independent of production code)

BEAT2_DIR = "beat_english_v2.0.0"
BEAT2_FPS = 30  # smplxflame_30: SMPL-X parameters at 30 fps
# wave16k is already at the contract rate, so BEAT2 audio is written at SAMPLE_RATE.
BEAT2_TAKES: tuple[tuple[str, float, str], ...] = (
    ("2_scott_0_1_1", 6.0, "train"),
    ("2_scott_0_2_2", 5.0, "test"),
    ("2_scott_0_3_3", 4.0, "val"),
    ("2_scott_0_4_4", 3.0, "additional"),
)

GENEA_FPS = 30
GENEA_SAMPLE_RATE = 44100  # the GENEA 2023 WAVs are 44.1 kHz mono
GENEA_PREFIXES: tuple[tuple[str, str, float], ...] = (
    ("trn", "trn_2023_v0_000", 5.0),
    ("trn", "trn_2023_v0_001", 4.0),
    ("val", "val_2023_v0_000", 4.0),
)
GENEA_ROLES = ("main-agent", "interloctr")
# As genea_challenge_2023's dataset/README.md ("Files") lists the fields and the organisers' baseline
# (genea-workshop/2023_ivi_baseline, process_data.py) reads them: a header line, then prefix, main agent's numeric
# id, its finger flag, the interlocutor's id, its flag. The flag's values are the baseline's finger_incl /
# finger_excl (the README writes fingers_incl / fingers_excl).
GENEA_METADATA_HEADER = "prefix,main-agent_id,main-agent_has_fingers,interloctr_id,interloctr_has_fingers"

ZEGGS_FPS = 60
ZEGGS_SAMPLE_RATE = 48000  # ZEGGS ships 48 kHz WAVs
ZEGGS_TAKES: tuple[tuple[str, float], ...] = (
    ("001_Neutral_0_x_1_0", 4.0),
    ("002_Neutral_1_x_1_0", 4.0),
    ("003_Neutral_2_x_1_0", 3.0),
    ("006_Sad_0_x_1_0", 4.0),  # ZEGGS numbers its Sad takes 006-010
)

# ---------------------------------------------------------------- SMPL-X joints

_SMPLX_BODY: tuple[tuple[str, int], ...] = (
    ("pelvis", -1), ("left_hip", 0), ("right_hip", 0), ("spine1", 0), ("left_knee", 1), ("right_knee", 2),
    ("spine2", 3), ("left_ankle", 4), ("right_ankle", 5), ("spine3", 6), ("left_foot", 7), ("right_foot", 8),
    ("neck", 9), ("left_collar", 9), ("right_collar", 9), ("head", 12), ("left_shoulder", 13),
    ("right_shoulder", 14), ("left_elbow", 16), ("right_elbow", 17), ("left_wrist", 18), ("right_wrist", 19),
    ("jaw", 15), ("left_eye_smplhf", 15), ("right_eye_smplhf", 15),
)
_FINGERS = ("index", "middle", "pinky", "ring", "thumb")


def _smplx_tree() -> tuple[tuple[str, ...], tuple[int, ...]]:
    names = [n for n, _ in _SMPLX_BODY]
    parents = [p for _, p in _SMPLX_BODY]
    for side, wrist in (("left", 20), ("right", 21)):
        for finger in _FINGERS:
            for k in (1, 2, 3):
                parents.append(wrist if k == 1 else len(names) - 1)
                names.append(f"{side}_{finger}{k}")
    return tuple(names), tuple(parents)


SMPLX_JOINT_NAMES, SMPLX_PARENTS = _smplx_tree()

# Rest joints of the synthetic model, left side and midline (metres); the right side mirrors x.
_REST_LEFT: dict[str, tuple[float, float, float]] = {
    "pelvis": (0.0, 0.0, 0.0), "left_hip": (0.06, -0.09, -0.01), "spine1": (0.0, 0.11, -0.02),
    "left_knee": (0.11, -0.47, 0.0), "spine2": (0.0, 0.25, 0.0), "left_ankle": (0.09, -0.87, -0.04),
    "spine3": (0.0, 0.31, 0.02), "left_foot": (0.12, -0.93, 0.08), "neck": (0.0, 0.52, -0.01),
    "left_collar": (0.08, 0.43, 0.0), "head": (0.0, 0.61, 0.04), "left_shoulder": (0.17, 0.46, -0.01),
    "left_elbow": (0.43, 0.44, -0.03), "left_wrist": (0.68, 0.45, -0.03), "jaw": (0.0, 0.58, 0.05),
    "left_eye_smplhf": (0.03, 0.66, 0.11),
}
# Each finger joint relative to its parent (left hand, T-pose: fingers along +x).
_FINGER_STEPS: dict[str, tuple[tuple[float, float, float], ...]] = {
    "index": ((0.09, -0.005, 0.025), (0.035, 0.0, 0.0), (0.025, 0.0, 0.0)),
    "middle": ((0.095, -0.005, 0.003), (0.035, 0.0, 0.0), (0.03, 0.0, 0.0)),
    "pinky": ((0.075, -0.01, -0.035), (0.02, 0.0, 0.0), (0.02, 0.0, 0.0)),
    "ring": ((0.088, -0.007, -0.015), (0.03, 0.0, 0.0), (0.025, 0.0, 0.0)),
    "thumb": ((0.025, -0.015, 0.03), (0.025, -0.005, 0.02), (0.025, 0.0, 0.015)),
}


def _smplx_rest() -> np.ndarray:
    out = np.zeros((len(SMPLX_JOINT_NAMES), 3))
    mirror = np.array([-1.0, 1.0, 1.0])
    for j, name in enumerate(SMPLX_JOINT_NAMES):
        left = name.replace("right_", "left_")
        sign = mirror if name.startswith("right_") else np.ones(3)
        if left in _REST_LEFT:
            out[j] = sign * _REST_LEFT[left]
        else:  # a finger joint: parent (already filled, parents come first) plus its step
            finger, k = left[len("left_"):-1], int(left[-1])
            out[j] = out[SMPLX_PARENTS[j]] + sign * _FINGER_STEPS[finger][k - 1]
    return out


# (55, 3) joints of write_smplx_model's model at betas = 0: J_regressor @ v_template reproduces them exactly.
SMPLX_REST_JOINTS = _smplx_rest()
SMPLX_MODEL_VERTICES = 200  # 3 per joint (165) plus 35 loose ones with no regressor weight
_REGRESSOR_WEIGHTS = np.array([0.5, 0.3, 0.2])

# ---------------------------------------------------------------- shared synthesis

_WORDS = ("so", "i", "think", "that", "the", "main", "thing", "is", "really", "about", "people", "and", "time",
          "we", "talk", "every", "day", "well", "right", "okay", "music", "story", "home", "because")
# GENEA transcripts hold some multi-word annotations and filled pauses.
_GENEA_WORDS = _WORDS + ("you know", "uh", "um,")


def _rng(seed: int, name: str, stream: int) -> np.random.Generator:
    """One independent stream per (seed, take, purpose)."""
    return np.random.default_rng([seed, zlib.crc32(name.encode("utf-8")), stream])


def _speech(rng: np.random.Generator, seconds: float, vocab: tuple[str, ...]) -> Intervals:
    """Words of 0.18-0.45 s with 0.05-0.35 s gaps, from 0.3 s to at most seconds - 0.2 (ms-rounded)."""
    n = int(seconds / 0.23) + 1
    dur = rng.uniform(0.18, 0.45, n)
    gap = rng.uniform(0.05, 0.35, n)
    starts = np.round(0.3 + np.concatenate([[0.0], np.cumsum(dur + gap)[:-1]]), 3)
    ends = np.round(starts + dur, 3)
    keep = ends <= seconds - 0.2
    if not keep.any():
        raise ValueError(f"a take of {seconds} s is too short for one word; use at least 1 s")
    labels = [str(w) for w in rng.choice(vocab, n)]
    return Intervals(starts[keep], ends[keep], [w for w, k in zip(labels, keep) if k])


def _render_speech(rng: np.random.Generator, words: Intervals, seconds: float, rate: int) -> np.ndarray:
    """(round(seconds * rate),) float32 in [-0.8, 0.8]: voiced noise bursts under the words."""
    n = round(seconds * rate)
    t = np.arange(n) / rate
    k = np.searchsorted(words.starts, t, side="right") - 1
    kk = np.maximum(k, 0)
    inside = (k >= 0) & (t < words.ends[kk])
    phase = np.clip((t - words.starts[kk]) / (words.ends[kk] - words.starts[kk]), 0.0, 1.0)
    env = np.where(inside, np.sin(np.pi * phase), 0.0)
    f0 = 120.0 + 30.0 * np.sin(2 * np.pi * 0.7 * t)
    voiced = np.sin(2 * np.pi * np.cumsum(f0) / rate)
    x = env * (0.6 * voiced + 0.2 * rng.standard_normal(n)) + 0.002 * rng.standard_normal(n)
    return (0.8 * x / np.abs(x).max()).astype(np.float32)


def _sines(rng: np.random.Generator, t: np.ndarray, amp: np.ndarray) -> np.ndarray:
    """(T, n) sums of three sines per column at 0.15-1.2 Hz, |value| <= amp[column]."""
    amp = np.asarray(amp, dtype=np.float64)
    n = amp.shape[0]
    freq = rng.uniform(0.15, 1.2, (n, 3))
    phase = rng.uniform(0.0, 2 * np.pi, (n, 3))
    w = rng.uniform(0.2, 1.0, (n, 3))
    w /= w.sum(axis=1, keepdims=True)
    waves = np.sin(2 * np.pi * t[:, None, None] * freq + phase)  # (T, n, 3)
    return (waves * w).sum(axis=2) * amp


def _write_csv(path: Path, header: str, rows: list[tuple[str, ...]]) -> None:
    path.write_text("\n".join([header] + [",".join(r) for r in rows]) + "\n", encoding="utf-8")


# ---------------------------------------------------------------- BEAT2

def _smplx_poses(rng: np.random.Generator, n_frames: int) -> np.ndarray:
    """(T, 165) axis-angle: arms lowered ~46 degrees, elbows and fingers a little bent, all under 57 degrees."""
    idx = {n: i for i, n in enumerate(SMPLX_JOINT_NAMES)}
    base = np.zeros((len(SMPLX_JOINT_NAMES), 3))
    amp = np.full(len(SMPLX_JOINT_NAMES), 0.12)  # radians per component
    for side, s in (("left", 1.0), ("right", -1.0)):
        base[idx[f"{side}_shoulder"]] = (0.0, 0.0, -0.8 * s)  # T-pose arm swung down towards the hips
        base[idx[f"{side}_elbow"]] = (0.0, -0.3 * s, 0.0)
        for finger in _FINGERS:
            for k in (1, 2, 3):
                base[idx[f"{side}_{finger}{k}"]] = (0.0, 0.0, -0.3 * s)  # relaxed curl
                amp[idx[f"{side}_{finger}{k}"]] = 0.08
        amp[idx[f"{side}_eye_smplhf"]] = 0.05
    base[idx["jaw"]] = (0.1, 0.0, 0.0)
    amp[idx["jaw"]] = 0.08
    t = np.arange(n_frames) / BEAT2_FPS
    poses = base.reshape(1, -1) + _sines(rng, t, np.repeat(amp, 3))
    return poses.astype(np.float32)


def _write_beat2_take(base: Path, take: str, seconds: float, seed: int) -> None:
    n_frames = round(seconds * BEAT2_FPS)
    t = np.arange(n_frames) / BEAT2_FPS
    motion_rng, face_rng = _rng(seed, take, 0), _rng(seed, take, 1)
    poses = _smplx_poses(motion_rng, n_frames)
    trans = (np.array([0.0, 0.0, 0.0]) + _sines(motion_rng, t, np.array([0.03, 0.01, 0.03]))).astype(np.float32)
    betas = np.concatenate([face_rng.normal(0.0, 0.5, 10), face_rng.normal(0.0, 0.02, 290)]).astype(np.float32)
    expressions = _sines(face_rng, t, np.concatenate([np.full(10, 0.5), np.full(90, 0.1)])).astype(np.float32)
    with open(base / "smplxflame_30" / f"{take}.npz", "wb") as fh:  # a handle keeps np.savez from renaming
        np.savez(fh, betas=betas, poses=poses, expressions=expressions, trans=trans,
                 mocap_frame_rate=np.array(BEAT2_FPS), gender=np.array("neutral"), model=np.array("smplx2020"))
    speech_rng = _rng(seed, take, 2)
    words = _speech(speech_rng, seconds, _WORDS)
    write_wav(base / "wave16k" / f"{take}.wav", _render_speech(speech_rng, words, seconds, SAMPLE_RATE),
              SAMPLE_RATE, "PCM_16")
    write_textgrid(base / "textgrid" / f"{take}.TextGrid",
                   TextGrid(0.0, seconds, {"words": contiguous_tier("words", words, seconds)}))


def write_beat2(root: str | Path, takes: tuple[tuple[str, float, str], ...] = BEAT2_TAKES, seed: int = 0) -> Path:
    """Write (take, seconds, split) takes in the BEAT2 layout under root; returns root/beat_english_v2.0.0.

    No sem/ labels: the demo corpus has no standalone writer for BEAT's .txt labels.
    """
    base = Path(root) / BEAT2_DIR
    for sub in ("smplxflame_30", "wave16k", "textgrid"):
        (base / sub).mkdir(parents=True, exist_ok=True)
    for take, seconds, _ in takes:
        _write_beat2_take(base, take, seconds, seed)
    _write_csv(base / "train_test_split.csv", "id,type", [(take, split) for take, _, split in takes])
    return base


def write_smplx_model(path: str | Path, seed: int = 0) -> Path:
    """Write a synthetic SMPL-X-format model .npz whose rest joints (betas = 0) are SMPLX_REST_JOINTS.

    Joint j is the 0.5/0.3/0.2-weighted mean of vertices 3j, 3j+1, 3j+2 (placed around it so the mean is
    exact); vertices 165..199 hang near random joints with no regressor weight. shapedirs[..., 0] scales the
    body by 3 % per unit beta about the origin, shapedirs[..., 1] widens it (x, z) by 1 %; the other shape
    directions are small noise and the 100 expression directions move head/jaw vertices only. So the joints
    for betas b are J = J_regressor @ (v_template + shapedirs[:, :, :300] @ b), and for b = (1, 0, ...)
    exactly 1.03 * SMPLX_REST_JOINTS. LBS weights are one-hot (each vertex follows its joint).
    """
    path = Path(path)
    rng = np.random.default_rng([seed, 55])
    n_joints = len(SMPLX_JOINT_NAMES)
    w = _REGRESSOR_WEIGHTS
    d1, d2 = rng.normal(0.0, 0.01, (2, n_joints, 3))
    d3 = -(w[0] * d1 + w[1] * d2) / w[2]  # makes the weighted mean of the three vertices the joint itself
    around = SMPLX_REST_JOINTS[:, None, :] + np.stack([d1, d2, d3], axis=1)  # (55, 3, 3)
    n_loose = SMPLX_MODEL_VERTICES - 3 * n_joints
    loose_joint = rng.integers(0, n_joints, n_loose)
    loose = SMPLX_REST_JOINTS[loose_joint] + rng.normal(0.0, 0.02, (n_loose, 3))
    v_template = np.concatenate([around.reshape(-1, 3), loose])
    owner = np.concatenate([np.repeat(np.arange(n_joints), 3), loose_joint])

    regressor = np.zeros((n_joints, SMPLX_MODEL_VERTICES))
    regressor[np.repeat(np.arange(n_joints), 3), np.arange(3 * n_joints)] = np.tile(w, n_joints)
    shapedirs = np.zeros((SMPLX_MODEL_VERTICES, 3, 400))
    shapedirs[:, :, 0] = 0.03 * v_template
    shapedirs[:, :, 1] = 0.01 * v_template * np.array([1.0, 0.0, 1.0])
    shapedirs[:, :, 2:300] = rng.normal(0.0, 1e-3, (SMPLX_MODEL_VERTICES, 3, 298)) / np.arange(3, 301)
    face = np.isin(owner, [SMPLX_JOINT_NAMES.index(n) for n in ("head", "jaw", "left_eye_smplhf",
                                                               "right_eye_smplhf")])
    shapedirs[face, :, 300:] = rng.normal(0.0, 1e-3, (int(face.sum()), 3, 100))
    parents = np.array(SMPLX_PARENTS, dtype=np.int64)
    parents[parents < 0] = 2**32 - 1  # how the released files store the root's missing parent
    kintree = np.stack([parents, np.arange(n_joints, dtype=np.int64)])
    weights = np.zeros((SMPLX_MODEL_VERTICES, n_joints))
    weights[np.arange(SMPLX_MODEL_VERTICES), owner] = 1.0
    faces = np.arange(3 * n_joints, dtype=np.int32).reshape(n_joints, 3)
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "wb") as fh:
        np.savez(fh, v_template=v_template, shapedirs=shapedirs, J_regressor=regressor, kintree_table=kintree,
                 weights=weights, f=faces)
    return path


# ---------------------------------------------------------------- BVH skeletons and motion

_Joint = tuple[str, str | None, tuple[float, float, float]]


def _mirrored(joints: tuple[_Joint, ...], side: str, other: str) -> tuple[_Joint, ...]:
    """The other side's copy of one side's joints: `side` in names becomes `other`, x is negated."""
    return tuple((n.replace(side, other), p.replace(side, other) if p else p, (-o[0], o[1], o[2]))
                 for n, p, o in joints)


_TWH_RIGHT_ARM: tuple[_Joint, ...] = (
    ("b_r_shoulder", "b_spine3", (-3.0, 13.0, 1.5)),
    ("p_r_scap", "b_r_shoulder", (-10.0, 0.5, -2.0)),
    ("b_r_arm", "p_r_scap", (-5.5, 0.0, 0.0)),
    ("b_r_arm_twist", "b_r_arm", (-14.0, 0.0, 0.0)),
    ("b_r_forearm", "b_r_arm_twist", (-14.0, 0.0, 0.0)),
    ("b_r_wrist_twist", "b_r_forearm", (-13.0, 0.0, 0.0)),
    ("b_r_wrist", "b_r_wrist_twist", (-12.5, 0.0, 0.0)),
)
_TWH_LEFT_LEG: tuple[_Joint, ...] = (
    ("b_l_upleg", "b_root", (9.0, -3.0, 0.0)),
    ("b_l_leg", "b_l_upleg", (0.0, -44.0, 0.0)),
    ("b_l_foot", "b_l_leg", (0.0, -43.0, 0.0)),
)
# Talking With Hands naming, DFS order; offsets in cm. b_root stands 97 cm above body_world (the floor).
_GENEA_SKELETON: tuple[_Joint, ...] = (
    ("body_world", None, (0.0, 0.0, 0.0)),
    ("b_root", "body_world", (0.0, 97.0, 0.0)),
    ("b_spine0", "b_root", (0.0, 6.0, -1.5)),
    ("b_spine1", "b_spine0", (0.0, 10.5, 0.0)),
    ("b_spine2", "b_spine1", (0.0, 10.5, 0.5)),
    ("b_spine3", "b_spine2", (0.0, 10.5, 1.0)),
    ("b_neck0", "b_spine3", (0.0, 17.0, 1.5)),
    ("b_head", "b_neck0", (0.0, 9.5, 1.0)),
    *_TWH_RIGHT_ARM,
    *_mirrored(_TWH_RIGHT_ARM, "_r_", "_l_"),
    *_TWH_LEFT_LEG,
    *_mirrored(_TWH_LEFT_LEG, "_l_", "_r_"),
)
_GENEA_END_SITES = {"b_head": (0.0, 18.0, 0.0), "b_r_wrist": (-9.0, 0.0, 0.0), "b_l_wrist": (9.0, 0.0, 0.0),
                    "b_l_foot": (0.0, -7.0, 13.0), "b_r_foot": (0.0, -7.0, 13.0)}
GENEA_JOINTS: tuple[str, ...] = tuple(j[0] for j in _GENEA_SKELETON)
_GENEA_ROTATION = ("Zrotation", "Xrotation", "Yrotation")
_GENEA_REST = {"b_r_arm": {"Z": 70.0}, "b_l_arm": {"Z": -70.0}, "b_r_forearm": {"Y": 15.0},
               "b_l_forearm": {"Y": -15.0}}
_GENEA_AMP = {"b_r_arm": 12.0, "b_l_arm": 12.0, "b_r_forearm": 15.0, "b_l_forearm": 15.0, "b_neck0": 5.0,
              "b_head": 6.0, "b_r_wrist": 10.0, "b_l_wrist": 10.0, "b_l_upleg": 2.0, "b_r_upleg": 2.0,
              "b_l_leg": 2.0, "b_r_leg": 2.0, "b_l_foot": 2.0, "b_r_foot": 2.0}

# ZEGGS: BEAT-like names, offsets taken from BEAT speaker 2 scaled to a slightly taller actor (cm).
ZEGGS_JOINTS: tuple[str, ...] = (
    "Hips", "Spine", "Spine1", "Spine2", "Spine3", "Neck", "Neck1", "Head",
    "RightShoulder", "RightArm", "RightForeArm", "RightHand",
    "LeftShoulder", "LeftArm", "LeftForeArm", "LeftHand",
    "RightUpLeg", "RightLeg", "RightFoot", "LeftUpLeg", "LeftLeg", "LeftFoot",
)
_ZEGGS_SCALE = 1.05
# End Sites of head and hands borrowed from the BEAT joint that follows them; feet end at the toes, on the floor.
_ZEGGS_END_FROM = {"Head": "HeadEnd", "RightHand": "RightHandMiddle1", "LeftHand": "LeftHandMiddle1"}
_ZEGGS_SOLE_CM = 8.0  # ankle to floor
_ZEGGS_TOE = (0.0, -_ZEGGS_SOLE_CM, 12.0)
_ZEGGS_ROTATION = ("Zrotation", "Yrotation", "Xrotation")
_ZEGGS_REST = {"RightArm": {"Z": 75.0}, "LeftArm": {"Z": -75.0}, "RightForeArm": {"Y": 18.0},
               "LeftForeArm": {"Y": -18.0}, "Spine": {"X": 2.0}}
_ZEGGS_AMP = {"RightArm": 12.0, "LeftArm": 12.0, "RightForeArm": 15.0, "LeftForeArm": 15.0, "Head": 6.0,
              "Neck": 4.0, "RightHand": 10.0, "LeftHand": 10.0, "RightUpLeg": 2.0, "LeftUpLeg": 2.0,
              "RightLeg": 2.0, "LeftLeg": 2.0, "RightFoot": 2.0, "LeftFoot": 2.0}


def _skeleton_bvh(joints: tuple[_Joint, ...], end_sites: dict[str, tuple[float, float, float]],
                  rotation: tuple[str, ...], joint_positions: bool, fps: int, n_frames: int) -> Bvh:
    """A Bvh with the hierarchy filled in and zero motion (the caller fills the motion)."""
    names = [j[0] for j in joints]
    parents = [-1 if p is None else names.index(p) for _, p, _ in joints]
    position = ("Xposition", "Yposition", "Zposition")
    channels = [position + rotation if p < 0 or joint_positions else rotation for p in parents]
    n_channels = sum(len(c) for c in channels)
    return Bvh(names=names, parents=np.array(parents), offsets=np.array([j[2] for j in joints]),
               channels=channels, end_site_parents=np.array([names.index(n) for n in end_sites]),
               end_site_offsets=np.array(list(end_sites.values())).reshape(-1, 3), frame_time=1.0 / fps,
               header_frames=n_frames, motion=np.zeros((n_frames, n_channels), dtype=np.float32))


def _fill_motion(bvh: Bvh, rng: np.random.Generator, root_pos: tuple[float, float, float], root_yaw: float,
                 rest: dict[str, dict[str, float]], amp: dict[str, float], fps: int) -> None:
    """Rest pose + slow sines: rotations in degrees, the root sways 3 cm; non-root positions stay at OFFSET."""
    base, spread = [], []
    for j, (name, chans) in enumerate(zip(bvh.names, bvh.channels)):  # loop over channels, not frames
        for c in chans:
            axis, kind = c[0], c[1:]
            if kind == "position":
                base.append(root_pos["XYZ".index(axis)] if bvh.parents[j] < 0 else bvh.offsets[j, "XYZ".index(axis)])
                spread.append((1.0 if axis == "Y" else 3.0) if bvh.parents[j] < 0 else 0.0)
            else:
                yaw = root_yaw if bvh.parents[j] < 0 and axis == "Y" else 0.0
                base.append(rest.get(name, {}).get(axis, 0.0) + yaw)
                spread.append(amp.get(name, 3.0))
    t = np.arange(bvh.n_frames) / fps
    bvh.motion = (np.array(base) + _sines(rng, t, np.array(spread))).astype(np.float32)


# ---------------------------------------------------------------- GENEA 2023

def _genea_role(split_dir: Path, prefix: str, role: str, seconds: float, seed: int, write_bvh_file: bool,
                joint_positions: bool) -> None:
    stem = f"{prefix}_{role}"
    # The real test inputs have no main-agent/bvh folder at all, so it is made only when written.
    for sub in ("bvh", "wav", "tsv") if write_bvh_file else ("wav", "tsv"):
        (split_dir / role / sub).mkdir(parents=True, exist_ok=True)
    speech_rng = _rng(seed, stem, 2)
    words = _speech(speech_rng, seconds, _GENEA_WORDS)
    write_wav(split_dir / role / "wav" / f"{stem}.wav",
              _render_speech(speech_rng, words, seconds, GENEA_SAMPLE_RATE), GENEA_SAMPLE_RATE, "PCM_16")
    lines = "".join(f"{s:.3f}\t{e:.3f}\t{w}\n" for s, e, w in zip(words.starts, words.ends, words.labels))
    (split_dir / role / "tsv" / f"{stem}.tsv").write_text(lines, encoding="utf-8")
    if write_bvh_file:
        n_frames = round(seconds * GENEA_FPS)
        bvh = _skeleton_bvh(_GENEA_SKELETON, _GENEA_END_SITES, _GENEA_ROTATION, joint_positions, GENEA_FPS,
                            n_frames)
        # The interlocutor stands 150 cm in front of the main agent, facing it.
        facing = ((0.0, 0.0, 0.0), 0.0) if role == "main-agent" else ((0.0, 0.0, 150.0), 180.0)
        _fill_motion(bvh, _rng(seed, stem, 0), facing[0], facing[1], _GENEA_REST, _GENEA_AMP, GENEA_FPS)
        write_bvh(split_dir / role / "bvh" / f"{stem}.bvh", bvh)


def write_genea2023(root: str | Path, prefixes: tuple[tuple[str, str, float], ...] = GENEA_PREFIXES,
                    seed: int = 0, *, omit_main_bvh: tuple[str, ...] = ("tst",),
                    joint_positions: bool = False) -> Path:
    """Write (split, prefix, seconds) recordings in the GENEA 2023 layout under root; returns root.

    Both roles get bvh/wav/tsv, except no main-agent BVH in the splits of `omit_main_bvh` (the real test
    inputs). BVHs are 30 fps with ZXY rotation channels; joint_positions=True also gives every joint
    Xposition Yposition Zposition channels (constant at its OFFSET), as MotionBuilder exports do.
    metadata.csv rows: prefix, numeric main-agent id, finger_incl, another numeric id for the interlocutor,
    finger_incl (even rows) or finger_excl (odd rows).
    """
    root = Path(root)
    rows: dict[str, list[tuple[str, ...]]] = {}
    ids = ("2", "7", "12", "17", "4")
    for i, (split, prefix, seconds) in enumerate(prefixes):
        for role in GENEA_ROLES:
            keep_bvh = not (role == "main-agent" and split in omit_main_bvh)
            _genea_role(root / split, prefix, role, seconds, seed, keep_bvh, joint_positions)
        fingers = "finger_incl" if i % 2 == 0 else "finger_excl"
        rows.setdefault(split, []).append((prefix, ids[i % 5], "finger_incl", ids[(i + 1) % 5], fingers))
    for split, split_rows in rows.items():
        _write_csv(root / split / "metadata.csv", GENEA_METADATA_HEADER, split_rows)
    return root


# ---------------------------------------------------------------- ZEGGS

def _zeggs_skeleton() -> tuple[tuple[_Joint, ...], dict[str, tuple[float, float, float]], float]:
    """ZEGGS joints (name, parent, offset), End Sites, and the standing hip height, all in cm."""
    beat = beat_skeleton(2)
    joints = []
    for name in ZEGGS_JOINTS:
        i = beat.index(name)
        parent = beat.names[beat.parents[i]] if beat.parents[i] >= 0 else None
        joints.append((name, parent, tuple(float(x) for x in _ZEGGS_SCALE * beat.offsets[i])))
    ends = {j: tuple(float(x) for x in _ZEGGS_SCALE * beat.offsets[beat.index(b)]) for j, b in _ZEGGS_END_FROM.items()}
    ends.update({foot: tuple(_ZEGGS_SCALE * x for x in _ZEGGS_TOE) for foot in ("RightFoot", "LeftFoot")})
    leg = -sum(beat.offsets[beat.index(j), 1] for j in ("RightLeg", "RightFoot"))
    return tuple(joints), ends, _ZEGGS_SCALE * (leg + _ZEGGS_SOLE_CM)


# ZEGGS' data/info.csv header as published (ubisoft/ubisoft-laforge-ZeroEGGS, data/info.csv, checked column by
# column): one row per capture, anim_bvh and audio_filename the original/ file names, validation TRUE/FALSE.
ZEGGS_INFO_HEADER = ("audio_filename,audio_start_time,audio_end_time,audio_duration,audio_clap_time,anim_fbx_file,"
                     "anim_start_time,anim_end_time,anim_duration,anim_clap_time,style,capture_session,"
                     "acting_start_time,acting_end_time,anim_bvh,validation")
ZEGGS_VALIDATION = ("002_Neutral_1",)  # captures written with validation TRUE (the rest FALSE)


def zeggs_info_row(capture: str, validation: bool, n: int = 0) -> tuple[str, ...]:
    """One info.csv row of a capture (`001_Neutral_0`, `001_Neutral_0_mirror`) in the published value styles:
    HH:MM:SS:FF timecodes (the second session's audio ones padded with spaces, as there), an empty
    audio_clap_time, the .fbx name with its capture date, TRUE/FALSE."""
    original = capture.removesuffix("_mirror")
    style = capture.split("_")[1]
    mirror = "_mirror" if capture.endswith("_mirror") else ""
    pad = "   " if n % 2 else ""
    start = f"09:{28 + n % 30:02d}:00:01"
    return (f"{original}.wav", f"{start}{pad}", f"09:{30 + n % 30:02d}:26:12{pad}", f"00:02:26:11{pad}", "",
            f"20210604_{original}_02{mirror}.fbx", f"09:{28 + n % 30:02d}:03:35", f"09:{30 + n % 30:02d}:18:50",
            "00:02:15:15", "No Clapping" if n % 3 == 2 else f"09:{28 + n % 30:02d}:10:22", style, "1" if n < 2 else "2",
            f"09:{28 + n % 30:02d}:15:21", f"09:{30 + n % 30:02d}:16:47", f"{capture}.bvh",
            "TRUE" if validation else "FALSE")


def write_zeggs(root: str | Path, takes: tuple[tuple[str, float], ...] = ZEGGS_TAKES, seed: int = 0, *,
                joint_positions: bool = False, validation: tuple[str, ...] = ZEGGS_VALIDATION,
                info: bool = True) -> Path:
    """Write (take, seconds) takes in the ZEGGS layout under root (60 fps BVH, 48 kHz WAV); returns root.

    As the dataset unpacks: <root>/clean/<take>.{bvh,wav} and <root>/info.csv (ZEGGS_INFO_HEADER, a row per
    take's capture: the take name without `_x_1_0`; validation TRUE for the captures in `validation`);
    info=False leaves info.csv out. Rotation channels are ZYX (BEAT's are XYZ, GENEA's ZXY);
    joint_positions=True adds position channels to every joint.
    """
    root = Path(root)
    clean = root / "clean"
    clean.mkdir(parents=True, exist_ok=True)
    joints, ends, hip_height = _zeggs_skeleton()
    for take, seconds in takes:
        n_frames = round(seconds * ZEGGS_FPS)
        bvh = _skeleton_bvh(joints, ends, _ZEGGS_ROTATION, joint_positions, ZEGGS_FPS, n_frames)
        _fill_motion(bvh, _rng(seed, take, 0), (0.0, hip_height, 0.0), 0.0, _ZEGGS_REST, _ZEGGS_AMP, ZEGGS_FPS)
        write_bvh(clean / f"{take}.bvh", bvh)
        speech_rng = _rng(seed, take, 2)
        words = _speech(speech_rng, seconds, _WORDS)
        write_wav(clean / f"{take}.wav", _render_speech(speech_rng, words, seconds, ZEGGS_SAMPLE_RATE),
                  ZEGGS_SAMPLE_RATE, "PCM_16")
    if info:
        captures = [re.sub(r"_x_\d+_\d+$", "", take) for take, _ in takes]
        _write_csv(root / "info.csv", ZEGGS_INFO_HEADER,
                   [zeggs_info_row(c, c in validation, n) for n, c in enumerate(captures)])
    return root


# ---------------------------------------------------------------- damaged inputs

def corrupt_beat2_npz(path: str | Path) -> Path:
    """Rewrite a BEAT2 npz in place with `poses` cut to (T, 160) (5 values short); other keys unchanged."""
    path = Path(path)
    with np.load(path) as z:
        data = {k: z[k] for k in z.files}
    data["poses"] = data["poses"][:, :160]
    with open(path, "wb") as fh:
        np.savez(fh, **data)
    return path


def truncate_file(path: str | Path, keep_bytes: int) -> Path:
    """Cut a file to its first keep_bytes bytes (an interrupted download or copy)."""
    path = Path(path)
    data = path.read_bytes()
    if not 0 <= keep_bytes < len(data):
        raise ValueError(f"{path}: keep_bytes must be in [0, {len(data)}), got {keep_bytes}")
    path.write_bytes(data[:keep_bytes])
    return path


def corrupt_genea_tsv(path: str | Path, line: int = 2) -> int:
    """Replace the start time on 1-based `line` of a GENEA tsv with the non-numeric '0:01.5'; returns line."""
    path = Path(path)
    lines = path.read_text(encoding="utf-8").splitlines(keepends=True)
    if not 1 <= line <= len(lines):
        raise ValueError(f"{path}: has {len(lines)} lines, cannot damage line {line}")
    lines[line - 1] = "0:01.5\t" + lines[line - 1].split("\t", 1)[1]
    path.write_text("".join(lines), encoding="utf-8")
    return line


def overstate_bvh_frames(path: str | Path, extra: int = 10) -> tuple[int, int]:
    """Make a BVH's 'Frames:' header claim `extra` more frames than it holds; returns (claimed, held)."""
    path = Path(path)
    data = path.read_bytes()
    m = re.search(rb"(?m)^Frames:[ \t]*(\d+)", data)
    if m is None:
        raise ValueError(f"{path}: no 'Frames:' line")
    held = int(m.group(1))
    path.write_bytes(data[:m.start(1)] + str(held + extra).encode() + data[m.end(1):])
    return held + extra, held
