"""The DeepPhase periodic autoencoder (PAE) network, its velocity input, and the trained model's checkpoint state.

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
written before the field existed restore as that variant (PAEConfig.LEGACY_DEFAULTS).

Choices the brief left open:
- "same" padding with an even kernel: PyTorch's rule, i.e. (K - 1) // 2 zeros on the left and the
  rest on the right (119 / 120 for K = 240), so every conv keeps the time length.
- The weights are ordinary Conv1d weights; the convolution itself is computed directly
  (F.conv1d, "direct") or through zero-padded FFTs ("fft", O(T log T) instead of O(T K) per
  channel pair). Training uses "fft".
- Velocity: v[t] = x[t] - x[t-1] for t >= 1, and v[0] = v[1] (0 for a one-frame take), so the
  first frame does not get a spurious zero-velocity sample.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from pipeline.encoders.model_state import model_state
from pipeline.encoders.phase_pae.config import TIME_AXES, PAEConfig

# Keeps the power-weighted mean frequency and sqrt finite (and differentiable) for a flat latent.
_POWER_EPS = 1e-12
CONV_METHODS = ("fft", "direct")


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


def check_take(take: np.ndarray, feature_dim: int) -> np.ndarray:
    """The take as an array; ValueError unless it is (frames >= 1, feature_dim)."""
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


@dataclass
class TrainedPAE:
    """A trained model (eval mode) with the normaliser it was trained with."""

    model: PeriodicAutoencoder
    mean: np.ndarray
    std: np.ndarray
    config: PAEConfig
    history: list[float] = field(default_factory=list)
    metrics: dict[str, float] = field(default_factory=dict)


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
