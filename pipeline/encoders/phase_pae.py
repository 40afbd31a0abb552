"""DeepPhase periodic autoencoder (PAE): per-frame phase features of 135-d rotation-matrix motion.

Input to the network is the frame-to-frame velocity of the normalised features over a window of
`window` frames (240 = 4 s at 60 fps). The encoder is two Conv1d layers whose kernel spans the
whole window; an FFT layer turns each of the `n_channels` latent curves into frequency, amplitude
and offset, a per-channel Linear(T -> 2) gives the phase, and the decoder reconstructs the
velocity from the parametric sinusoids a * sin(2 pi (f t + p)) + b.

Layers as released (QPGesture codebook/PAE.py, `latent_batchnorm=True`, the default): conv ->
BatchNorm -> tanh -> conv -> BatchNorm -> tanh gives the latent, and each channel's phase Linear is
followed by a BatchNorm1d(2) before atan2. Inference runs in eval mode, so every BatchNorm applies
its running statistics (the released pose2phase calls network.eval() too). `latent_batchnorm=False`
is gesturedb's earlier variant (raw second-conv latent, no BatchNorm before atan2); checkpoints
written before the field existed restore as that variant.

Choices the brief left open:
- "same" padding with an even kernel: PyTorch's rule, i.e. (K - 1) // 2 zeros on the left and the
  rest on the right (119 / 120 for K = 240), so every conv keeps the time length.
- The weights are ordinary Conv1d weights; the convolution itself is computed directly
  (F.conv1d, "direct") or through zero-padded FFTs ("fft", O(T log T) instead of O(T K) per
  channel pair). Training uses "fft". encode_phase by default shares the first (135-channel)
  conv between the overlapping windows of a take (sliding_first_conv) and runs the rest with
  "fft"; encode_phase_naive uses "direct" at batch size 1, so it also checks both fast routes.
- Velocity: v[t] = x[t] - x[t-1] for t >= 1, and v[0] = v[1] (0 for a one-frame take), so the
  first frame does not get a spurious zero-velocity sample.
- encode_phase pads the velocity sequence (the model's input) by edge replication: T // 2 frames
  before and T - 1 - T // 2 after, so the window of frame c covers frames c - T//2 .. c + T-1-T//2
  and frame c sits at window index T // 2. The time axis t is centred on the window, so for even
  T frame c is at t = +0.5 / fps: the reported phase is that of the window centre.
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from pipeline.contract import FPS, FRAMES_PER_WINDOW, PHASE_CHANNELS, POSE_DIM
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
from pipeline.encoders.released import (
    check_fields,
    normalizer_metrics,
    pose_training_inputs,
    training_length,
    with_mirrors,
)

# Keeps the power-weighted mean frequency and sqrt finite (and differentiable) for a flat latent.
_POWER_EPS = 1e-12
CONV_METHODS = ("fft", "direct")
TIME_AXES = ("centred", "released")


@dataclass(frozen=True)
class PAEConfig(ModelConfig):
    """Architecture and optimisation settings of the periodic autoencoder."""

    RENAMED_KEYS = {"n_features": "feature_dim"}  # the name checkpoints before the contract module used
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
    def from_dict(cls, data: Mapping[str, Any]) -> PAEConfig:
        """ModelConfig.from_dict for stored configs: a field the stored dict lacks takes its LEGACY_DEFAULTS value."""
        data = {cls.RENAMED_KEYS.get(k, k): v for k, v in data.items()}
        return super().from_dict({**cls.LEGACY_DEFAULTS, **data})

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


@dataclass
class PhaseFeatures:
    """Per-frame PAE parameters, each (F, n_channels) float32; phase in cycles, in (-0.5, 0.5]."""

    phase: np.ndarray
    frequency: np.ndarray
    amplitude: np.ndarray
    offset: np.ndarray


@dataclass
class TrainedPAE:
    """A trained model (eval mode) with the normaliser it was trained with."""

    model: PeriodicAutoencoder
    mean: np.ndarray
    std: np.ndarray
    config: PAEConfig
    history: list[float] = field(default_factory=list)
    metrics: dict[str, float] = field(default_factory=dict)


# ---------------------------------------------------------------------------------------------
# Building blocks


class _ContiguousComplexBmm(torch.autograd.Function):
    """torch.bmm whose operands, forward and backward, are dense and conjugation-resolved.

    CPU complex bmm on strided or lazily conjugated operands takes a per-matrix slow path (about
    100x slower here); plain bmm's backward feeds it exactly such transposed-conjugate views.
    """

    @staticmethod
    def forward(ctx, a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
        a, b = a.contiguous(), b.contiguous()
        ctx.save_for_backward(a, b)
        return torch.bmm(a, b)

    @staticmethod
    def backward(ctx, grad: torch.Tensor) -> tuple[torch.Tensor | None, torch.Tensor | None]:
        a, b = ctx.saved_tensors
        grad = grad.contiguous()
        ga = gb = None
        if ctx.needs_input_grad[0]:
            ga = torch.bmm(grad, b.transpose(1, 2).conj().resolve_conj().contiguous())
        if ctx.needs_input_grad[1]:
            gb = torch.bmm(a.transpose(1, 2).conj().resolve_conj().contiguous(), grad)
        return ga, gb


def _fast_fft_size(n: int) -> int:
    """Smallest 2^a 3^b 5^c >= n: lengths with large prime factors make slow FFTs."""
    m = n
    while True:
        r = m
        for p in (2, 3, 5):
            while r % p == 0:
                r //= p
        if r == 1:
            return m
        m += 1


def same_conv1d(
    x: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None, method: str = "fft"
) -> torch.Tensor:
    """Conv1d (cross-correlation) with PyTorch's 'same' padding, computed directly or via FFT."""
    if method == "direct":
        return F.conv1d(x, weight, bias, padding="same")
    if method != "fft":
        raise ValueError(f"unknown conv method {method!r}; expected one of {CONV_METHODS}")
    t, k = x.shape[-1], weight.shape[-1]
    left = (k - 1) // 2
    # The linear convolution spans t + k - 1 samples but only [k-1-left, k-1-left+t) is kept; a
    # circular length >= t + k - 1 - left lets the wrapped-around tail land only on discarded
    # samples (360 instead of 479 for t = k = 240).
    n = _fast_fft_size(t + k - 1 - left)
    # Cross-correlation = convolution with the flipped kernel.
    xf = torch.fft.rfft(x, n=n)  # (B, I, N')
    wf = torch.fft.rfft(weight.flip(-1), n=n)  # (O, I, N')
    # Per frequency bin a (B, I) @ (I, O) matmul.
    yf = _ContiguousComplexBmm.apply(xf.permute(2, 0, 1), wf.permute(2, 1, 0)).permute(1, 2, 0)
    y = torch.fft.irfft(yf, n=n)[..., k - 1 - left : k - 1 - left + t]
    return y if bias is None else y + bias[:, None]


