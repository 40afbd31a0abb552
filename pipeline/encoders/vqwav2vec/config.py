"""vq-wav2vec's settings: the code-producing model (what a checkpoint's args describe) and its training."""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

from pipeline.contract import AUDIO_GROUPS, UNITS_PER_GROUP
from pipeline.encoders.config import ModelConfig

DEFAULT_CONV_LAYERS: tuple[tuple[int, int, int], ...] = (
    (512, 10, 5), (512, 8, 4), (512, 4, 2), (512, 4, 2), (512, 4, 2), (512, 1, 1), (512, 1, 1), (512, 1, 1))


def _receptive_field(layers: tuple[tuple[int, int, int], ...]) -> tuple[int, int]:
    """(receptive field, stride) in samples of a stack of (dim, kernel, stride) convolutions."""
    field, jump = 1, 1
    for _, kernel, stride in layers:
        field += (kernel - 1) * jump
        jump *= stride
    return field, jump


@dataclass(frozen=True)
class VqWav2VecConfig(ModelConfig):
    """What the code-producing part of a vq-wav2vec model looks like; defaults = the official vq-wav2vec.pt."""

    conv_layers: tuple[tuple[int, int, int], ...] = DEFAULT_CONV_LAYERS
    activation: str = "gelu"
    log_compression: bool = False
    skip_connections: bool = False
    residual_scale: float = 0.5
    affine_group_norm: bool = True
    vq_type: str = "gumbel"
    vq_vars: int = UNITS_PER_GROUP
    vq_groups: int = AUDIO_GROUPS
    vq_dim: int = 0  # 0 means the feature width, as in fairseq
    vq_depth: int = 2
    combine_groups: bool = True
    normalize: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "conv_layers", tuple(tuple(int(v) for v in layer) for layer in self.conv_layers))
        if not self.conv_layers or any(len(layer) != 3 or min(layer) < 1 for layer in self.conv_layers):
            raise ValueError(f"conv_layers must be non-empty (dim, kernel, stride) triples, got {self.conv_layers}")
        if self.activation not in ("relu", "gelu"):
            raise ValueError(f"activation must be 'relu' or 'gelu', got {self.activation!r}")
        if self.vq_type not in ("gumbel", "kmeans"):
            raise ValueError(f"vq_type must be 'gumbel' or 'kmeans', got {self.vq_type!r}")
        if self.quantized_dim % self.vq_groups:
            raise ValueError(f"vq_dim {self.quantized_dim} is not divisible by vq_groups {self.vq_groups}")
        if self.vq_type == "kmeans" and self.quantized_dim != self.embed_dim:
            # fairseq views the projected features as (groups, vq_dim/groups), so they must be equal
            raise ValueError(f"k-means vq needs vq_dim == feature width {self.embed_dim}, got {self.quantized_dim}")
        if self.vq_depth < 1 or self.vq_vars < 1 or self.vq_groups < 1:
            raise ValueError("vq_depth, vq_vars and vq_groups must be >= 1")

    @property
    def embed_dim(self) -> int:
        """Channels of the feature extractor output."""
        return self.conv_layers[-1][0]

    @property
    def quantized_dim(self) -> int:
        """Width of the quantised vectors (vq_dim, or the feature width when vq_dim is 0)."""
        return self.vq_dim if self.vq_dim > 0 else self.embed_dim

    @property
    def receptive_field(self) -> int:
        """Samples one output step sees (465 for the default stack)."""
        return _receptive_field(self.conv_layers)[0]

    @property
    def stride(self) -> int:
        """Samples between output steps (160 for the default stack)."""
        return _receptive_field(self.conv_layers)[1]


