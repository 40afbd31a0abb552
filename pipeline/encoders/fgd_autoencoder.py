"""The FGD feature extractor: GENEA's motion autoencoder (EmbeddingNet), trained on the warehouse's poses.

GENEA's numerical evaluations (genea_numerical_evaluations/FGD, after Yoon et al. 2020) train an
autoencoder on windows of 3D joint positions and measure the Fréchet distance of its 32-d encoder features.
Architecture, as embedding_net.py defines it:
- encoder (PoseEncoderConv): Conv1d(d, 32, 3) BN LeakyReLU(0.2), Conv1d(32, 64, 3) BN LeakyReLU(0.2),
  Conv1d(64, 64, 4, stride 2) BN LeakyReLU(0.2), Conv1d(64, 32, 3); flattened; Linear(., 256) BN LeakyReLU,
  Linear(256, 128) BN LeakyReLU, Linear(128, 32). The script's `nn.LeakyReLU(True)` passes True as the
  negative slope, i.e. 1.0: those two activations are the identity, and so they are here.
- decoder (PoseDecoderConv): Linear(32, 64) BN LeakyReLU(1.0), Linear(64, 4 n); viewed as (4, n);
  ConvTranspose1d(4, 32, 3) BN LeakyReLU(0.2), ConvTranspose1d(32, 32, 3) BN LeakyReLU(0.2), Conv1d(32, 32, 3),
  Conv1d(32, d, 3). The scripts list the flattened width for n = 30, 60, 90 only; here it is computed for any n.
- training (train_AE.py): windows of n frames every n // 2 frames, normalised by the training data's
  per-dimension mean and std (calculate_mean_std.py); loss per window = mean |x' - x| + mean |dx' - dx| over
  frames and dimensions (dx: frame differences), summed over the batch; Adam(lr 5e-4, betas (0.5, 0.999)),
  batch 64, shuffled, last partial batch dropped, 50 epochs.

What it sees: GENEA feeds joint positions. The warehouse stores rotations; the positions here are those of
the 14 upper-body joints above Spine, relative to Spine, computed from the stored rotations on one reference
skeleton (BEAT speaker 2's bone lengths, `reference_speaker`), so the features measure motion, not the
speaker's proportions, and training and evaluation see the same function of the rotations. Another dataset's
joint map uses its first training speaker's chain instead, stored in the config (`chain_*`). The kind writes
no per-take table: `evaluate` embeds generated and real windows with `TrainedFGD.embed`.
"""
from __future__ import annotations

from dataclasses import dataclass, field, replace
from itertools import pairwise

import numpy as np
import torch
from torch import nn

from pipeline.contract import FPS, UPPER_BODY_JOINT_COUNT
from pipeline.encoders.config import ModelConfig
from pipeline.encoders.model_state import model_state
from pipeline.encoders.normalizer import fit_normalizer
from pipeline.encoders.registry import (
    EncoderInput,
    EncoderKind,
    Fitted,
    TrainingSet,
    TrainRequest,
    fit_trained_model,
    register,
)
from pipeline.motion.joint_maps import BEAT
from pipeline.motion.positions import UpperBodyChain, upper_body_chain, upper_body_positions
from pipeline.motion.windows import sequence_windows, window_starts

LATENT = 32  # PoseEncoderConv's feature width, fixed by GENEA
POSITION_DIM = 3 * (UPPER_BODY_JOINT_COUNT - 1)  # BEAT: 14 joints relative to Spine
_SLOPE = 0.2  # ConvNormRelu's LeakyReLU
_LINEAR_SLOPE = 1.0  # GENEA's nn.LeakyReLU(True): the bool lands in negative_slope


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


def encoder_length(window: int) -> int:
    """Frames left after PoseEncoderConv's convolutions: 3, 3, then 4 with stride 2, then 3, no padding."""
    return (window - 8) // 2 - 1


def _conv_block(c_in: int, c_out: int, downsample: bool = False) -> nn.Sequential:
    kernel, stride = (4, 2) if downsample else (3, 1)
    return nn.Sequential(nn.Conv1d(c_in, c_out, kernel, stride), nn.BatchNorm1d(c_out), nn.LeakyReLU(_SLOPE))