def fft_parameters(latent: torch.Tensor, fps: float) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """(frequency Hz, amplitude, offset), each (B, C), of latent curves (B, C, T) from their rfft."""
    t = latent.shape[-1]
    spec = torch.fft.rfft(latent, dim=-1)
    power = spec[..., 1:].abs().square()  # DC excluded: it is the offset, not a frequency
    freqs = torch.fft.rfftfreq(t, d=1.0 / fps, dtype=latent.dtype, device=latent.device)[1:]
    total = power.sum(-1)
    frequency = (power * freqs).sum(-1) / (total + _POWER_EPS)
    amplitude = 2.0 * torch.sqrt(total + _POWER_EPS) / t
    offset = spec[..., 0].real / t
    return frequency, amplitude, offset


def window_times(window: int, fps: float, axis: str = "centred") -> torch.Tensor:
    """Sample times (s) of a window: "centred" linspace(-(T-1)/2, (T-1)/2, T) / fps, the frames' own times
    about the middle; "released" linspace(-T/(2 fps), T/(2 fps), T) (QPGesture's PAE: -2 .. 2 s for 240
    frames at 60 fps, a spacing of 4/239 s rather than 1/60 s)."""
    if axis == "released":
        half = window / (2.0 * fps)  # numpy's linspace in float64, then float32, as PAE.py builds it
        return torch.from_numpy(np.linspace(-half, half, window, dtype=np.float32))
    if axis != "centred":
        raise ValueError(f"time axis must be one of {TIME_AXES}, got {axis!r}")
    half = (window - 1) / 2.0
    return torch.linspace(-half, half, window, dtype=torch.float32) / fps


