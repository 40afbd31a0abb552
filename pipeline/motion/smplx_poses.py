"""Stored poses back to an SMPL-X motion: what a BEAT2 export writes of a take (pipeline/formats/exports.py)."""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from pipeline.contract import FPS
from pipeline.formats.smplx import SMPLX_JOINTS, SmplxMotion
from pipeline.motion.joint_maps import JointMap
from pipeline.motion.kinematics import joint_columns
from pipeline.motion.resample import resample_motion
from pipeline.motion.rotations import euler_to_matrix
from pipeline.motion.upper_body import rotmat_to_motion

_CM_PER_M = 100.0


def smplx_motion_from_poses(poses: np.ndarray, joint_map: JointMap, names: list[str],
                            channels: list[tuple[str, ...]], reference_row: np.ndarray, convention: str = "physical",
                            fps: float = FPS) -> SmplxMotion:
    """Stored SMPL-X poses as a BEAT2 archive: the mapped joints from the matrices, the rest at the reference frame.

    `names`, `channels` and `reference_row` are the take's skeleton (BEAT2's archives ingest as a BVH-shaped motion
    on the SMPL-X tree, see pipeline/datasets/beat2.py: Euler degrees, root translation in cm). Every other joint
    and the root translation keep their reference values; `fps` below the contract's rate resamples the motion.
    """
    missing = [j for j in SMPLX_JOINTS if j not in names]
    if missing:
        raise ValueError(f"the skeleton is not SMPL-X's: it lacks {', '.join(missing[:5])}"
                         + (f" and {len(missing) - 5} more" if len(missing) > 5 else ""))
    motion = rotmat_to_motion(poses, names, channels, reference_row, convention, joint_map)
    if fps != FPS:
        motion = resample_motion(motion, channels, FPS, fps)
    cols = joint_columns(channels)
    n = motion.shape[0]
    rotvecs = np.zeros((n, len(SMPLX_JOINTS), 3))
    for k, joint in enumerate(SMPLX_JOINTS):  # a loop over the 55 joints, vectorised over frames
        jc = cols[names.index(joint)]
        if jc.rotation_order:
            mats = euler_to_matrix(motion[:, list(jc.rotation_columns)], jc.rotation_order)
            rotvecs[:, k] = Rotation.from_matrix(mats).as_rotvec()
    root = cols[names.index(SMPLX_JOINTS[0])]
    trans = np.zeros((n, 3))
    trans[:, list(root.position_axes)] = motion[:, list(root.position_columns)] / _CM_PER_M
    return SmplxMotion(rotvecs=rotvecs, trans=trans, betas=np.zeros(0), fps=float(fps))
