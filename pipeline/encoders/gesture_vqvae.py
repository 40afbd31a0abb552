"""Gesture VQ-VAE (QPGesture / Bailando): 8-frame gesture units of 135-d rotation-matrix frames as codes.

Defaults follow the released code (QPGesture process/make_beat_dataset.py, codebook/VisualizeCodebook.py):
- database codes (`encode_scope="window"`): the take, normalised as in training, is cut into consecutive
  240-frame windows (the search's 4 s windows, frames 240k .. 240k+239) and each window is encoded on its
  own, so a window's codes depend on its frames only. The released code drops a take's tail (the last
  F mod 240 frames); we still need its codes, and take them from the take's last 240 frames (ending on
  the 8-frame grid) encoded on their own: a full window like every other, where a tail window alone
  would be shorter than anything the model saw in training. A take shorter than 240 frames is encoded
  whole. `encode_scope="take"` encodes the whole take with a halo (gesturedb's earlier path).
- code signatures (`signature_space="normalised"`): each code decoded as 30 repeats of itself and averaged
  over time in the normalised feature space; `"features"` de-normalises them (the earlier default), which
  weights the 135 dimensions by their training std.
Stored configs that lack these fields restore with the earlier behaviour (LEGACY_DEFAULTS).

Pure stage: arrays in, arrays out. To persist a model, save `state_for_checkpoint(trained)` with
torch.save and restore it with `trained_from_checkpoint(torch.load(path, weights_only=True))`.
"""
from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from pipeline.contract import CODES_PER_WINDOW, FRAMES_PER_CODE, FRAMES_PER_WINDOW, PAPER_CODES, POSE_DIM
from pipeline.encoders.config import ModelConfig
from pipeline.encoders.normalizer import STD_FLOOR, fit_normalizer
from pipeline.encoders.registry import (
    EncoderInput,
    EncoderKind,
    Fitted,
    TrainingSet,
    TrainRequest,
    fit_trained_model,
    register,
)
from pipeline.encoders.released import (
    check_fields,
    milestones,
    normalizer_metrics,
    pose_training_inputs,
    training_length,
    with_mirrors,
)

DILATIONS = (1, 3, 9)
SIGNATURE_REPEATS = CODES_PER_WINDOW
# Context kept on each side of an encoding chunk. A code's receptive field is about 400 frames
# (each stage's k=4 conv plus its dilated stack, 2*(1+3+9) steps, at that stage's frame spacing), i.e.
# about 200 either side, so 256 frames of context make chunked codes equal whole-take codes.
_HALO = 256
_FORMAT = "gesturedb.gesture_vqvae/1"
_LOSS_KEYS = ("loss", "recon", "commit", "vel", "acc", "perplexity", "restarts")
ENCODE_SCOPES = ("window", "take")
SIGNATURE_SPACES = ("normalised", "features")

logger = logging.getLogger(__name__)


# ---------------------------------------------------------------- configuration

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
    def from_dict(cls, data: Mapping[str, Any]) -> VQVAEConfig:
        """ModelConfig.from_dict for stored configs: a field the stored dict lacks takes its LEGACY_DEFAULTS value."""
        data = {cls.RENAMED_KEYS.get(k, k): v for k, v in data.items()}
        return super().from_dict({**cls.LEGACY_DEFAULTS, **data})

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


# ---------------------------------------------------------------- data