class PeriodicAutoencoder(nn.Module):
    """DeepPhase PAE: conv encoder -> FFT + phase layer -> parametric sinusoids -> conv decoder.

    With config.latent_batchnorm the latent is tanh(BatchNorm(conv2(.))) and the phase Linear outputs
    pass a BatchNorm before atan2 (the released layers); without, neither BatchNorm exists.
    """

    def __init__(self, config: PAEConfig, conv_method: str = "fft") -> None:
        super().__init__()
        if conv_method not in CONV_METHODS:
            raise ValueError(f"unknown conv method {conv_method!r}; expected one of {CONV_METHODS}")
        c, h, k, d = config.n_channels, config.hidden, config.window, config.feature_dim
        self.config = config
        self.conv_method = conv_method
        self.enc1 = nn.Conv1d(d, h, k)
        self.enc_norm = nn.BatchNorm1d(h)
        self.enc2 = nn.Conv1d(h, c, k)
        # None in the earlier variant, so its checkpoints (no such weights) load unchanged
        self.latent_norm = nn.BatchNorm1d(c) if config.latent_batchnorm else None
        # One Linear(T -> 2) per channel, stored stacked so all channels run in one einsum.
        bound = 1.0 / math.sqrt(k)
        self.phase_weight = nn.Parameter(torch.empty(c, 2, k).uniform_(-bound, bound))
        self.phase_bias = nn.Parameter(torch.empty(c, 2).uniform_(-bound, bound))
        # The released C separate BatchNorm1d(2) side by side: one BatchNorm1d over the 2C (channel, x|y)
        # values, feature 2c + j normalising channel c's output j, each with its own statistics and affine.
        self.phase_norm = nn.BatchNorm1d(2 * c) if config.latent_batchnorm else None
        self.dec1 = nn.Conv1d(c, h, k)
        self.dec_norm = nn.BatchNorm1d(h)
        self.dec2 = nn.Conv1d(h, d, k)
        self.register_buffer("t", window_times(k, config.fps, config.time_axis), persistent=False)

    def _conv(self, layer: nn.Conv1d, x: torch.Tensor, method: str | None) -> torch.Tensor:
        return same_conv1d(x, layer.weight, layer.bias, method or self.conv_method)

    def encode(self, v: torch.Tensor, method: str | None = None) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """Latent curves (B, C, T) and params phase/frequency/amplitude/offset (B, C); method overrides conv_method."""
        self._check_input(v)
        return self.encode_hidden(self._conv(self.enc1, v, method), method)

    def encode_hidden(
        self, h: torch.Tensor, method: str | None = None
    ) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """encode() from the first conv's output h (B, hidden, T): norm, tanh, second conv, FFT and phase."""
        y = torch.tanh(self.enc_norm(h))
        latent = self._conv(self.enc2, y, method)
        if self.latent_norm is not None:
            latent = torch.tanh(self.latent_norm(latent))
        frequency, amplitude, offset = fft_parameters(latent, self.config.fps)
        xy = torch.einsum("bct,cjt->bcj", latent, self.phase_weight) + self.phase_bias
        if self.phase_norm is not None:
            xy = self.phase_norm(xy.reshape(xy.shape[0], -1)).reshape(xy.shape)
        phase = torch.atan2(xy[..., 1], xy[..., 0]) / (2.0 * math.pi)
        return latent, {"phase": phase, "frequency": frequency, "amplitude": amplitude, "offset": offset}

    def decode(self, params: dict[str, torch.Tensor], method: str | None = None) -> torch.Tensor:
        """Velocity windows (B, D, T) from the parametric latent a sin(2 pi (f t + p)) + b."""
        p, f, a, b = (params[key][..., None] for key in ("phase", "frequency", "amplitude", "offset"))
        curves = a * torch.sin(2.0 * math.pi * (f * self.t + p)) + b
        y = torch.tanh(self.dec_norm(self._conv(self.dec1, curves, method)))
        return self._conv(self.dec2, y, method)

    def forward(self, v: torch.Tensor) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """(reconstruction (B, D, T), params dict of (B, C) tensors) for velocity windows v (B, D, T)."""
        _, params = self.encode(v)
        return self.decode(params), params

    def _check_input(self, v: torch.Tensor) -> None:
        cfg = self.config
        if v.ndim != 3 or v.shape[1] != cfg.feature_dim or v.shape[2] != cfg.window:
            raise ValueError(
                f"expected velocity windows (B, {cfg.feature_dim}, {cfg.window}), got {tuple(v.shape)}"
            )


# ---------------------------------------------------------------------------------------------
# Data preparation


def _check_take(take: np.ndarray, feature_dim: int) -> np.ndarray:
    take = np.asarray(take)
    if take.ndim != 2 or take.shape[1] != feature_dim or take.shape[0] == 0:
        raise ValueError(f"take must be (frames >= 1, {feature_dim}), got shape {take.shape}")
    return take


