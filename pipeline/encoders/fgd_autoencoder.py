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

This module is the network and its training (torch); the config and positions are in `fgd_config` and the
registry's kind in `fgd_kind`, so that listing encoders loads no torch.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from itertools import pairwise

import numpy as np
import torch
from torch import nn

from pipeline.encoders.fgd_config import (  # noqa: F401  (re-exported: the config and positions of this model)
    POSITION_DIM,
    FGDConfig,
    chain_fields,
    config_positions,
    position_dim,
    reference_positions,
)
from pipeline.encoders.model_state import model_state
from pipeline.encoders.normalizer import fit_normalizer
from pipeline.motion.windows import sequence_windows, window_starts

LATENT = 32  # PoseEncoderConv's feature width, fixed by GENEA
_SLOPE = 0.2  # ConvNormRelu's LeakyReLU
_LINEAR_SLOPE = 1.0  # GENEA's nn.LeakyReLU(True): the bool lands in negative_slope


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
