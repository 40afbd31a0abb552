"""SMPL-X motion archives (BEAT2's `smplxflame_30/*.npz`) and SMPL-X model files, read and written.

A motion archive holds `poses` (T, 165): axis-angle rotations of the 55 SMPL-X joints, `trans` (T, 3) metres,
`betas` (300,) body shape, `expressions` (T, 100) face, `mocap_frame_rate` and `gender`/`model` strings.
A model file (licensed by the Max Planck Institute, never shipped) gives the rest joints of a body shape:
J = J_regressor @ (v_template + shapedirs[..., :n] @ betas[:n]); gesturedb needs nothing else of it (no skinning).
"""
from __future__ import annotations

import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from pipeline.errors import MotionError

SMPLX_JOINTS = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2", "left_ankle", "right_ankle",
    "spine3", "left_foot", "right_foot", "neck", "left_collar", "right_collar", "head", "left_shoulder",
    "right_shoulder", "left_elbow", "right_elbow", "left_wrist", "right_wrist", "jaw", "left_eye_smplhf",
    "right_eye_smplhf",
    *(f"{side}_{finger}{k}" for side in ("left", "right")
      for finger in ("index", "middle", "pinky", "ring", "thumb") for k in (1, 2, 3)),
)
_BODY_PARENTS = (-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 15, 15, 15)
# each finger: its first joint hangs from the wrist (20 left, 21 right), the next two from the one before
SMPLX_PARENTS = np.array(_BODY_PARENTS + tuple(
    (wrist if k == 0 else 25 + 15 * side + 3 * finger + k - 1)
    for side, wrist in ((0, 20), (1, 21)) for finger in range(5) for k in range(3)), dtype=np.int32)
N_JOINTS = len(SMPLX_JOINTS)  # 55
POSE_VALUES = 3 * N_JOINTS  # 165


@dataclass
class SmplxMotion:
    """One SMPL-X motion archive: per-frame joint rotations and root translation, plus the body shape."""

    rotvecs: np.ndarray  # (T, 55, 3) axis-angle, radians
    trans: np.ndarray  # (T, 3) metres
    betas: np.ndarray  # (B,) shape coefficients
    fps: float
    expressions: np.ndarray | None = None  # (T, E)
    gender: str = "neutral"

    @property
    def n_frames(self) -> int:
        return int(self.rotvecs.shape[0])


def _load_npz(path: Path, what: str) -> dict[str, np.ndarray]:
    try:
        with np.load(path, allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except FileNotFoundError:
        raise MotionError(path, f"{what} not found") from None
    except (OSError, ValueError, zipfile.BadZipFile, EOFError) as e:
        raise MotionError(path, f"not a readable .npz {what}: {e}") from None


def read_smplx_motion(path: str | Path) -> SmplxMotion:
    """Read a BEAT2-layout SMPL-X motion archive, checking every array's shape and values."""
    path = Path(path)
    z = _load_npz(path, "SMPL-X motion archive")
    missing = [k for k in ("poses", "trans", "mocap_frame_rate") if k not in z]
    if missing:
        raise MotionError(path, f"SMPL-X archive lacks {', '.join(missing)} (has {', '.join(sorted(z)) or 'nothing'})")
    poses, trans = np.asarray(z["poses"], np.float64), np.asarray(z["trans"], np.float64)
    if poses.ndim != 2 or poses.shape[1] != POSE_VALUES:
        raise MotionError(path, f"poses must be (frames, {POSE_VALUES}) axis-angle values of {N_JOINTS} joints, "
                                f"got shape {poses.shape}")
    if trans.shape != (poses.shape[0], 3):
        raise MotionError(path, f"trans must be ({poses.shape[0]}, 3) like poses' frames, got shape {trans.shape}")
    fps = float(np.asarray(z["mocap_frame_rate"]).reshape(-1)[0])
    if not np.isfinite(fps) or fps <= 0:
        raise MotionError(path, f"mocap_frame_rate must be a positive number, got {fps}")
    bad = ~np.isfinite(poses).all(axis=1) | ~np.isfinite(trans).all(axis=1)
    if bad.any():
        raise MotionError(path, f"non-finite values in {int(bad.sum())} frame(s), first at frame {int(np.argmax(bad))}")
    betas = np.asarray(z.get("betas", np.zeros(0)), np.float64).reshape(-1)
    expressions = np.asarray(z["expressions"], np.float32) if "expressions" in z else None
    gender = str(np.asarray(z["gender"]).reshape(-1)[0]) if "gender" in z else "neutral"
    return SmplxMotion(poses.reshape(-1, N_JOINTS, 3), trans, betas, fps, expressions, gender)


def write_smplx_motion(path: str | Path, motion: SmplxMotion) -> Path:
    """Write a motion archive in BEAT2's layout (what `read_smplx_motion` and BEAT2's own loaders read)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    n = motion.n_frames
    expressions = motion.expressions if motion.expressions is not None else np.zeros((n, 100), np.float32)
    betas = np.zeros(300, np.float32)
    betas[: min(300, motion.betas.size)] = motion.betas[:300]
    np.savez(path, poses=motion.rotvecs.reshape(n, POSE_VALUES).astype(np.float32),
             trans=motion.trans.astype(np.float32), betas=betas, expressions=expressions.astype(np.float32),
             mocap_frame_rate=np.array(motion.fps), gender=np.array(motion.gender), model=np.array("smplx2020"))
    return path


def smplx_rest_joints(model_path: str | Path, betas: np.ndarray) -> np.ndarray:
    """(55, 3) rest joint positions (metres) of a body shape, from an SMPL-X model file."""
    path = Path(model_path)
    z = _load_npz(path, "SMPL-X model file")
    missing = [k for k in ("v_template", "shapedirs", "J_regressor") if k not in z]
    if missing:
        raise MotionError(path, f"not an SMPL-X model file: lacks {', '.join(missing)}")
    template, shapedirs, regressor = (np.asarray(z[k], np.float64) for k in ("v_template", "shapedirs", "J_regressor"))
    if regressor.shape[0] < N_JOINTS or shapedirs.shape[:2] != template.shape:
        raise MotionError(path, f"SMPL-X model shapes do not fit: J_regressor {regressor.shape}, "
                                f"v_template {template.shape}, shapedirs {shapedirs.shape}")
    n = min(betas.size, shapedirs.shape[2], 300)  # shape components come before the expression ones
    vertices = template + shapedirs[:, :, :n] @ np.asarray(betas[:n], np.float64)
    return (regressor[:N_JOINTS] @ vertices).astype(np.float64)
