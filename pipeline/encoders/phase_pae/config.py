"""The phase PAE's settings: window, channels, optimisation, and the released training's fields."""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from pipeline.contract import FPS, FRAMES_PER_WINDOW, PHASE_CHANNELS, POSE_DIM
from pipeline.encoders.config import ModelConfig
from pipeline.encoders.released import check_fields

TIME_AXES = ("centred", "released")


@dataclass(frozen=True)
class PAEConfig(ModelConfig):
    """Architecture and optimisation settings of the periodic autoencoder."""

    # The name checkpoints written before the contract module used.
    RENAMED_KEYS: ClassVar[Mapping[str, str]] = {"n_features": "feature_dim"}
    # What a stored config without the field was trained with: it must restore to the same layers.
    LEGACY_DEFAULTS: ClassVar[Mapping[str, Any]] = {"latent_batchnorm": False}
    # What `train --released` sets (`released_options`): QPGesture's codebook/PAE.py and codebook.yml.
    RELEASED_FIELDS: ClassVar[tuple[str, ...]] = ("time_axis", "loss_scale", "epochs", "restart_period",
                                                   "restart_mult", "mirror", "normalizer_scope")

    window: int = FRAMES_PER_WINDOW
    n_channels: int = PHASE_CHANNELS
    hidden: int = 15
    fps: int = FPS
    feature_dim: int = POSE_DIM
    lr: float = 1e-4
    weight_decay: float = 1e-4
    batch_size: int = 32
    steps: int = 150_000
    restart_period: int = 10_000
    restart_mult: int = 2
    seed: int = 0
    # True: BatchNorm + tanh on the latent and BatchNorm before atan2, as released; False: gesturedb's
    # earlier layers (raw second-conv latent, atan2 of the Linear output).
    latent_batchnorm: bool = True
    # Released training (`train --released`, RELEASED_FIELDS); the defaults are gesturedb's choices.
    time_axis: str = "centred"  # the sinusoids' t: (k - (T-1)/2) / fps, or "released": linspace(-T/2fps, T/2fps, T)
    loss_scale: float = 1.0  # the training loss is loss_scale x MSE (released: 300)
    epochs: int = 0  # > 0: train this many passes over the windows instead of `steps`; restart_period counts epochs
    mirror: str = "off"  # "x", "y", "z": add every take's left/right mirror image; "auto": the skeleton's axis
    normalizer_scope: str = "split"  # mean/std over the training split's frames, or "all" takes of the warehouse

    def __post_init__(self) -> None:
        if self.window < 4 or min(self.n_channels, self.hidden, self.feature_dim, self.fps) < 1:
            raise ValueError(f"invalid PAEConfig sizes: {self}")
        if min(self.batch_size, self.restart_period, self.restart_mult) < 1 or self.steps < 0:
            raise ValueError(f"invalid PAEConfig schedule: {self}")
        check_fields(self)
        if self.time_axis not in TIME_AXES:
            raise ValueError(f"time_axis must be one of {TIME_AXES}, got {self.time_axis!r}")
        if self.loss_scale <= 0:
            raise ValueError(f"loss_scale must be > 0, got {self.loss_scale}")
        if self.latent_batchnorm and self.batch_size < 2:
            # the BatchNorm before atan2 sees one value per window: a batch of one has no variance
            raise ValueError(f"latent_batchnorm needs batch_size >= 2, got {self.batch_size}")

    @classmethod
    def paper(cls) -> PAEConfig:
        """The released settings: AdamW 1e-4 / 1e-4, batch 256, warm restarts 10 -> 20 -> 40 -> ...

        QPGesture trains its PAE with the codebook config's batch size (256, codebook/configs/codebook.yml).
        DeepPhase counts restarts in epochs (10, doubling); here they are in steps, with 10k steps
        a rough epoch-scale stand-in for a BEAT-sized training set.
        """
        return cls(batch_size=256)

    @classmethod
    def small(cls) -> PAEConfig:
        """Same architecture, larger lr and a few hundred steps: CPU tests and the demo (<= 60 s on 2 cores)."""
        return cls(lr=1e-3, batch_size=32, steps=400, restart_period=400, restart_mult=1)

    @classmethod
    def released_options(cls, profile: str = "paper", steps: int | None = None) -> dict[str, Any]:
        """The released training (codebook/PAE.py) as field values: t = linspace(-2, 2, 240), loss 300 x MSE,
        warm restarts after 10, 20 and 40 epochs and the epoch-70 checkpoint (the end of the third cycle),
        mirror images of the training takes, mean/std over every take. At the small profile (CPU) the cycles
        are scaled to its `steps` updates: 1/7, 2/7 and 4/7 of them."""
        common = {"time_axis": "released", "loss_scale": 300.0, "restart_mult": 2, "mirror": "auto",
                  "normalizer_scope": "all"}
        if profile == "paper":
            return {**common, "epochs": 70, "restart_period": 10}
        n = steps or getattr(cls, profile)().steps
        return {**common, "epochs": 0, "restart_period": max(1, n // 7)}
