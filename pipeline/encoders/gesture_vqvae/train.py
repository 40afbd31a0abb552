"""Training the gesture VQ-VAE on 135-d rotation-matrix takes: windows, the training loop, final metrics."""
from __future__ import annotations

import logging
import time
from collections.abc import Callable

import numpy as np
import torch

from pipeline.contract import POSE_DIM
from pipeline.encoders.gesture_vqvae.config import VQVAEConfig
from pipeline.encoders.gesture_vqvae.encode import encode_takes
from pipeline.encoders.gesture_vqvae.model import GestureVQVAE, TrainedVQVAE, check_takes
from pipeline.encoders.normalizer import fit_normalizer
from pipeline.encoders.released import training_length, with_mirrors

_LOSS_KEYS = ("loss", "recon", "commit", "vel", "acc", "perplexity", "restarts")

logger = logging.getLogger(__name__)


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
    takes = check_takes(takes, np.asarray(takes[0]).shape[-1] if len(takes) else POSE_DIM)
    dim = takes[0].shape[1] if takes else POSE_DIM
    starts = _window_starts(np.array([len(t) for t in takes], dtype=np.int64), window, stride)
    if len(starts) == 0:
        return np.zeros((0, window, dim), dtype=np.float32)
    frames = np.concatenate(takes)
    return frames[starts[:, None] + np.arange(window)]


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
    takes = check_takes(takes, config.feature_dim)
    mean, std = fit_normalizer(check_takes(normalizer_takes, config.feature_dim) if normalizer_takes is not None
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
