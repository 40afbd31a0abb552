"""The gesture VQ-VAE's settings: architecture, codebook, training, and how database codes are made."""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

from pipeline.contract import FRAMES_PER_CODE, FRAMES_PER_WINDOW, PAPER_CODES, POSE_DIM
from pipeline.encoders.config import ModelConfig
from pipeline.encoders.normalizer import STD_FLOOR
from pipeline.encoders.released import check_fields, milestones

ENCODE_SCOPES = ("window", "take")
SIGNATURE_SPACES = ("normalised", "features")


@dataclass(frozen=True)
class VQVAEConfig(ModelConfig):
    """Architecture, codebook and training hyper-parameters; defaults are the paper's."""

    # What a stored config without the field was made with: it must restore to the same behaviour.
    LEGACY_DEFAULTS: ClassVar[Mapping[str, Any]] = {"encode_scope": "take", "signature_space": "features"}
    # What `train --released` sets (`released_options`): QPGesture's codebook/configs/codebook.yml and train.py.
    RELEASED_FIELDS: ClassVar[tuple[str, ...]] = ("epochs", "lr_milestones", "lr_gamma", "mirror", "restart_reset",
                                                   "laplace_eps", "zero_output_init", "normalizer_scope")

    n_codes: int = 512
    code_dim: int = 512
    width: int = 512
    window: int = FRAMES_PER_WINDOW  # frames per training window (a multiple of 8)
    stride: int = 32  # frames between consecutive training windows
    lr: float = 3e-5
    betas: tuple[float, float] = (0.5, 0.999)
    batch_size: int = 256
    steps: int = 100_000
    commit_weight: float = 0.02
    vel_weight: float = 1.0
    acc_weight: float = 1.0
    decay: float = 0.99  # EMA decay of the codebook statistics
    dead_threshold: float = 1.0  # EMA usage (assignments per batch) below which a code is restarted
    laplace_eps: float = 1e-5
    std_floor: float = STD_FLOOR
    feature_dim: int = POSE_DIM
    seed: int = 0
    encode_scope: str = "window"  # database codes: each 240-frame window alone, or "take" (whole, with a halo)
    signature_space: str = "normalised"  # code signatures in model units, or "features" (de-normalised)
    # Released training (`train --released`, RELEASED_FIELDS); the defaults are gesturedb's choices.
    epochs: int = 0  # > 0: train this many passes over the windows instead of `steps`; milestones count epochs
    lr_milestones: tuple[int, ...] = ()  # steps (epochs when epochs > 0) after which lr is multiplied by lr_gamma
    lr_gamma: float = 0.1
    mirror: str = "off"  # "x", "y", "z": add every take's left/right mirror image; "auto": the skeleton's axis
    restart_reset: bool = True  # a restarted dead code's EMA count and sum restart too (released: they do not)
    zero_output_init: bool = True  # the decoder's output conv starts at zero (released: PyTorch's default init)
    normalizer_scope: str = "split"  # mean/std over the training split's frames, or "all" takes of the warehouse

    def __post_init__(self) -> None:
        # from_dict hands lists over; keep the frozen value hashable and plain
        object.__setattr__(self, "betas", tuple(float(b) for b in self.betas))
        object.__setattr__(self, "lr_milestones", milestones(self.lr_milestones))
        check_fields(self)
        if not 0.0 < self.lr_gamma <= 1.0 or self.laplace_eps < 0:
            raise ValueError(f"need 0 < lr_gamma <= 1 and laplace_eps >= 0, got {self.lr_gamma}, {self.laplace_eps}")
        if self.encode_scope not in ENCODE_SCOPES:
            raise ValueError(f"encode_scope must be one of {ENCODE_SCOPES}, got {self.encode_scope!r}")
        if self.signature_space not in SIGNATURE_SPACES:
            raise ValueError(f"signature_space must be one of {SIGNATURE_SPACES}, got {self.signature_space!r}")
        for name in ("n_codes", "code_dim", "width", "window", "stride", "batch_size", "feature_dim"):
            if getattr(self, name) < 1:
                raise ValueError(f"{name} must be positive, got {getattr(self, name)}")
        if self.window % FRAMES_PER_CODE:
            raise ValueError(f"window must be a multiple of {FRAMES_PER_CODE}, got {self.window}")
        if self.steps < 0:
            raise ValueError(f"steps must be >= 0, got {self.steps}")
        if not 0.0 < self.decay < 1.0:
            raise ValueError(f"decay must lie in (0, 1), got {self.decay}")
        if len(self.betas) != 2:
            raise ValueError(f"betas must hold two values, got {self.betas}")

    @classmethod
    def paper(cls) -> VQVAEConfig:
        """QPGesture/Bailando: 512 codes x 512 dims, width 512, 240-frame windows at stride 32, Adam 3e-5."""
        return cls(n_codes=PAPER_CODES, code_dim=512, width=512, window=FRAMES_PER_WINDOW, stride=32, lr=3e-5,
                   betas=(0.5, 0.999), batch_size=256, steps=100_000)

    @classmethod
    def small(cls) -> VQVAEConfig:
        """CPU profile: trains to usable reconstruction on ~30k frames in about a minute on 2 cores."""
        return cls(n_codes=256, code_dim=64, width=64, window=64, stride=16, lr=1e-3,
                   betas=(0.9, 0.999), batch_size=32, steps=1000)

    @classmethod
    def released_options(cls, profile: str = "paper", steps: int | None = None) -> dict[str, Any]:
        """The released training (codebook/configs/codebook.yml, codebook/train.py, models/bottleneck.py) as
        field values: 500 epochs, MultiStepLR x0.1 after epochs 100 and 200, mirror images of the training
        takes, a restarted code keeps its EMA count and sum, no Laplace smoothing, PyTorch's default init of
        the output conv, mean/std over every take. At the small profile (CPU) the schedule is scaled to its
        `steps` updates: milestones at 1/5 and 2/5 of them."""
        common = {"lr_gamma": 0.1, "mirror": "auto", "restart_reset": False, "laplace_eps": 0.0,
                  "zero_output_init": False, "normalizer_scope": "all"}
        if profile == "paper":
            return {**common, "epochs": 500, "lr_milestones": (100, 200)}
        n = steps or getattr(cls, profile)().steps
        return {**common, "epochs": 0, "lr_milestones": (max(1, n // 5), max(2, 2 * n // 5))}
