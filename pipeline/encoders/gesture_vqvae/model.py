"""The gesture VQ-VAE network (QPGesture / Bailando): Conv1d encoder, EMA codebook, mirrored decoder, and
the trained model with its normaliser as a checkpoint stores it.

Pure stage: arrays in, arrays out. To persist a model, save `state_for_checkpoint(trained)` with
torch.save and restore it with `trained_from_checkpoint(torch.load(path, weights_only=True))`.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from pipeline.contract import POSE_DIM
from pipeline.encoders.gesture_vqvae.config import VQVAEConfig

DILATIONS = (1, 3, 9)
_FORMAT = "gesturedb.gesture_vqvae/1"


def check_takes(takes: list[np.ndarray], feature_dim: int = POSE_DIM) -> list[np.ndarray]:
    """The takes as float32 (F, feature_dim) arrays; ValueError for another shape or non-finite values."""
    out = []
    for i, t in enumerate(takes):
        a = np.asarray(t, dtype=np.float32)
        if a.ndim != 2 or a.shape[1] != feature_dim:
            raise ValueError(f"take {i} must have shape (F, {feature_dim}), got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"take {i} holds non-finite values")
        out.append(a)
    return out


class _ResBlock(nn.Module):
    """ReLU, dilated Conv1d k=3, ReLU, Conv1d k=1, added to the input (length-preserving)."""

    def __init__(self, width: int, dilation: int) -> None:
        super().__init__()
        self.dilated = nn.Conv1d(width, width, 3, padding=dilation, dilation=dilation)
        self.mix = nn.Conv1d(width, width, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """x (B, C, T) -> (B, C, T)."""
        return x + self.mix(F.relu(self.dilated(F.relu(x))))


def _res_stack(width: int, dilations: tuple[int, ...]) -> nn.Sequential:
    return nn.Sequential(*(_ResBlock(width, d) for d in dilations))


def _encoder(feature_dim: int, width: int, code_dim: int) -> nn.Sequential:
    layers: list[nn.Module] = []
    for stage in range(3):
        layers += [nn.Conv1d(feature_dim if stage == 0 else width, width, 4, stride=2, padding=1),
                   _res_stack(width, DILATIONS)]
    layers.append(nn.Conv1d(width, code_dim, 3, padding=1))
    return nn.Sequential(*layers)


def _decoder(code_dim: int, width: int, feature_dim: int, zero_output: bool = True) -> nn.Sequential:
    # mirror of the encoder: widest dilation first, so the stack undoes the encoder's last one first
    layers: list[nn.Module] = [nn.Conv1d(code_dim, width, 3, padding=1)]
    for _ in range(3):
        layers += [_res_stack(width, DILATIONS[::-1]),
                   nn.ConvTranspose1d(width, width, 4, stride=2, padding=1)]
    out = nn.Conv1d(width, feature_dim, 3, padding=1)
    # Start at the mean pose (0 in normalised units). A randomly initialised output is jagged, and the
    # L1 velocity/acceleration terms then spend the first ~100 steps flattening it instead of fitting.
    if zero_output:
        nn.init.zeros_(out.weight)
        nn.init.zeros_(out.bias)
    layers.append(out)
    return nn.Sequential(*layers)


class EMACodebook(nn.Module):
    """Vector quantiser whose codebook follows EMA cluster means, with restart of dead codes.

    All state lives in buffers, so state_dict carries it. Updates happen only in training mode.
    """

    def __init__(self, n_codes: int, code_dim: int, decay: float = 0.99, dead_threshold: float = 1.0,
                 laplace_eps: float = 1e-5, restart_reset: bool = True) -> None:
        super().__init__()
        self.n_codes, self.code_dim = n_codes, code_dim
        self.decay, self.dead_threshold, self.laplace_eps = decay, dead_threshold, laplace_eps
        self.restart_reset = restart_reset
        # random until the first training batch replaces it, so an untrained model still encodes
        self.register_buffer("embedding", torch.randn(n_codes, code_dim))
        self.register_buffer("ema_count", torch.zeros(n_codes))
        self.register_buffer("ema_sum", torch.zeros(n_codes, code_dim))
        self.register_buffer("initialised", torch.tensor(False))
        self.last_restarts = 0

    def nearest(self, z: torch.Tensor) -> torch.Tensor:
        """z (M, D) -> (M,) long: index of the closest code in squared Euclidean distance."""
        e = self.embedding
        # ||z||^2 is constant per row, so it cannot change the argmin
        dist = (e * e).sum(1) - 2.0 * (z @ e.t())
        return dist.argmin(1)

    @torch.no_grad()
    def init_from(self, z: torch.Tensor) -> None:
        """Set the codebook to random rows of z (without replacement when z has enough rows)."""
        m = z.shape[0]
        pick = (torch.randperm(m, device=z.device)[: self.n_codes] if m >= self.n_codes
                else torch.randint(m, (self.n_codes,), device=z.device))
        self.embedding.copy_(z[pick])
        # one assignment per batch, as Jukebox: with the default threshold a code that wins nothing in
        # the next batch is restarted at once, which spreads the codes over the data early on
        self.ema_count.fill_(1.0)
        self.ema_sum.copy_(self.embedding * self.ema_count[:, None])
        self.initialised.fill_(True)

    @torch.no_grad()
    def update(self, z: torch.Tensor, idx: torch.Tensor) -> int:
        """EMA step toward the batch's cluster means, then restart dead codes; returns how many restarted."""
        counts = torch.bincount(idx, minlength=self.n_codes).to(z.dtype)
        sums = torch.zeros_like(self.ema_sum).index_add_(0, idx, z)
        self.ema_count.mul_(self.decay).add_(counts, alpha=1.0 - self.decay)
        self.ema_sum.mul_(self.decay).add_(sums, alpha=1.0 - self.decay)
        # Laplace smoothing keeps rarely used codes from dividing by ~0 (laplace_eps=0, as released: plain
        # sum / count; a code whose count underflows to 0 is dead and replaced below)
        total = self.ema_count.sum()
        smoothed = (self.ema_count + self.laplace_eps) / (total + self.n_codes * self.laplace_eps) * total
        self.embedding.copy_(self.ema_sum / smoothed[:, None].clamp_min(torch.finfo(smoothed.dtype).tiny))

        dead = self.ema_count < self.dead_threshold
        # one draw for every code keeps the RNG stream independent of how many died
        fresh = z[torch.randint(z.shape[0], (self.n_codes,), device=z.device)]
        self.embedding.copy_(torch.where(dead[:, None], fresh, self.embedding))
        if self.restart_reset:
            self.ema_count.copy_(torch.where(dead, torch.full_like(self.ema_count, self.dead_threshold),
                                             self.ema_count))
            self.ema_sum.copy_(torch.where(dead[:, None], fresh * self.dead_threshold, self.ema_sum))
        # else, as released: the restarted code keeps its decayed count and sum, so it stays dead (and is
        # drawn again) until batches assign it enough to lift its count over the threshold
        return int(dead.sum())

    def forward(self, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """z (M, D) -> (straight-through quantised (M, D), codes (M,), commitment MSE)."""
        zd = z.detach()
        init_batch = self.training and not bool(self.initialised)
        if init_batch:
            self.init_from(zd)
        idx = self.nearest(zd)
        q = self.embedding[idx]
        commit = F.mse_loss(z, q)
        # the batch that initialised the codebook is not averaged into it a second time
        self.last_restarts = self.update(zd, idx) if self.training and not init_batch else 0
        return z + (q - z).detach(), idx, commit


class GestureVQVAE(nn.Module):
    """Conv1d encoder (8 frames per code), EMA codebook and mirrored decoder on normalised frames."""

    def __init__(self, config: VQVAEConfig) -> None:
        super().__init__()
        self.config = config
        self.encoder = _encoder(config.feature_dim, config.width, config.code_dim)
        self.quantizer = EMACodebook(config.n_codes, config.code_dim, config.decay,
                                     config.dead_threshold, config.laplace_eps, config.restart_reset)
        self.decoder = _decoder(config.code_dim, config.width, config.feature_dim, config.zero_output_init)

    @property
    def codebook(self) -> torch.Tensor:
        """(n_codes, code_dim) current code vectors (a buffer; do not edit in place)."""
        return self.quantizer.embedding

    def encode_latents(self, x: torch.Tensor) -> torch.Tensor:
        """x (B, T, D) normalised -> encoder outputs (B, T // 8, code_dim) before quantisation."""
        return self.encoder(x.transpose(1, 2)).transpose(1, 2)

    def encode(self, x: torch.Tensor) -> torch.Tensor:
        """x (B, T, D) normalised -> codes (B, T // 8) long."""
        z = self.encode_latents(x)
        b, n, d = z.shape
        return self.quantizer.nearest(z.reshape(b * n, d)).reshape(b, n)

    def decode(self, codes: torch.Tensor) -> torch.Tensor:
        """codes (B, N) long -> normalised frames (B, 8N, D)."""
        return self.decode_latents(self.codebook[codes])

    def decode_latents(self, q: torch.Tensor) -> torch.Tensor:
        """q (B, N, code_dim) -> normalised frames (B, 8N, D)."""
        return self.decoder(q.transpose(1, 2)).transpose(1, 2)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """x (B, T, D) normalised -> (reconstruction (B, 8*(T//8), D), losses and batch statistics)."""
        z = self.encode_latents(x)
        b, n, d = z.shape
        q, idx, commit = self.quantizer(z.reshape(b * n, d))
        recon = self.decode_latents(q.reshape(b, n, d))
        target = x[:, : recon.shape[1]]
        rec = F.l1_loss(recon, target)
        vel = F.l1_loss(recon.diff(dim=1), target.diff(dim=1))
        acc = F.l1_loss(recon.diff(n=2, dim=1), target.diff(n=2, dim=1))
        c = self.config
        loss = rec + c.commit_weight * commit + c.vel_weight * vel + c.acc_weight * acc
        with torch.no_grad():
            p = torch.bincount(idx, minlength=c.n_codes).float() / idx.numel()
            perplexity = torch.exp(-(p * torch.log(p.clamp_min(1e-12))).sum())
        return recon, {"loss": loss, "recon": rec, "commit": commit, "vel": vel, "acc": acc,
                       "perplexity": perplexity,
                       "restarts": torch.tensor(float(self.quantizer.last_restarts))}


@dataclass
class TrainedVQVAE:
    """A trained model with its normaliser, config, per-step loss history and final metrics.

    metrics: recon_l1 (training windows, normalised units), recon_l1_features (same, raw units),
    codes_used, codebook_usage (fraction of codes) and perplexity over the codes of the training
    takes, n_windows, n_codes_encoded, train_seconds (wall time, the one non-deterministic entry).
    """

    model: GestureVQVAE
    mean: np.ndarray  # (D,) float32
    std: np.ndarray  # (D,) float32
    config: VQVAEConfig
    history: dict[str, list[float]] = field(default_factory=dict)
    metrics: dict[str, float] = field(default_factory=dict)

    def normalise(self, x: np.ndarray) -> np.ndarray:
        """Raw features -> model units (float32)."""
        return ((np.asarray(x, dtype=np.float32) - self.mean) / self.std).astype(np.float32)

    def denormalise(self, x: np.ndarray) -> np.ndarray:
        """Model units -> raw features (float32)."""
        return (np.asarray(x, dtype=np.float32) * self.std + self.mean).astype(np.float32)


def model_device(model: nn.Module) -> torch.device:
    """The device the model's weights are on."""
    return next(model.parameters()).device


# ---------------------------------------------------------------- checkpoints

def state_for_checkpoint(trained: TrainedVQVAE) -> dict[str, Any]:
    """Plain dict of config, state_dict, mean/std tensors, history and metrics (torch.save-able)."""
    return {
        "format": _FORMAT,
        "config": trained.config.to_dict(),
        "state_dict": {k: v.detach().cpu().clone() for k, v in trained.model.state_dict().items()},
        "mean": torch.from_numpy(np.asarray(trained.mean, dtype=np.float32).copy()),
        "std": torch.from_numpy(np.asarray(trained.std, dtype=np.float32).copy()),
        "history": {k: [float(v) for v in vs] for k, vs in trained.history.items()},
        "metrics": {k: (int(v) if isinstance(v, (int, np.integer)) else float(v))
                    for k, v in trained.metrics.items()},
    }


def trained_from_checkpoint(d: dict[str, Any], device: str | torch.device = "cpu") -> TrainedVQVAE:
    """Rebuild a TrainedVQVAE (model in eval mode) from state_for_checkpoint's dict."""
    if d.get("format") != _FORMAT:
        raise ValueError(f"not a gesture VQ-VAE checkpoint (format {d.get('format')!r}, expected {_FORMAT!r})")
    config = VQVAEConfig.from_dict(dict(d["config"]))
    model = GestureVQVAE(config)
    model.load_state_dict(d["state_dict"])
    model.to(device).eval()
    return TrainedVQVAE(model, d["mean"].cpu().numpy().astype(np.float32),
                        d["std"].cpu().numpy().astype(np.float32), config,
                        {k: list(v) for k, v in d.get("history", {}).items()},
                        dict(d.get("metrics", {})))
