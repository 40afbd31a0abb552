"""Training vq-wav2vec on the split's audio: tau and learning-rate schedules, random crops, the loop, and
the registry's fit (the network and its loss: `pipeline.encoders.vqwav2vec.trainer`).

tau is annealed linearly from 2 to 0.5 over the first 70 % of updates, then held (the paper, section 4.2;
fairseq's code decays it by 0.999995 per update instead, which reaches 0.5 at 277k of 400k updates).
The `paper` profile is the published model and recipe (for a GPU: 512 channels, 400k updates); `small`
trains in about a minute on two CPU cores (its docstring says how and why it departs from the recipe).
"""
from __future__ import annotations

import math
import time
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import torch
from torch import nn

from pipeline.contract import AUDIO_GROUPS, UNITS_PER_GROUP
from pipeline.encoders.registry import Fitted, TrainingSet, TrainRequest, fit_trained_model
from pipeline.encoders.unit_report import usage_and_perplexity
from pipeline.encoders.vqwav2vec.config import VqWav2VecTrainConfig
from pipeline.encoders.vqwav2vec.encode import encode_units_vqwav2vec
from pipeline.encoders.vqwav2vec.model import VqWav2Vec
from pipeline.encoders.vqwav2vec.trainer import VqWav2VecTrainer

_USAGE_AUDIO_S = 600  # training audio encoded for the usage metrics (all of it up to ten minutes)


def gumbel_temperature(step: int, total_steps: int, config: VqWav2VecTrainConfig) -> float:
    """tau at an update: linear from temp_start to temp_end over the first temp_anneal_fraction, then held;
    with temp_decay, fairseq's max(temp_start * temp_decay ** step, temp_end)."""
    if config.temp_decay > 0:
        return max(config.temp_start * config.temp_decay ** step, config.temp_end)
    anneal = max(1.0, config.temp_anneal_fraction * total_steps)
    frac = min(1.0, step / anneal)
    return config.temp_start + frac * (config.temp_end - config.temp_start)


def learning_rate(step: int, total_steps: int, config: VqWav2VecTrainConfig) -> float:
    """Linear warm-up from warmup_init_lr to lr, then a cosine down to min_lr at the last update."""
    if step < config.warmup_steps:
        return config.warmup_init_lr + (config.lr - config.warmup_init_lr) * step / config.warmup_steps
    span = max(1, total_steps - config.warmup_steps)
    progress = min(1.0, (step - config.warmup_steps) / span)
    return config.min_lr + 0.5 * (config.lr - config.min_lr) * (1.0 + math.cos(math.pi * progress))


class CropSampler:
    """Random fixed-length crops of a set of clips, drawn in one gather per batch."""

    def __init__(self, clips: list[np.ndarray], crop: int):
        lengths = np.array([len(c) for c in clips], dtype=np.int64)
        if not len(clips) or lengths.max() < crop:
            longest = int(lengths.max()) if len(clips) else 0
            raise ValueError(f"vq-wav2vec training needs a clip of at least {crop} samples "
                             f"({crop / 16000:.1f} s) for its crops; the longest training clip has {longest}")
        keep = lengths >= crop  # shorter clips cannot hold a crop (with 4 s crops: takes under 4 s)
        self.audio = np.concatenate([np.asarray(c, dtype=np.float32) for c, k in zip(clips, keep) if k])
        self.starts = np.concatenate([[0], np.cumsum(lengths[keep])[:-1]])
        self.room = lengths[keep] - crop + 1  # start positions per clip
        self.cumulative = np.cumsum(self.room)
        self.crop = crop
        self.n_samples = int(lengths[keep].sum())

    def sample(self, batch: int, generator: torch.Generator) -> torch.Tensor:
        """(batch, crop) float32: every start position of every clip equally likely."""
        pick = torch.randint(0, int(self.cumulative[-1]), (batch,), generator=generator).numpy()
        clip = np.searchsorted(self.cumulative, pick, side="right")
        within = pick - (self.cumulative[clip] - self.room[clip])
        index = (self.starts[clip] + within)[:, None] + np.arange(self.crop)
        return torch.from_numpy(self.audio[index])


