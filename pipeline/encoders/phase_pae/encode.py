"""Phase PAE inference: per-frame phase features of a take from the window centred on each frame.

encode_phase by default shares the first (135-channel) conv between the overlapping windows of a take
(sliding_first_conv) and runs the rest with "fft"; encode_phase_naive uses "direct" at batch size 1, so
it also checks both fast routes. encode_phase pads the velocity sequence (the model's input) by edge
replication: T // 2 frames before and T - 1 - T // 2 after, so the window of frame c covers frames
c - T//2 .. c + T-1-T//2 and frame c sits at window index T // 2. The time axis t is centred on the
window, so for even T frame c is at t = +0.5 / fps: the reported phase is that of the window centre.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
import torch.nn.functional as F

from pipeline.encoders.phase_pae.model import TrainedPAE, check_take, take_velocity

ENCODE_METHODS = ("sliding", "fft", "direct")


@dataclass
class PhaseFeatures:
    """Per-frame PAE parameters, each (F, n_channels) float32; phase in cycles, in (-0.5, 0.5]."""

    phase: np.ndarray
    frequency: np.ndarray
    amplitude: np.ndarray
    offset: np.ndarray


def _padded_velocity(trained: TrainedPAE, take: np.ndarray) -> torch.Tensor:
    """(D, F + T - 1): velocity edge-padded so frame c's window is columns c .. c + T - 1."""
    cfg = trained.config
    v = take_velocity(check_take(take, cfg.feature_dim), trained.mean, trained.std)
    left = cfg.window // 2
    right = cfg.window - 1 - left
    return F.pad(v[None], (left, right), mode="replicate")[0]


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
