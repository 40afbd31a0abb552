"""The FGD autoencoder's config and the joint positions it sees, computed from stored rotations (no torch).

`pipeline.encoders.fgd_autoencoder` holds the network and its training; `pipeline.encoders.fgd_kind` registers
the kind. See the former's docstring for GENEA's recipe and why positions sit on one reference skeleton.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.contract import FPS, UPPER_BODY_JOINT_COUNT
from pipeline.encoders.config import ModelConfig
from pipeline.motion.positions import UpperBodyChain, upper_body_chain, upper_body_positions

POSITION_DIM = 3 * (UPPER_BODY_JOINT_COUNT - 1)  # BEAT: 14 joints relative to Spine


@dataclass(frozen=True)
class FGDConfig(ModelConfig):
    """Window, optimiser and reference skeleton of the FGD autoencoder."""

    window: int = 2 * FPS  # frames per sample: 2 s (GENEA 2022's 60 frames at its 30 fps)
    stride: int = 0  # training windows every `stride` frames; 0: window // 2, as make_tensor
    reference_speaker: int = 2  # BEAT speaker whose bone lengths turn rotations into positions
    # Another dataset's joint map: its chain (the first training speaker's bone lengths) instead of BEAT's
    # reference speaker; empty for BEAT. Joints by name, parents in the chain, offsets (J x 3, cm) and the fixed
    # rotations between mapped joints (J x 3 x 3), flattened.
    chain_joints: tuple[str, ...] = ()
    chain_parents: tuple[int, ...] = ()
    chain_offsets: tuple[float, ...] = ()
    chain_pre_rotations: tuple[float, ...] = ()
    lr: float = 5e-4
    betas: tuple[float, float] = (0.5, 0.999)
    batch_size: int = 64
    epochs: int = 50  # train_AE.py (GENEA 2022); used when steps is 0
    steps: int = 0  # exactly this many batches when > 0 (the small profile, `train --steps`)
    seed: int = 0

    def __post_init__(self) -> None:
        if self.window < 12:
            raise ValueError(f"the FGD window needs at least 12 frames (the encoder shrinks it), got {self.window}")
        if min(self.batch_size, self.epochs) < 1 or self.stride < 0 or self.steps < 0 or self.lr <= 0:
            raise ValueError(f"invalid FGDConfig schedule: {self}")

    @property
    def window_stride(self) -> int:
        """The stride windows are cut with."""
        return self.stride or max(1, self.window // 2)

    @classmethod
    def paper(cls) -> FGDConfig:
        """GENEA's train_AE.py: batch 64, Adam 5e-4 (0.5, 0.999), 50 epochs; 2 s windows."""
        return cls()

    @classmethod
    def small(cls) -> FGDConfig:
        """1 s windows and 500 batches of 64: the demo corpus's train split in about 15 s on 2 CPU cores."""
        return cls(window=FPS, steps=500)


def reference_positions(rotmat: np.ndarray, speaker: int) -> np.ndarray:
    """(F, 42) float32: the 14 upper-body joints relative to Spine on the reference speaker's skeleton."""
    from pipeline.datasets.beat.skeleton import beat_skeleton

    sk = beat_skeleton(speaker)
    chain = upper_body_chain(sk.names, sk.parents, sk.offsets)
    return upper_body_positions(rotmat, chain).reshape(len(rotmat), -1).astype(np.float32)


def chain_fields(chain: UpperBodyChain) -> dict:
    """FGDConfig's chain_* fields of a chain (JSON-ready tuples)."""
    return {"chain_joints": tuple(chain.joints), "chain_parents": tuple(int(p) for p in chain.parents),
            "chain_offsets": tuple(float(v) for v in np.ravel(chain.offsets)),
            "chain_pre_rotations": tuple(float(v) for v in np.ravel(chain.pre_rotations))}


def config_positions(rotmat: np.ndarray, config: FGDConfig) -> np.ndarray:
    """(F, 3 (J-1)) float32 positions the autoencoder sees: on the config's chain, else BEAT's reference speaker."""
    if not config.chain_joints:
        return reference_positions(rotmat, config.reference_speaker)
    n = len(config.chain_joints)
    chain = UpperBodyChain(tuple(config.chain_joints), np.asarray(config.chain_parents, np.int64),
                           np.asarray(config.chain_offsets, np.float64).reshape(n, 3),
                           np.asarray(config.chain_pre_rotations, np.float64).reshape(n, 3, 3), np.eye(3))
    return upper_body_positions(rotmat, chain).reshape(len(rotmat), -1).astype(np.float32)


def position_dim(config: FGDConfig) -> int:
    """Values per frame of config_positions."""
    return 3 * (len(config.chain_joints) - 1) if config.chain_joints else POSITION_DIM
