"""Gesture VQ-VAE inference: codes of takes, decoded frames, and code signatures.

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
Stored configs that lack these fields restore with the earlier behaviour (VQVAEConfig.LEGACY_DEFAULTS).
"""
from __future__ import annotations

import math

import numpy as np
import torch

from pipeline.contract import CODES_PER_WINDOW, FRAMES_PER_CODE, FRAMES_PER_WINDOW
from pipeline.encoders.gesture_vqvae.config import ENCODE_SCOPES, SIGNATURE_SPACES
from pipeline.encoders.gesture_vqvae.model import TrainedVQVAE, check_takes, model_device

SIGNATURE_REPEATS = CODES_PER_WINDOW
# Context kept on each side of an encoding chunk. A code's receptive field is about 400 frames
# (each stage's k=4 conv plus its dilated stack, 2*(1+3+9) steps, at that stage's frame spacing), i.e.
# about 200 either side, so 256 frames of context make chunked codes equal whole-take codes.
_HALO = 256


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
    takes = check_takes(takes, cfg.feature_dim)
    lengths = np.array([len(t) // FRAMES_PER_CODE * FRAMES_PER_CODE for t in takes], dtype=np.int64)
    offsets = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
    raw = np.concatenate([t[:n] for t, n in zip(takes, lengths)]) if takes else np.zeros((0, cfg.feature_dim))
    return torch.from_numpy(trained.normalise(raw)).to(model_device(trained.model)), lengths, offsets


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
    x = trained.model.decode(torch.from_numpy(c).to(model_device(trained.model))[None])[0]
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
    device = model_device(trained.model)
    codes = torch.arange(n, device=device)[:, None].expand(n, SIGNATURE_REPEATS)
    mean = trained.model.decode(codes).mean(1).cpu().numpy().astype(np.float32)
    # de-normalising is affine, so it commutes with the time average
    return trained.denormalise(mean) if space == "features" else mean


def signatures_as_features(trained: TrainedVQVAE, signatures: np.ndarray) -> np.ndarray:
    """Stored signatures (in the config's signature_space) as de-normalised rotation-matrix features."""
    sig = np.asarray(signatures, dtype=np.float32)
    return trained.denormalise(sig) if trained.config.signature_space == "normalised" else sig