def velocity(x: torch.Tensor) -> torch.Tensor:
    """Frame-to-frame difference along dim 0 of (F, D); v[0] = v[1], or zeros for a single frame."""
    if x.shape[0] < 2:
        return torch.zeros_like(x)
    v = x[1:] - x[:-1]
    return torch.cat([v[:1], v], dim=0)


def take_velocity(take: np.ndarray, mean: np.ndarray, std: np.ndarray) -> torch.Tensor:
    """(D, F) float32 velocity of the normalised take, channels first as Conv1d wants."""
    x = (torch.as_tensor(np.asarray(take, dtype=np.float32)) - torch.as_tensor(mean)) / torch.as_tensor(std)
    return velocity(x).T.contiguous()


def _padded_velocity(trained: TrainedPAE, take: np.ndarray) -> torch.Tensor:
    """(D, F + T - 1): velocity edge-padded so frame c's window is columns c .. c + T - 1."""
    cfg = trained.config
    v = take_velocity(_check_take(take, cfg.feature_dim), trained.mean, trained.std)
    left = cfg.window // 2
    right = cfg.window - 1 - left
    return F.pad(v[None], (left, right), mode="replicate")[0]


# ---------------------------------------------------------------------------------------------
# Training


def _training_windows(
    takes: list[np.ndarray], mean: np.ndarray, std: np.ndarray, window: int
) -> tuple[torch.Tensor, torch.Tensor]:
    """All takes' velocities side by side (D, N) and the start columns of every in-take window.

    Takes shorter than one window add no windows (they still count in the normaliser).
    """
    vels = [take_velocity(t, mean, std) for t in takes if t.shape[0] >= window]
    if not vels:
        raise ValueError(f"no take has at least window={window} frames")
    lengths = torch.tensor([v.shape[1] for v in vels])
    offsets = torch.cumsum(lengths, 0) - lengths
    # Starts that keep the window inside one take, built per take (a loop over takes, not frames).
    starts = torch.cat([o + torch.arange(n - window + 1) for o, n in zip(offsets.tolist(), lengths.tolist())])
    return torch.cat(vels, dim=1), starts


def _gather(big: torch.Tensor, starts: torch.Tensor, window: int) -> torch.Tensor:
    """(B, D, T) windows of big (D, N) starting at the given columns, via an unfold view."""
    return big.unfold(1, window, 1)[:, starts].permute(1, 0, 2).contiguous()


def train_pae(takes: list[np.ndarray], config: PAEConfig | None = None,
              normalizer_takes: list[np.ndarray] | None = None, joints: tuple[str, ...] | None = None) -> TrainedPAE:
    """Train a PAE on raw (F, D) rotation-matrix takes; deterministic for a given config.seed.

    The normaliser is fitted on `normalizer_takes` when given (normalizer_scope="all"), else on `takes`;
    mirror images (config.mirror an axis; `joints` names the poses' joints, BEAT's 15 by default) join the
    training windows after it. With config.epochs the run is that many passes over the windows (stride 1,
    as released) and restart_period counts epochs; the loss is config.loss_scale x MSE."""
    config = config or PAEConfig.small()
    takes = [_check_take(t, config.feature_dim) for t in takes]
    mean, std = fit_normalizer([_check_take(t, config.feature_dim) for t in normalizer_takes]
                               if normalizer_takes is not None else takes)
    big, starts = _training_windows(with_mirrors(takes, config.mirror, joints), mean, std, config.window)
    n_steps, per_unit = training_length(config, len(starts))
    gen = torch.Generator().manual_seed(config.seed)
    # Seed the init locally so training does not disturb (or depend on) the caller's global RNG.
    with torch.random.fork_rng(devices=[]):
        torch.manual_seed(config.seed)
        model = PeriodicAutoencoder(config)
    opt = torch.optim.AdamW(model.parameters(), lr=config.lr, weight_decay=config.weight_decay)
    sched = torch.optim.lr_scheduler.CosineAnnealingWarmRestarts(
        opt, T_0=config.restart_period * per_unit, T_mult=config.restart_mult
    )
    model.train()
    history: list[float] = []
    for _ in range(n_steps):
        idx = torch.randint(len(starts), (config.batch_size,), generator=gen)
        batch = _gather(big, starts[idx], config.window)
        recon, _ = model(batch)
        loss = pae_loss(recon, batch, config.loss_scale)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        history.append(float(loss.detach()))
    model.eval()
    metrics = {"final_mse": _eval_mse(model, big, starts, config.window), "train_steps": n_steps}
    if history:
        metrics["final_train_loss"] = float(np.mean(history[-10:]))
    return TrainedPAE(model=model, mean=mean, std=std, config=config, history=history, metrics=metrics)