@dataclass(frozen=True)
class VqWav2VecTrainConfig(ModelConfig):
    """Model sizes and training settings of a Gumbel vq-wav2vec; defaults are the published (`paper`) ones."""

    channels: int = 512  # width of all 8 feature-extractor layers (kernels and strides are fixed)
    activation: str = "gelu"
    log_compression: bool = False  # the official vq-wav2vec.pt was trained without it
    vq_depth: int = 2
    proj_init_std: float = 1.0  # N(0, std) of a one-layer (vq_depth 1) logit projection; fairseq's is 1
    codebook_init: str = "uniform"  # fairseq's U[0, 1); "normal": N(0, 1), distinct directions from the start
    combine_groups: bool = True
    aggregator_layers: tuple[tuple[int, int, int], ...] = tuple((512, k, 1) for k in range(2, 14))
    residual_scale: float = 0.5
    prediction_steps: int = 8  # K (the paper; fairseq's README command uses 12)
    offset: int = 0  # 0: ceil(receptive field / stride), fairseq's offset "auto"
    n_negatives: int = 10
    loss: str = "bce"  # "bce" (wav2vec criterion, as published) or "infonce"
    diversity_weight: float = 0.0
    confidence_weight: float = 0.0  # weight of the mean per-frame softmax perplexity / (G*V): sharp codes per frame
    crop_samples: int = 150_000
    batch_size: int = 10
    steps: int = 400_000
    lr: float = 5e-3
    warmup_steps: int = 500
    warmup_init_lr: float = 1e-7
    min_lr: float = 1e-6
    temp_start: float = 2.0
    temp_end: float = 0.5
    temp_anneal_fraction: float = 0.7
    temp_decay: float = 0.0  # > 0: tau = max(temp_start * temp_decay ** update, temp_end), fairseq's (0.999995)
    clip_norm: float = 0.0  # 0: no clipping
    seed: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "aggregator_layers",
                           tuple(tuple(int(v) for v in layer) for layer in self.aggregator_layers))
        if self.channels < 1 or self.vq_depth < 1:
            raise ValueError(f"channels and vq_depth must be >= 1, got {self.channels}, {self.vq_depth}")
        if self.channels % AUDIO_GROUPS:
            raise ValueError(f"channels {self.channels} must split into {AUDIO_GROUPS} groups")
        if not self.aggregator_layers or any(len(layer) != 3 or min(layer) < 1 or layer[2] != 1
                                             for layer in self.aggregator_layers):
            raise ValueError(f"aggregator_layers must be (dim, kernel, 1) triples, got {self.aggregator_layers}")
        if self.codebook_init not in ("uniform", "normal"):
            raise ValueError(f"codebook_init must be 'uniform' or 'normal', got {self.codebook_init!r}")
        if self.loss not in ("bce", "infonce"):
            raise ValueError(f"loss must be 'bce' or 'infonce', got {self.loss!r}")
        if min(self.prediction_steps, self.n_negatives, self.batch_size, self.steps) < 1:
            raise ValueError("prediction_steps, n_negatives, batch_size and steps must be >= 1")
        if min(self.offset, self.warmup_steps, self.diversity_weight, self.confidence_weight, self.clip_norm) < 0:
            raise ValueError("offset, warmup_steps, diversity_weight, confidence_weight and clip_norm must be >= 0")
        if self.proj_init_std <= 0 or self.lr <= 0:
            raise ValueError(f"proj_init_std and lr must be > 0, got {self.proj_init_std}, {self.lr}")
        if not 0 < self.temp_end <= self.temp_start or not 0 < self.temp_anneal_fraction <= 1:
            raise ValueError("need 0 < temp_end <= temp_start and 0 < temp_anneal_fraction <= 1")
        if not 0 <= self.temp_decay < 1:
            raise ValueError(f"temp_decay must lie in [0, 1), got {self.temp_decay}")
        min_steps = self.model_config().receptive_field + self.stride * (self.step_offset + self.prediction_steps)
        if self.crop_samples < min_steps:
            raise ValueError(f"crop_samples {self.crop_samples} leaves no step to predict: need >= {min_steps}")

    @classmethod
    def paper(cls) -> VqWav2VecTrainConfig:
        """The published sizes: 512 channels, 12-layer aggregator, K = 8, 10 negatives, batch 10 x 150k samples."""
        return cls()

    @classmethod
    def small(cls) -> VqWav2VecTrainConfig:
        """CPU size for tests and the demo (~1 min on 2 cores): the same conv stack (stride 160, field 465).

        32 channels, a 4-layer aggregator, 700 updates of 8 one-second crops. At this budget the published
        recipe does not get going (measured on the demo corpus and BEAT: accuracy stays at chance, or the
        units collapse to a handful), so the small profile trains differently, each choice a knob of the
        config: a one-layer logit projection initialised N(0, 4) and a N(0, 1) codebook, so that codes
        depend on the input from the first update instead of on the Gumbel noise; log compression of the
        features (fairseq's wav2vec default), which steadies them from step to step; InfoNCE, which has no
        base-rate solution; and the diversity and confidence penalties, which keep the units spread over
        the codebook yet sharp per frame.
        """
        return cls(channels=32, log_compression=True, vq_depth=1, proj_init_std=4.0, codebook_init="normal",
                   aggregator_layers=tuple((32, k, 1) for k in range(2, 6)), loss="infonce",
                   diversity_weight=0.2, confidence_weight=0.2, crop_samples=16_000, batch_size=8, steps=700,
                   lr=5e-3, warmup_steps=50, min_lr=1e-5)

    @classmethod
    def released_options(cls, profile: str = "paper", steps: int | None = None) -> dict[str, Any]:
        """fairseq's README command for the Gumbel vq-wav2vec (what trained the vq-wav2vec.pt QPGesture loads):
        K = 12, 1000 warm-up updates from 1e-7 to a peak of 1e-5, cosine down to 1e-6, tau x0.999995 per
        update (the paper profile's GELU is fairseq's `--activation gelu` already). The small profile trains
        its own recipe (the published one does not learn at CPU sizes): nothing to set there."""
        if profile != "paper":
            return {}
        return {"prediction_steps": 12, "warmup_steps": 1000, "warmup_init_lr": 1e-7, "lr": 1e-5, "min_lr": 1e-6,
                "temp_decay": 0.999995}

    def model_config(self) -> VqWav2VecConfig:
        """The code-producing part as the inference module (and an official checkpoint's args) describe it."""
        return VqWav2VecConfig(
            conv_layers=tuple((self.channels, k, s) for _, k, s in DEFAULT_CONV_LAYERS),
            activation=self.activation, log_compression=self.log_compression, skip_connections=False,
            residual_scale=self.residual_scale, affine_group_norm=True, vq_type="gumbel",
            vq_vars=UNITS_PER_GROUP, vq_groups=AUDIO_GROUPS, vq_dim=0, vq_depth=self.vq_depth,
            combine_groups=self.combine_groups, normalize=False)

    @property
    def stride(self) -> int:
        """Samples between feature steps (160)."""
        return self.model_config().stride

    @property
    def step_offset(self) -> int:
        """Steps between the context and its first target: fairseq's offset, ceil(465 / 160) = 3 when 'auto'."""
        cfg = self.model_config()
        return self.offset or math.ceil(cfg.receptive_field / cfg.stride)
