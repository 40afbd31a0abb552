"""Training the phase PAE on raw rotation-matrix takes: velocity windows, the loop and its loss."""
from __future__ import annotations

import numpy as np
import torch
import torch.nn.functional as F

from pipeline.encoders.normalizer import fit_normalizer
from pipeline.encoders.phase_pae.config import PAEConfig
from pipeline.encoders.phase_pae.model import PeriodicAutoencoder, TrainedPAE, check_take, take_velocity
from pipeline.encoders.released import training_length, with_mirrors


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
    takes = [check_take(t, config.feature_dim) for t in takes]
    mean, std = fit_normalizer([check_take(t, config.feature_dim) for t in normalizer_takes]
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
