"""QPGesture's released training choices that the pose encoders share, each a field of their configs.

- `mirror`: every training take also enters mirrored (left/right swapped, `pipeline.motion.mirror`), as the
  released lmdb holds each take and its pymo `Mirror(axis='X')` image. "auto" resolves, before training, to
  the axis the training skeleton's arms lie across (converted for the `qpgesture` rotation convention), and
  the resolved axis is what the encoder's row stores.
- `normalizer_scope="all"`: mean/std over every committed take of the warehouse (all speakers, all splits,
  mirror images excluded), as the released `data_mean`/`data_std` of `codebook/configs/codebook.yml`; the
  default "split" fits them on the training split's frames.
- `epochs`: train whole passes over the training windows (the released code counts epochs); schedule lengths
  (the VQ-VAE's lr milestones, the PAE's restart period) then count epochs too.
"""
from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np

from pipeline.encoders.registry import TrainingSet

MIRRORS = ("off", "auto", "x", "y", "z")
NORMALIZER_SCOPES = ("split", "all")


def check_fields(config: Any) -> None:
    """ValueError for a mirror, normaliser scope or epoch count a config cannot have."""
    if config.mirror not in MIRRORS:
        raise ValueError(f"mirror must be one of {MIRRORS}, got {config.mirror!r}")
    if config.normalizer_scope not in NORMALIZER_SCOPES:
        raise ValueError(f"normalizer_scope must be one of {NORMALIZER_SCOPES}, got {config.normalizer_scope!r}")
    if config.epochs < 0:
        raise ValueError(f"epochs must be >= 0, got {config.epochs}")


def milestones(value: Any) -> tuple[int, ...]:
    """Milestones as a sorted tuple of positive ints, from a tuple, a list or "100,200" (the command line)."""
    if isinstance(value, str):
        value = [v for v in value.replace(" ", "").split(",") if v]
    out = tuple(sorted(int(v) for v in value))
    if any(v < 1 for v in out):
        raise ValueError(f"lr milestones must be positive, got {out}")
    return out


def steps_per_epoch(n_windows: int, batch_size: int) -> int:
    """Updates in one pass over n_windows at batch_size, the last partial batch dropped (as the released
    DataLoaders do, drop_last=True); at least 1."""
    return max(1, int(n_windows) // int(batch_size))


def training_length(config: Any, n_windows: int) -> tuple[int, int]:
    """(updates to train, updates per schedule unit): config.epochs passes when set, else config.steps
    updates with schedule lengths in updates."""
    if config.epochs > 0:
        per_epoch = steps_per_epoch(n_windows, config.batch_size)
        return config.epochs * per_epoch, per_epoch
    return config.steps, 1


def with_mirrors(takes: list[np.ndarray], mirror: str, joints: tuple[str, ...] | None) -> list[np.ndarray]:
    """The takes, followed by their mirror images when `mirror` names an axis ("off": the takes alone)."""
    if mirror == "off":
        return list(takes)
    if mirror == "auto":
        raise ValueError("mirror='auto' is resolved from the training skeleton before training: "
                         "give an axis (x, y or z) when calling the trainer directly")
    from pipeline.motion.joint_maps import BEAT
    from pipeline.motion.mirror import mirror_poses

    if joints is None:  # arrays without a skeleton: BEAT's 15 joints, when the width says so
        joints = BEAT.joints
    return list(takes) + [mirror_poses(t, tuple(joints), mirror) for t in takes]


def pose_training_inputs(data: TrainingSet, config: Any) -> tuple[Any, dict[str, Any]]:
    """The config with mirror="auto" resolved from the training set, and the trainer's extra arguments:
    the normaliser's takes (all of the warehouse's, for normalizer_scope="all") and the poses' joints."""
    extras: dict[str, Any] = {}
    skeleton = data.skeleton
    if skeleton is not None:
        extras["joints"] = tuple(skeleton.joint_map.joints)
    if config.mirror == "auto":
        if skeleton is None:
            raise ValueError("mirror='auto' needs the training takes' skeleton: set the axis (x, y or z)")
        from pipeline.motion.mirror import lateral_axis

        config = replace(config, mirror=lateral_axis(skeleton, data.rotation_convention or "physical"))
    if config.normalizer_scope == "all":
        if data.all_clips is None:
            raise ValueError("normalizer_scope='all' needs every take of the warehouse; this training set has "
                             "only its split")
        extras["normalizer_takes"] = data.all_clips()
    return config, extras


def normalizer_metrics(extras: dict[str, Any]) -> dict[str, int]:
    """What the encoders row records of an all-takes normaliser: how many takes and frames it saw."""
    takes = extras.get("normalizer_takes")
    if takes is None:
        return {}
    return {"normalizer_takes": len(takes), "normalizer_frames": int(sum(len(t) for t in takes))}