def _check_takes(takes: list[np.ndarray], feature_dim: int = POSE_DIM) -> list[np.ndarray]:
    out = []
    for i, t in enumerate(takes):
        a = np.asarray(t, dtype=np.float32)
        if a.ndim != 2 or a.shape[1] != feature_dim:
            raise ValueError(f"take {i} must have shape (F, {feature_dim}), got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError(f"take {i} holds non-finite values")
        out.append(a)
    return out


def _window_starts(lengths: np.ndarray, window: int, stride: int) -> np.ndarray:
    """Start frame, in the concatenation of all takes, of every window that fits inside one take."""
    offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    per_take = [off + np.arange(0, n - window + 1, stride) for off, n in zip(offsets, lengths) if n >= window]
    return np.concatenate(per_take) if per_take else np.zeros(0, dtype=np.int64)


def window_batches(takes: list[np.ndarray], window: int, stride: int) -> np.ndarray:
    """(N, window, D) float32: every window at `stride` of every take; shorter takes are skipped.

    Windows start at 0, stride, 2*stride, ... and end inside the take, so a take's last
    (F - window) mod stride frames fall in no window.
    """
    if window < 1 or stride < 1:
        raise ValueError(f"window and stride must be positive, got {window}, {stride}")
    takes = _check_takes(takes, np.asarray(takes[0]).shape[-1] if len(takes) else POSE_DIM)
    dim = takes[0].shape[1] if takes else POSE_DIM
    starts = _window_starts(np.array([len(t) for t in takes], dtype=np.int64), window, stride)
    if len(starts) == 0:
        return np.zeros((0, window, dim), dtype=np.float32)
    frames = np.concatenate(takes)
    return frames[starts[:, None] + np.arange(window)]


# ---------------------------------------------------------------- model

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


# ---------------------------------------------------------------- training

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


def _device_of(model: nn.Module) -> torch.device:
    return next(model.parameters()).device


def _fork_devices(device: torch.device) -> list[int]:
    return [device.index or 0] if device.type == "cuda" else []


def train_vqvae(
    takes: list[np.ndarray],
    config: VQVAEConfig | None = None,
    log_every: int = 100,
    callback: Callable[[int, dict[str, float]], None] | None = None,
    device: str | torch.device = "cpu",
    max_eval_windows: int | None = None,
    normalizer_takes: list[np.ndarray] | None = None,
    joints: tuple[str, ...] | None = None,
) -> TrainedVQVAE:
    """Train a gesture VQ-VAE on (F, D) takes; deterministic given config.seed.

    Every step samples `batch_size` distinct windows (with replacement only when there are
    fewer windows than that). Every `log_every` steps and at the end, `callback(step, means)`
    gets the mean of each loss component since the last call. The torch RNG is forked, so the
    caller's global RNG state is left as it was; the thread count is the caller's to set.
    `max_eval_windows` caps (evenly spaced) the windows the final recon metric runs on.

    The normaliser is fitted on `normalizer_takes` when given (normalizer_scope="all": every take of the
    warehouse), else on `takes`; mirror images (config.mirror an axis; `joints` names the poses' joints,
    BEAT's 15 by default) join the training windows after it, as released. With config.epochs the run
    is that many passes of the windows; lr_milestones (in epochs then, else in steps) multiply the rate
    by lr_gamma once each (MultiStepLR).
    """
    config = config or VQVAEConfig.small()
    takes = _check_takes(takes, config.feature_dim)
    mean, std = fit_normalizer(_check_takes(normalizer_takes, config.feature_dim) if normalizer_takes is not None
                               else takes, config.std_floor)
    takes = with_mirrors(takes, config.mirror, joints)
    lengths = np.array([len(t) for t in takes], dtype=np.int64)
    starts = _window_starts(lengths, config.window, config.stride)
    if len(starts) == 0:
        raise ValueError(f"no take holds a full window of {config.window} frames")
    n_steps, per_unit = training_length(config, len(starts))
    device = torch.device(device)
    frames = torch.from_numpy((np.concatenate(takes) - mean) / std).to(device)
    offsets = torch.arange(config.window, device=device)
    rng = np.random.default_rng(config.seed)
    history: dict[str, list[float]] = {**{k: [] for k in _LOSS_KEYS}, "lr": []}
    t0 = time.perf_counter()

    with torch.random.fork_rng(devices=_fork_devices(device)):
        torch.manual_seed(config.seed)
        model = GestureVQVAE(config).to(device)
        opt = torch.optim.Adam(model.parameters(), lr=config.lr, betas=config.betas)
        sched = torch.optim.lr_scheduler.MultiStepLR(
            opt, milestones=[m * per_unit for m in config.lr_milestones], gamma=config.lr_gamma)
        model.train()
        last_logged = 0
        for step in range(1, n_steps + 1):
            pick = rng.choice(len(starts), size=config.batch_size, replace=len(starts) < config.batch_size)
            batch = frames[torch.from_numpy(starts[pick]).to(device)[:, None] + offsets]
            _, losses = model(batch)
            opt.zero_grad(set_to_none=True)
            losses["loss"].backward()
            history["lr"].append(float(opt.param_groups[0]["lr"]))  # the rate this step used
            opt.step()
            sched.step()
            # one host transfer per step rather than one per component
            values = torch.stack([losses[k].detach().float() for k in _LOSS_KEYS]).tolist()
            for k, v in zip(_LOSS_KEYS, values):
                history[k].append(v)
            if step % max(log_every, 1) == 0 or step == n_steps:
                means = {k: float(np.mean(history[k][last_logged:])) for k in _LOSS_KEYS}
                last_logged = step
                logger.info("vqvae step %d/%d: %s", step, n_steps,
                            " ".join(f"{k}={v:.4g}" for k, v in means.items()))
                if callback is not None:
                    callback(step, means)
        model.eval()

    trained = TrainedVQVAE(model, mean, std, config, history)
    trained.metrics = _final_metrics(trained, frames, starts, takes, max_eval_windows)
    trained.metrics["train_seconds"] = time.perf_counter() - t0
    trained.metrics["train_steps"] = n_steps
    trained.metrics["final_lr"] = float(opt.param_groups[0]["lr"])
    return trained


@torch.inference_mode()
def _final_metrics(trained: TrainedVQVAE, frames: torch.Tensor, starts: np.ndarray,
                   takes: list[np.ndarray], max_eval_windows: int | None) -> dict[str, float]:
    model, cfg = trained.model, trained.config
    if max_eval_windows is not None and len(starts) > max_eval_windows:
        starts = starts[np.linspace(0, len(starts) - 1, max_eval_windows).round().astype(np.int64)]
    offsets = torch.arange(cfg.window, device=frames.device)
    std = torch.from_numpy(trained.std).to(frames.device)
    per_batch = max(1, 65536 // cfg.window)
    abs_sum = torch.zeros((), dtype=torch.float64)
    abs_sum_raw = torch.zeros((), dtype=torch.float64)
    for i in range(0, len(starts), per_batch):  # loop over batches of windows, bounded memory
        x = frames[torch.from_numpy(starts[i : i + per_batch]).to(frames.device)[:, None] + offsets]
        err = (model(x)[0] - x).abs()
        abs_sum += err.sum().double().cpu()
        abs_sum_raw += (err * std).sum().double().cpu()
    n = len(starts) * cfg.window * cfg.feature_dim
    codes = np.concatenate(encode_takes(trained, takes))
    counts = np.bincount(codes, minlength=cfg.n_codes)
    p = counts / max(counts.sum(), 1)
    nz = p[p > 0]
    return {
        "recon_l1": float(abs_sum / n),  # normalised units, as the training loss
        "recon_l1_features": float(abs_sum_raw / n),  # rotation-matrix units
        "codes_used": int((counts > 0).sum()),
        "codebook_usage": float((counts > 0).mean()),
        "perplexity": float(np.exp(-(nz * np.log(nz)).sum())),
        "n_windows": len(starts),
        "n_codes_encoded": len(codes),
    }


# ---------------------------------------------------------------- inference

def _chunk_plan(n_frames: int, core: int, halo: int) -> tuple[np.ndarray, np.ndarray]:
    """Starts of equal chunks of core + 2*halo frames inside the take, and where each core begins in its chunk."""
    k = np.arange(math.ceil(n_frames / core), dtype=np.int64)
    starts = np.clip(k * core - halo, 0, n_frames - (core + 2 * halo))
    return starts, k * core - starts


def window_plan(n_frames: int, window: int = FRAMES_PER_WINDOW) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """How encode_scope="window" covers a take of n_frames (a multiple of 8, >= window).

    Returns the start frame of each encoded window (0, window, 2*window, ... and, when frames are left
    over, n_frames - window for the tail) and, per code of the take, the window it is read from and its
    position inside that window.
    """
    if n_frames < window or n_frames % FRAMES_PER_CODE or window % FRAMES_PER_CODE:
        raise ValueError(f"window_plan needs multiples of {FRAMES_PER_CODE} with n_frames >= window, "
                         f"got {n_frames}, {window}")
    full = n_frames // window
    starts = np.arange(full, dtype=np.int64) * window
    if n_frames % window:
        starts = np.append(starts, n_frames - window)
    per_window, n_codes = window // FRAMES_PER_CODE, n_frames // FRAMES_PER_CODE
    j = np.arange(n_codes, dtype=np.int64)
    win = j // per_window  # == full for the tail codes
    # tail codes are the last ones of the window that ends with the take
    pos = np.where(win < full, j % per_window, j - (n_codes - per_window))
    return starts, win, pos


@torch.inference_mode()
def encode_takes(trained: TrainedVQVAE, takes: list[np.ndarray], chunk_frames: int = 2048,
                 batch_frames: int = 32768, scope: str | None = None) -> list[np.ndarray]:
    """Codes (floor(F/8),) int64 per take; the trailing F mod 8 frames of a take are dropped.

    scope (default: the config's encode_scope) "window" encodes each 240-frame window on its own
    (`window_plan`), "take" the whole take (`encode_takes_whole`, which chunk_frames tunes). All windows
    of all takes go through the encoder together, at most `batch_frames` frames per pass.
    """
    scope = scope or trained.config.encode_scope
    if scope == "take":
        return encode_takes_whole(trained, takes, chunk_frames, batch_frames)
    if scope != "window":
        raise ValueError(f"scope must be one of {ENCODE_SCOPES}, got {scope!r}")
    return _encode_windows(trained, takes, FRAMES_PER_WINDOW, batch_frames)


def _take_frames(trained: TrainedVQVAE, takes: list[np.ndarray]) -> tuple[torch.Tensor, np.ndarray, np.ndarray]:
    """All takes cut to whole codes and normalised, side by side on the model's device; lengths and offsets."""
    cfg = trained.config
    takes = _check_takes(takes, cfg.feature_dim)
    lengths = np.array([len(t) // FRAMES_PER_CODE * FRAMES_PER_CODE for t in takes], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    raw = np.concatenate([t[:n] for t, n in zip(takes, lengths)]) if takes else np.zeros((0, cfg.feature_dim))
    return torch.from_numpy(trained.normalise(raw)).to(_device_of(trained.model)), lengths, offsets


def _encode_windows(trained: TrainedVQVAE, takes: list[np.ndarray], window: int,
                    batch_frames: int) -> list[np.ndarray]:
    """encode_scope="window": each window of window_plan encoded alone; shorter takes encoded whole."""
    model = trained.model
    frames, lengths, offsets = _take_frames(trained, takes)
    out: list[np.ndarray] = [np.zeros(0, dtype=np.int64)] * len(lengths)
    starts, plans = [], []
    for i, (off, n) in enumerate(zip(offsets, lengths)):  # per take, vectorised over its frames
        if 0 < n < window:
            out[i] = model.encode(frames[off : off + n][None])[0].cpu().numpy()
        elif n >= window:
            take_starts, win, pos = window_plan(int(n), window)
            starts.append(off + take_starts)
            plans.append((i, win, pos, len(take_starts)))
    if not plans:
        return out
    starts_t = torch.from_numpy(np.concatenate(starts)).to(frames.device)
    span = torch.arange(window, device=frames.device)
    per_pass = max(1, batch_frames // window)
    # windows are gathered pass by pass, so at most one pass of copies exists at a time
    codes = torch.cat([model.encode(frames[starts_t[j : j + per_pass, None] + span])
                       for j in range(0, len(starts_t), per_pass)]).cpu().numpy()
    first = 0
    for i, win, pos, k in plans:
        out[i] = codes[first + win, pos]
        first += k
    return out


@torch.inference_mode()
def encode_takes_whole(trained: TrainedVQVAE, takes: list[np.ndarray], chunk_frames: int = 2048,
                       batch_frames: int = 32768) -> list[np.ndarray]:
    """encode_scope="take": codes (floor(F/8),) int64 per take from encoding the whole take.

    A take of up to chunk_frames + 512 frames is encoded whole. A longer one is cut into chunks of
    `chunk_frames` with 256 frames of context either side (beyond the encoder's reach, so the codes
    equal whole-take encoding); the chunks of all takes go through the encoder together, at most
    `batch_frames` frames per pass.
    """
    model = trained.model
    core = max(FRAMES_PER_CODE, chunk_frames // FRAMES_PER_CODE * FRAMES_PER_CODE)
    width = core + 2 * _HALO
    frames, lengths, offsets = _take_frames(trained, takes)
    device = frames.device

    out: list[np.ndarray] = [np.zeros(0, dtype=np.int64)] * len(lengths)
    starts, plans = [], []
    for i, (off, n) in enumerate(zip(offsets, lengths)):  # per take, vectorised over its frames
        if 0 < n <= width:
            out[i] = model.encode(frames[off : off + n][None])[0].cpu().numpy()
        elif n > width:
            chunk_starts, cores = _chunk_plan(int(n), core, _HALO)
            starts.append(off + chunk_starts)
            plans.append((i, int(n), cores))
    if not plans:
        return out
    starts_t = torch.from_numpy(np.concatenate(starts)).to(device)
    span = torch.arange(width, device=device)
    per_pass = max(1, batch_frames // width)
    # chunks are gathered pass by pass, so at most one pass of overlapping copies exists at a time
    codes = torch.cat([model.encode(frames[starts_t[j : j + per_pass, None] + span])
                       for j in range(0, len(starts_t), per_pass)]).cpu().numpy()
    core_c, width_c = core // FRAMES_PER_CODE, width // FRAMES_PER_CODE
    first = 0
    for i, n, cores in plans:
        k = len(cores)
        # past a take's end the index is clipped, and those codes are cut off by the final slice
        pos = np.minimum(cores[:, None] // FRAMES_PER_CODE + np.arange(core_c), width_c - 1)
        out[i] = codes[first : first + k][np.arange(k)[:, None], pos].reshape(-1)[: n // FRAMES_PER_CODE]
        first += k
    return out


def _check_codes(codes: np.ndarray, n_codes: int) -> np.ndarray:
    c = np.asarray(codes)
    if not np.issubdtype(c.dtype, np.integer):
        raise ValueError(f"codes must be integers, got {c.dtype}")
    if c.size and (c.min() < 0 or c.max() >= n_codes):
        raise ValueError(f"codes must lie in [0, {n_codes}), got [{c.min()}, {c.max()}]")
    return c.astype(np.int64)


@torch.inference_mode()
def decode_codes(trained: TrainedVQVAE, codes: np.ndarray) -> np.ndarray:
    """codes (N,) -> (8N, D) float32 de-normalised rotation-matrix features (not orthonormalised)."""
    cfg = trained.config
    c = _check_codes(codes, cfg.n_codes).reshape(-1)
    if c.size == 0:
        return np.zeros((0, cfg.feature_dim), dtype=np.float32)
    x = trained.model.decode(torch.from_numpy(c).to(_device_of(trained.model))[None])[0]
    return trained.denormalise(x.cpu().numpy())


@torch.inference_mode()
def code_signatures(trained: TrainedVQVAE, space: str | None = None) -> np.ndarray:
    """(n_codes, D) float32: each code decoded as 30 repeats of itself and averaged over time.

    space (default: the config's signature_space) "normalised" keeps model units, as released;
    "features" de-normalises to rotation-matrix features.
    """
    space = space or trained.config.signature_space
    if space not in SIGNATURE_SPACES:
        raise ValueError(f"space must be one of {SIGNATURE_SPACES}, got {space!r}")
    n = trained.config.n_codes
    device = _device_of(trained.model)
    codes = torch.arange(n, device=device)[:, None].expand(n, SIGNATURE_REPEATS)
    mean = trained.model.decode(codes).mean(1).cpu().numpy().astype(np.float32)
    # de-normalising is affine, so it commutes with the time average
    return trained.denormalise(mean) if space == "features" else mean


def signatures_as_features(trained: TrainedVQVAE, signatures: np.ndarray) -> np.ndarray:
    """Stored signatures (in the config's signature_space) as de-normalised rotation-matrix features."""
    sig = np.asarray(signatures, dtype=np.float32)
    return trained.denormalise(sig) if trained.config.signature_space == "normalised" else sig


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


def _fit(data: TrainingSet, request: TrainRequest) -> Fitted:
    fitted = fit_trained_model(VQVAEConfig, train_vqvae, state_for_checkpoint, data, request,
                               prepare=pose_training_inputs, extra_metrics=normalizer_metrics)
    fitted.n_codes = fitted.model.config.n_codes
    fitted.outputs = {"code_signatures": code_signatures(fitted.model)}
    return fitted


def _encode(trained: TrainedVQVAE, item: EncoderInput, config: dict) -> dict:
    return {"gesture_codes": encode_takes(trained, [item.poses])[0]}


GESTURE_VQVAE = register(EncoderKind(
    name="gesture_vqvae", group="gesture", id_prefix="vq", config_type=VQVAEConfig, reads="poses",
    trains_on="poses", tables=("gesture_codes",), train_tables=("code_signatures",), fit=_fit,
    load=lambda stored: trained_from_checkpoint(stored.state), encode=_encode,
    released=VQVAEConfig.released_options))