def pae_loss(recon: torch.Tensor, target: torch.Tensor, scale: float = 1.0) -> torch.Tensor:
    """The training loss: scale x the mean squared error (released: 300 x MSE)."""
    loss = F.mse_loss(recon, target)
    return loss if scale == 1.0 else scale * loss


# Windows used for the final-MSE metric: evenly spaced over the training set so it is deterministic.
_EVAL_WINDOWS = 256


@torch.no_grad()
def _eval_mse(model: PeriodicAutoencoder, big: torch.Tensor, starts: torch.Tensor, window: int) -> float:
    pick = torch.linspace(0, len(starts) - 1, min(_EVAL_WINDOWS, len(starts))).round().long()
    batch = _gather(big, starts[pick], window)
    recon, _ = model(batch)
    return float(F.mse_loss(recon, batch))


# ---------------------------------------------------------------------------------------------
# Inference


def sliding_first_conv(
    padded: torch.Tensor, weight: torch.Tensor, bias: torch.Tensor | None, n_windows: int
) -> torch.Tensor:
    """same_conv1d of all windows padded[:, c : c + T], c < n_windows, sharing work between them.

    Windows of one sequence overlap, so the per-(sample, kernel tap) products
    H[s, :, m] = W[:, :, m] @ padded[:, s] are computed once for all windows (one GEMM). Output tap
    tau of window c sums diag[c + tau, :, m] = H[c + tau + m - L, :, m] over the taps m whose input
    lies inside the window; with kernel length == T that range is a suffix [L - tau, K) for tau < L
    and a prefix [0, T + L - tau) otherwise, i.e. one entry of a cumulative sum along m. Cost per
    window: I*O*K multiply-adds instead of I*O*K*T. Returns (n_windows, O, T).
    """
    n_in, n_s = padded.shape
    n_out, _, k = weight.shape
    t = n_s - n_windows + 1
    if k != t:
        raise ValueError(f"sliding_first_conv needs kernel length == window ({k} != {t})")
    left = (k - 1) // 2
    row = n_out * k
    # H with taps innermost, so the scans below run along contiguous memory (2x faster on CPU).
    # Zero rows before and after keep the skewed view in bounds; they only meet taps outside the window.
    h = padded.new_empty(n_s + k - 1, row)
    h[:left].zero_()
    h[left + n_s :].zero_()
    torch.mm(padded.T, weight.permute(1, 0, 2).reshape(n_in, row), out=h[left : left + n_s])
    diag = h.as_strided((n_s, n_out, k), (row, k, row + 1))  # diag[u, o, m] = H[u + m - L, o, m]
    # Split the taps at L: tau >= L needs all of taps [0, L) plus a prefix of [L, K); tau < L all of
    # [L, K) plus a suffix of [0, L). Each half is scanned once; the other half is a plain sum.
    head, tail = diag[..., :left], diag[..., left:]
    head_sum, tail_sum = head.sum(-1), tail.sum(-1)  # (S, O)
    tail_scan = tail.cumsum(-1)  # [u, o, i] = taps L .. L + i
    head_scan = F.pad(head.flip(-1), (1, 0)).cumsum(-1)  # [u, o, i] = taps L - i .. L - 1 (i = 0: none)
    # The wanted entries move one row and one tap per tau, so they are strided views, not gathers.
    # tau < L: head_scan[c + tau, o, tau]; tau >= L: tail_scan[c + tau, o, T - 1 - tau].
    hw, tw = left + 1, k - left
    early = head_scan.as_strided((n_windows, n_out, left), (n_out * hw, hw, n_out * hw + 1))
    late = tail_scan.as_strided(
        (n_windows, n_out, t - left), (n_out * tw, tw, n_out * tw - 1), left * n_out * tw + t - 1 - left
    )
    early = early + tail_sum.as_strided((n_windows, n_out, left), (n_out, 1, n_out))
    late = late + head_sum.as_strided((n_windows, n_out, t - left), (n_out, 1, n_out), left * n_out)
    out = torch.cat([early, late], dim=-1)  # (n_windows, O, T)
    return out if bias is None else out + bias[:, None]