@dataclass
class TrainedVqWav2Vec:
    """A trained model: its inference part, the config it was trained with, the loss curve and metrics."""

    model: VqWav2Vec
    config: VqWav2VecTrainConfig
    history: dict[str, list[float]] = field(default_factory=dict)
    metrics: dict[str, Any] = field(default_factory=dict)


def _device(requested: str | None) -> torch.device:
    if requested is not None:
        return torch.device(requested)
    return torch.device("cuda" if torch.cuda.is_available() else "cpu")


def train_vqwav2vec(clips: list[np.ndarray], config: VqWav2VecTrainConfig | None = None,
                    device: str | None = None) -> TrainedVqWav2Vec:
    """Train on random crops of 16 kHz mono clips; seeded, and deterministic on CPU. CUDA when available."""
    config = config or VqWav2VecTrainConfig.small()
    sampler = CropSampler(clips, config.crop_samples)
    dev = _device(device)
    torch.manual_seed(config.seed)  # the weights' initialisation
    trainer = VqWav2VecTrainer(config).to(dev).train()
    generator = torch.Generator().manual_seed(config.seed)  # crops, Gumbel noise and negatives
    optimizer = torch.optim.Adam(trainer.parameters(), lr=config.lr, betas=(0.9, 0.999), eps=1e-8)
    history: dict[str, list[float]] = {"loss": [], "cpc_loss": [], "accuracy": [], "code_perplexity": []}
    temperature = config.temp_start
    t0 = time.perf_counter()
    for step in range(config.steps):
        temperature = gumbel_temperature(step, config.steps, config)
        for group in optimizer.param_groups:
            group["lr"] = learning_rate(step, config.steps, config)
        wav = sampler.sample(config.batch_size, generator).to(dev)
        out = trainer.loss(wav, temperature, generator)
        optimizer.zero_grad(set_to_none=True)
        out["loss"].backward()
        if config.clip_norm > 0:
            nn.utils.clip_grad_norm_(trainer.parameters(), config.clip_norm)
        optimizer.step()
        for key, series in history.items():
            series.append(float(out[key].detach()))
    seconds = time.perf_counter() - t0
    model = trainer.inference_model()
    metrics = {"steps": config.steps, "device": dev.type, "loop_seconds": round(seconds, 2),
               "temperature_end": round(temperature, 4), "train_audio_s": round(sampler.n_samples / 16000, 1),
               "last_accuracy": float(np.mean(history["accuracy"][-10:])),
               **unit_usage_metrics(model, clips)}
    return TrainedVqWav2Vec(model, config, history, metrics)


def unit_usage_metrics(model: VqWav2Vec, clips: list[np.ndarray]) -> dict[str, float]:
    """Used units and perplexity per group over (up to ten minutes of) the training audio, via encode."""
    units, seconds = [], 0.0
    for clip in clips:
        if seconds >= _USAGE_AUDIO_S:
            break
        units.append(encode_units_vqwav2vec(model, clip).reshape(-1, AUDIO_GROUPS))
        seconds += len(clip) / 16000
    codes = np.concatenate(units)
    out: dict[str, float] = {}
    for g in range(AUDIO_GROUPS):
        used, perplexity = usage_and_perplexity(codes[:, g], UNITS_PER_GROUP)
        out[f"units_used_g{g}"], out[f"perplexity_g{g}"] = used, round(perplexity, 2)
    return out


def state_for_checkpoint(trained: TrainedVqWav2Vec) -> dict[str, Any]:
    """The stored state: the inference model's `to_state()`, which `load_vqwav2vec` and `from_state` read."""
    return trained.model.to_state()


def fit_vqwav2vec(data: TrainingSet, request: TrainRequest) -> Fitted:
    """The registry's fit: train at the request's profile; the id hashes the weights and the training data."""
    fitted = fit_trained_model(VqWav2VecTrainConfig, train_vqwav2vec, state_for_checkpoint, data, request)
    return replace(fitted, model=fitted.model.model, n_codes=UNITS_PER_GROUP, profile=request.profile)