class EmbeddingNet(nn.Module):
    """GENEA's EmbeddingNet: a convolutional pose encoder to 32 features and its decoder."""

    def __init__(self, pose_dim: int, window: int) -> None:
        super().__init__()
        self.window = window
        self.encoder_conv = nn.Sequential(_conv_block(pose_dim, 32), _conv_block(32, 64),
                                          _conv_block(64, 64, downsample=True), nn.Conv1d(64, 32, 3))
        self.encoder_out = nn.Sequential(
            nn.Linear(32 * encoder_length(window), 256), nn.BatchNorm1d(256), nn.LeakyReLU(_LINEAR_SLOPE),
            nn.Linear(256, 128), nn.BatchNorm1d(128), nn.LeakyReLU(_LINEAR_SLOPE), nn.Linear(128, LATENT))
        self.decoder_pre = nn.Sequential(nn.Linear(LATENT, 64), nn.BatchNorm1d(64), nn.LeakyReLU(_LINEAR_SLOPE),
                                         nn.Linear(64, 4 * window))
        self.decoder_conv = nn.Sequential(
            nn.ConvTranspose1d(4, 32, 3), nn.BatchNorm1d(32), nn.LeakyReLU(_SLOPE),
            nn.ConvTranspose1d(32, 32, 3), nn.BatchNorm1d(32), nn.LeakyReLU(_SLOPE),
            nn.Conv1d(32, 32, 3), nn.Conv1d(32, pose_dim, 3))

    def encode(self, poses: torch.Tensor) -> torch.Tensor:
        """(B, 32) features of (B, window, pose_dim) normalised windows."""
        return self.encoder_out(self.encoder_conv(poses.transpose(1, 2)).flatten(1))

    def decode(self, features: torch.Tensor) -> torch.Tensor:
        """(B, window, pose_dim) windows from (B, 32) features."""
        out = self.decoder_pre(features).view(features.shape[0], 4, self.window)
        return self.decoder_conv(out).transpose(1, 2)

    def forward(self, poses: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """(features, reconstruction) of a batch of windows."""
        feat = self.encode(poses)
        return feat, self.decode(feat)


def reconstruction_loss(recon: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
    """train_AE.py's loss: per window mean |x' - x| + mean |dx' - dx|, summed over the batch."""
    loss = (recon - target).abs().mean(dim=(1, 2))
    loss = loss + (recon.diff(dim=1) - target.diff(dim=1)).abs().mean(dim=(1, 2))
    return loss.sum()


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


@dataclass
class TrainedFGD:
    """A trained autoencoder (eval mode) with the normaliser of its training positions."""

    model: EmbeddingNet
    mean: np.ndarray  # (42,) float32
    std: np.ndarray
    config: FGDConfig
    history: list[float] = field(default_factory=list)
    metrics: dict[str, float] = field(default_factory=dict)

    def windows(self, rotmat_sequences: list[np.ndarray], stride: int | None = None) -> np.ndarray:
        """(W, window, 42) normalised position windows of every sequence, `stride` apart (default: the config's)."""
        cfg = self.config
        stride = stride or cfg.window_stride
        parts = [sequence_windows((config_positions(r, cfg) - self.mean) / self.std,
                                  cfg.window, stride) for r in rotmat_sequences]
        return np.concatenate(parts) if parts else np.zeros((0, cfg.window, position_dim(cfg)), np.float32)

    @torch.no_grad()
    def embed(self, rotmat_sequences: list[np.ndarray], stride: int | None = None) -> tuple[np.ndarray, np.ndarray]:
        """(features (W, 32), raw windows (W, window * 42)) of the sequences' windows: FGD's two spaces."""
        win = self.windows(rotmat_sequences, stride)
        if len(win) == 0:
            return np.zeros((0, LATENT)), win.reshape(0, -1)
        self.model.eval()
        feats = self.model.encode(torch.as_tensor(win, dtype=torch.float32)).numpy()
        return feats.astype(np.float64), win.reshape(len(win), -1).astype(np.float64)

    def embed_groups(self, groups: list[list[np.ndarray]], stride: int | None = None
                     ) -> list[tuple[np.ndarray, np.ndarray]]:
        """embed() of several groups of sequences (the truth and every method) in one forward pass."""
        stride = stride or self.config.window_stride
        counts = [sum(len(window_starts(len(r), self.config.window, stride)) for r in g) for g in groups]
        feats, raw = self.embed([r for g in groups for r in g], stride)
        bounds = np.cumsum([0, *counts])
        return [(feats[a:b], raw[a:b]) for a, b in pairwise(bounds)]


def train_fgd(clips: list[np.ndarray], config: FGDConfig | None = None) -> TrainedFGD:
    """Train the autoencoder on (F, 135) rotation clips; deterministic for a given config.seed."""
    config = config or FGDConfig.small()
    positions = [config_positions(c, config) for c in clips if len(c)]
    mean, std = fit_normalizer(positions)
    data = np.concatenate([sequence_windows((p - mean) / std, config.window, config.window_stride)
                           for p in positions])
    if len(data) < 2:
        raise ValueError(f"the FGD autoencoder needs at least 2 windows of {config.window} frames; the training "
                         f"split has {len(data)}")
    x = torch.as_tensor(data, dtype=torch.float32)
    batch = min(config.batch_size, len(x))  # a tiny split still gets whole batches
    per_epoch = len(x) // batch
    total = config.steps or config.epochs * per_epoch
    gen = torch.Generator().manual_seed(config.seed)
    with torch.random.fork_rng(devices=[]):  # the init does not touch (or depend on) the caller's RNG
        torch.manual_seed(config.seed)
        model = EmbeddingNet(position_dim(config), config.window)
    opt = torch.optim.Adam(model.parameters(), lr=config.lr, betas=tuple(config.betas))
    model.train()
    history: list[float] = []
    order = torch.randperm(len(x), generator=gen)
    for step in range(total):  # one batch per step; a new shuffle each epoch
        k = step % per_epoch
        if k == 0 and step:
            order = torch.randperm(len(x), generator=gen)
        target = x[order[k * batch:(k + 1) * batch]]
        _, recon = model(target)
        loss = reconstruction_loss(recon, target)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        history.append(float(loss.detach()) / len(target))
    model.eval()
    with torch.no_grad():
        _, recon = model(x)
        final = float(reconstruction_loss(recon, x)) / len(x)
    return TrainedFGD(model, mean, std, config, history,
                      {"final_loss": final, "windows": float(len(x)), "steps": float(total)})


def state_for_checkpoint(trained: TrainedFGD) -> dict:
    """Plain dict (tensors, floats, str-keyed dicts) that torch.load(weights_only=True) can read back."""
    return model_state(trained)


def trained_from_checkpoint(state: dict) -> TrainedFGD:
    """Rebuild a TrainedFGD (eval mode) from state_for_checkpoint's dict."""
    config = FGDConfig.from_dict(state["config"])
    model = EmbeddingNet(position_dim(config), config.window)
    model.load_state_dict(state["state_dict"])
    model.eval()
    return TrainedFGD(model, state["mean"].numpy().astype(np.float32), state["std"].numpy().astype(np.float32),
                      config, list(state.get("history", [])), dict(state.get("metrics", {})))


def _fit(data: TrainingSet, request: TrainRequest) -> Fitted:
    width = int(np.asarray(data.clips[0]).shape[-1]) if data.clips else BEAT.pose_dim
    if width != BEAT.pose_dim:  # another dataset's joint map: positions on its first speaker's bone lengths
        sk = data.skeleton
        if sk is None or sk.joint_map.pose_dim != width or not np.abs(sk.offsets).any():
            raise ValueError(f"the FGD autoencoder needs bone lengths for these {width}-value poses, and the "
                             f"training speakers' skeleton has none (BEAT2: ingest with --smplx-model)")
        chain = upper_body_chain(sk.names, sk.parents, sk.offsets, joint_map=sk.joint_map)
        request = replace(request, options={**request.options, **chain_fields(chain)})
    return fit_trained_model(FGDConfig, train_fgd, state_for_checkpoint, data, request)


def _encode(trained: TrainedFGD, item: EncoderInput, config: dict) -> dict:
    return {}  # no per-take table: evaluate embeds the windows it scores


FGD_AUTOENCODER = register(EncoderKind(
    name="fgd_autoencoder", group="fgd", id_prefix="fgd", config_type=FGDConfig, reads="poses", trains_on="poses",
    tables=(), fit=_fit, load=lambda stored: trained_from_checkpoint(stored.state), encode=_encode))