def _to_features(parts: list[dict[str, torch.Tensor]]) -> PhaseFeatures:
    cat = {k: torch.cat([p[k] for p in parts]).numpy().astype(np.float32) for k in parts[0]}
    return PhaseFeatures(**{name: cat[name] for name in ("phase", "frequency", "amplitude", "offset")})


ENCODE_METHODS = ("sliding", "fft", "direct")


@torch.no_grad()
def encode_phase(
    trained: TrainedPAE, take: np.ndarray, batch_windows: int = 512, method: str = "sliding"
) -> PhaseFeatures:
    """Phase features (F, C) of every frame from its centred window, batch_windows windows per forward.

    method "sliding" shares the first conv between overlapping windows (sliding_first_conv) and
    runs the rest as FFT convs; "fft" / "direct" unfold the windows and run model.encode with that
    conv route. All three compute the same function.
    """
    if batch_windows < 1:
        raise ValueError(f"batch_windows must be >= 1, got {batch_windows}")
    if method not in ENCODE_METHODS:
        raise ValueError(f"unknown encode method {method!r}; expected one of {ENCODE_METHODS}")
    model = trained.model.eval()
    window = trained.config.window
    padded = _padded_velocity(trained, take)
    n_frames = padded.shape[1] - window + 1
    parts = []
    for s in range(0, n_frames, batch_windows):
        n = min(batch_windows, n_frames - s)
        if method == "sliding":
            chunk = padded[:, s : s + n + window - 1]
            h = sliding_first_conv(chunk, model.enc1.weight, model.enc1.bias, n)
            parts.append(model.encode_hidden(h, "fft")[1])
        else:
            batch = padded[:, s : s + n + window - 1].unfold(1, window, 1).permute(1, 0, 2).contiguous()
            parts.append(model.encode(batch, method)[1])
    return _to_features(parts)


@torch.no_grad()
def encode_phase_naive(trained: TrainedPAE, take: np.ndarray, method: str = "direct") -> PhaseFeatures:
    """Reference: one batch-size-1 forward per frame on a sliced window (direct conv by default)."""
    model = trained.model.eval()
    window = trained.config.window
    padded = _padded_velocity(trained, take)
    n_frames = padded.shape[1] - window + 1
    parts = [model.encode(padded[None, :, c : c + window], method)[1] for c in range(n_frames)]
    return _to_features(parts)


# ---------------------------------------------------------------------------------------------
# Checkpoints


def state_for_checkpoint(trained: TrainedPAE) -> dict:
    """Plain dict (tensors, floats, str-keyed dicts) that torch.load(weights_only=True) can read back."""
    return model_state(trained)


def trained_from_checkpoint(d: dict) -> TrainedPAE:
    """Rebuild a TrainedPAE (eval mode) from state_for_checkpoint's dict."""
    config = PAEConfig.from_dict(d["config"])
    model = PeriodicAutoencoder(config)
    model.load_state_dict(d["state_dict"])
    model.eval()
    return TrainedPAE(
        model=model,
        mean=d["mean"].numpy().astype(np.float32),
        std=d["std"].numpy().astype(np.float32),
        config=config,
        history=list(d.get("history", [])),
        metrics=dict(d.get("metrics", {})),
    )


def _fit(data: TrainingSet, request: TrainRequest) -> Fitted:
    return fit_trained_model(PAEConfig, train_pae, state_for_checkpoint, data, request,
                             prepare=pose_training_inputs, extra_metrics=normalizer_metrics)


def _encode(trained: TrainedPAE, item: EncoderInput, config: dict) -> dict:
    return {"phase": encode_phase(trained, item.poses)}


PHASE_PAE = register(EncoderKind(
    name="phase_pae", group="phase", id_prefix="pae", config_type=PAEConfig, reads="poses", trains_on="poses",
    tables=("phase",), fit=_fit, load=lambda stored: trained_from_checkpoint(stored.state), encode=_encode,
    released=PAEConfig.released_options))


__all__ = [
    "PAEConfig",
    "PeriodicAutoencoder",
    "PhaseFeatures",
    "TrainedPAE",
    "encode_phase",
    "encode_phase_naive",
    "fft_parameters",
    "fit_normalizer",
    "same_conv1d",
    "sliding_first_conv",
    "state_for_checkpoint",
    "take_velocity",
    "train_pae",
    "trained_from_checkpoint",
    "velocity",
    "window_times",
]
