"""Training vq-wav2vec (Baevski, Schneider & Auli, ICLR 2020) with a Gumbel quantiser, in plain torch.

The trained network wraps the inference modules of `pipeline.encoders.vqwav2vec` under fairseq's
attribute names, so its `feature_extractor.*` and `vector_quantizer.*` weights are exactly the keys an
official checkpoint holds, and the units come out of the same `VqWav2Vec.forward` (argmax of the
`weight_proj` logits) an official checkpoint runs. Training adds, as fairseq's `Wav2VecModel`:

- Gumbel-softmax over the logits, hard with a straight-through gradient: the forward pass picks one code
  vector per group, the backward pass uses the softmax of (logits + Gumbel noise) / tau. tau is
  annealed linearly from 2 to 0.5 over the first 70 % of updates, then held (the paper, section 4.2;
  fairseq's code decays it by 0.999995 per update instead, which reaches 0.5 at 277k of 400k updates).
- the aggregator: causal convolutions (replication padding of k - 1 steps on the left), GroupNorm(1, C),
  the activation, and residual skips scaled by sqrt(residual_scale) (fairseq's `ConvAggegator`).
- one linear prediction per future step k = 0..K-1 (fairseq's ConvTranspose2d with a (1, K) kernel is
  exactly that), whose output at step t scores the quantised vector at t + offset + k. offset =
  ceil(receptive field / stride) = 3, so a target shares no sample with the features the context saw.
- the loss: fairseq's wav2vec criterion without `infonce` (the published vq-wav2vec recipe), binary
  cross-entropy of the true future vector against N negatives drawn uniformly from the same crop (never
  the target's own step), summed and divided by the number of positives; `loss="infonce"` uses the
  cross-entropy over the 1 + N candidates instead. The published Gumbel recipe has no extra loss; the
  optional `diversity_weight` adds wav2vec 2.0's codebook-diversity penalty (G*V - perplexity of the
  batch-mean softmax) / (G*V), and `confidence_weight` the mean per-frame softmax perplexity / (G*V),
  which stops that penalty being met by flat per-frame logits (then the Gumbel noise alone picks the
  codes and nothing is learnt). The small profile needs both to spread minutes of audio over the codebook.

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
import torch.nn.functional as F
from torch import nn

from pipeline.contract import AUDIO_GROUPS, UNITS_PER_GROUP
from pipeline.encoders.config import ModelConfig
from pipeline.encoders.registry import Fitted, TrainingSet, TrainRequest, fit_trained_model
from pipeline.encoders.unit_report import usage_and_perplexity
from pipeline.encoders.vqwav2vec import (
    DEFAULT_CONV_LAYERS,
    ConvFeatureExtractor,
    GumbelQuantizer,
    VqWav2Vec,
    VqWav2VecConfig,
    _activation,
    encode_units_vqwav2vec,
)

_USAGE_AUDIO_S = 600  # training audio encoded for the usage metrics (all of it up to ten minutes)


@dataclass(frozen=True)
class VqWav2VecTrainConfig(ModelConfig):
    """Model sizes and training settings of a Gumbel vq-wav2vec; defaults are the published (`paper`) ones."""

    channels: int = 512  # width of all 8 feature-extractor layers (kernels and strides are fixed)
    activation: str = "gelu"
    log_compression: bool = False  # the official vq-wav2vec.pt was trained without it
    vq_depth: int = 2
    proj_init_std: float = 1.0  # N(0, std) of a one-layer (vq_depth 1) logit projection; fairseq's is 1
    codebook_init: str = "uniform"  # fairseq's U[0, 1); "normal": N(0, 1), distinct directions from the start
    combine_groups: bool = True
    aggregator_layers: tuple[tuple[int, int, int], ...] = tuple((512, k, 1) for k in range(2, 14))
    residual_scale: float = 0.5
    prediction_steps: int = 8  # K (the paper; fairseq's README command uses 12)
    offset: int = 0  # 0: ceil(receptive field / stride), fairseq's offset "auto"
    n_negatives: int = 10
    loss: str = "bce"  # "bce" (wav2vec criterion, as published) or "infonce"
    diversity_weight: float = 0.0
    confidence_weight: float = 0.0  # weight of the mean per-frame softmax perplexity / (G*V): sharp codes per frame
    crop_samples: int = 150_000
    batch_size: int = 10
    steps: int = 400_000
    lr: float = 5e-3
    warmup_steps: int = 500
    warmup_init_lr: float = 1e-7
    min_lr: float = 1e-6
    temp_start: float = 2.0
    temp_end: float = 0.5
    temp_anneal_fraction: float = 0.7
    temp_decay: float = 0.0  # > 0: tau = max(temp_start * temp_decay ** update, temp_end), fairseq's (0.999995)
    clip_norm: float = 0.0  # 0: no clipping
    seed: int = 0

    def __post_init__(self) -> None:
        object.__setattr__(self, "aggregator_layers",
                           tuple(tuple(int(v) for v in layer) for layer in self.aggregator_layers))
        if self.channels < 1 or self.vq_depth < 1:
            raise ValueError(f"channels and vq_depth must be >= 1, got {self.channels}, {self.vq_depth}")
        if self.channels % AUDIO_GROUPS:
            raise ValueError(f"channels {self.channels} must split into {AUDIO_GROUPS} groups")
        if not self.aggregator_layers or any(len(layer) != 3 or min(layer) < 1 or layer[2] != 1
                                             for layer in self.aggregator_layers):
            raise ValueError(f"aggregator_layers must be (dim, kernel, 1) triples, got {self.aggregator_layers}")
        if self.codebook_init not in ("uniform", "normal"):
            raise ValueError(f"codebook_init must be 'uniform' or 'normal', got {self.codebook_init!r}")
        if self.loss not in ("bce", "infonce"):
            raise ValueError(f"loss must be 'bce' or 'infonce', got {self.loss!r}")
        if min(self.prediction_steps, self.n_negatives, self.batch_size, self.steps) < 1:
            raise ValueError("prediction_steps, n_negatives, batch_size and steps must be >= 1")
        if min(self.offset, self.warmup_steps, self.diversity_weight, self.confidence_weight, self.clip_norm) < 0:
            raise ValueError("offset, warmup_steps, diversity_weight, confidence_weight and clip_norm must be >= 0")
        if self.proj_init_std <= 0 or self.lr <= 0:
            raise ValueError(f"proj_init_std and lr must be > 0, got {self.proj_init_std}, {self.lr}")
        if not 0 < self.temp_end <= self.temp_start or not 0 < self.temp_anneal_fraction <= 1:
            raise ValueError("need 0 < temp_end <= temp_start and 0 < temp_anneal_fraction <= 1")
        if not 0 <= self.temp_decay < 1:
            raise ValueError(f"temp_decay must lie in [0, 1), got {self.temp_decay}")
        min_steps = self.model_config().receptive_field + self.stride * (self.step_offset + self.prediction_steps)
        if self.crop_samples < min_steps:
            raise ValueError(f"crop_samples {self.crop_samples} leaves no step to predict: need >= {min_steps}")

    @classmethod
    def paper(cls) -> VqWav2VecTrainConfig:
        """The published sizes: 512 channels, 12-layer aggregator, K = 8, 10 negatives, batch 10 x 150k samples."""
        return cls()

    @classmethod
    def small(cls) -> VqWav2VecTrainConfig:
        """CPU size for tests and the demo (~1 min on 2 cores): the same conv stack (stride 160, field 465).

        32 channels, a 4-layer aggregator, 700 updates of 8 one-second crops. At this budget the published
        recipe does not get going (measured on the demo corpus and BEAT: accuracy stays at chance, or the
        units collapse to a handful), so the small profile trains differently, each choice a knob of the
        config: a one-layer logit projection initialised N(0, 4) and a N(0, 1) codebook, so that codes
        depend on the input from the first update instead of on the Gumbel noise; log compression of the
        features (fairseq's wav2vec default), which steadies them from step to step; InfoNCE, which has no
        base-rate solution; and the diversity and confidence penalties, which keep the units spread over
        the codebook yet sharp per frame.
        """
        return cls(channels=32, log_compression=True, vq_depth=1, proj_init_std=4.0, codebook_init="normal",
                   aggregator_layers=tuple((32, k, 1) for k in range(2, 6)), loss="infonce",
                   diversity_weight=0.2, confidence_weight=0.2, crop_samples=16_000, batch_size=8, steps=700,
                   lr=5e-3, warmup_steps=50, min_lr=1e-5)

    @classmethod
    def released_options(cls, profile: str = "paper", steps: int | None = None) -> dict[str, Any]:
        """fairseq's README command for the Gumbel vq-wav2vec (what trained the vq-wav2vec.pt QPGesture loads):
        K = 12, 1000 warm-up updates from 1e-7 to a peak of 1e-5, cosine down to 1e-6, tau x0.999995 per
        update (the paper profile's GELU is fairseq's `--activation gelu` already). The small profile trains
        its own recipe (the published one does not learn at CPU sizes): nothing to set there."""
        if profile != "paper":
            return {}
        return {"prediction_steps": 12, "warmup_steps": 1000, "warmup_init_lr": 1e-7, "lr": 1e-5, "min_lr": 1e-6,
                "temp_decay": 0.999995}

    def model_config(self) -> VqWav2VecConfig:
        """The code-producing part as the inference module (and an official checkpoint's args) describe it."""
        return VqWav2VecConfig(
            conv_layers=tuple((self.channels, k, s) for _, k, s in DEFAULT_CONV_LAYERS),
            activation=self.activation, log_compression=self.log_compression, skip_connections=False,
            residual_scale=self.residual_scale, affine_group_norm=True, vq_type="gumbel",
            vq_vars=UNITS_PER_GROUP, vq_groups=AUDIO_GROUPS, vq_dim=0, vq_depth=self.vq_depth,
            combine_groups=self.combine_groups, normalize=False)

    @property
    def stride(self) -> int:
        """Samples between feature steps (160)."""
        return self.model_config().stride

    @property
    def step_offset(self) -> int:
        """Steps between the context and its first target: fairseq's offset, ceil(465 / 160) = 3 when 'auto'."""
        cfg = self.model_config()
        return self.offset or math.ceil(cfg.receptive_field / cfg.stride)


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


def sample_negatives(batch: int, steps: int, n_negatives: int, generator: torch.Generator,
                     device: torch.device | str = "cpu") -> torch.Tensor:
    """(B, N, T) step indices: for each target step u, N steps of the same crop drawn uniformly, never u."""
    if steps < 2:
        raise ValueError(f"need at least 2 steps to draw negatives, got {steps}")
    draw = torch.randint(0, steps - 1, (batch, n_negatives, steps), generator=generator).to(device)
    own = torch.arange(steps, device=device)
    return draw + (draw >= own).long()  # skip the target's own step: uniform over the other T - 1


def context_prediction_loss(predictions: torch.Tensor, targets: torch.Tensor, negatives: torch.Tensor,
                            offset: int, infonce: bool = False) -> tuple[torch.Tensor, torch.Tensor]:
    """wav2vec's loss and accuracy: predictions (B, C, T, K) from the context at t score target t + offset + k.

    targets (B, C, T) are the quantised vectors, negatives (B, N, T) the step indices that stand against
    the target at each step. BCE: per positive, -log s(pos) - sum_n log s(-neg_n); InfoNCE: the
    cross-entropy of the positive among the 1 + N. Both are summed and divided by the number of
    positives. Accuracy: the share of positives that score above all their negatives.
    """
    batch, dim, steps, k_steps = predictions.shape
    n_neg = negatives.shape[1]
    # (B, N, C, T): the vectors the negatives point at, gathered once for every prediction step
    index = negatives.unsqueeze(2).expand(batch, n_neg, dim, steps)
    negs = torch.gather(targets.unsqueeze(1).expand(batch, n_neg, dim, steps), 3, index)
    total = predictions.new_zeros(())
    correct = predictions.new_zeros(())
    count = 0
    for k in range(min(k_steps, steps - offset)):  # K <= 12 prediction heads, each over all steps at once
        shift = offset + k
        pred = predictions[:, :, : steps - shift, k]
        pos = (pred * targets[:, :, shift:]).sum(1)  # (B, T')
        neg = torch.einsum("bct,bnct->bnt", pred, negs[..., shift:])  # (B, N, T')
        if infonce:
            total = total + (torch.logsumexp(torch.cat([pos.unsqueeze(1), neg], 1), 1) - pos).sum()
        else:
            total = total + F.softplus(-pos).sum() + F.softplus(neg).sum()
        correct = correct + (pos > neg.max(1).values).sum()
        count += pos.numel()
    if count == 0:
        raise ValueError(f"{steps} steps leave nothing to predict at offset {offset}")
    return total / count, correct / count


class ConvAggregator(nn.Module):
    """fairseq's ConvAggegator: causal (dim, k, 1) convolutions with GroupNorm and scaled residual skips."""

    def __init__(self, layers: tuple[tuple[int, int, int], ...], in_dim: int, activation: str,
                 residual_scale: float):
        super().__init__()
        self.conv_layers = nn.Sequential()
        self.residual_proj = nn.ModuleList()
        for dim, kernel, _ in layers:
            # index layout (0 pad, 1 conv, 2 dropout, 3 norm, 4 act) is fairseq's, so keys match its checkpoints
            self.conv_layers.append(nn.Sequential(
                nn.ReplicationPad1d((kernel - 1, 0)), nn.Conv1d(in_dim, dim, kernel), nn.Dropout(p=0.0),
                nn.GroupNorm(1, dim), _activation(activation)))
            self.residual_proj.append(nn.Conv1d(in_dim, dim, 1, bias=False) if in_dim != dim else nn.Identity())
            in_dim = dim
        self.residual_scale = math.sqrt(residual_scale)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        """(B, C_in, T) -> (B, C_out, T); the output at t sees steps <= t only."""
        for conv, proj in zip(self.conv_layers, self.residual_proj):
            x = (conv(x) + proj(x)) * self.residual_scale
        return x


class StepPredictions(nn.Module):
    """fairseq's Wav2VecPredictionsModel head: one linear map per future step, as a (1, K) transposed conv."""

    def __init__(self, in_dim: int, out_dim: int, steps: int):
        super().__init__()
        self.project_to_steps = nn.ConvTranspose2d(in_dim, out_dim, (1, steps))

    def forward(self, context: torch.Tensor) -> torch.Tensor:
        """(B, C_agg, T) context -> (B, C, T, K) predictions."""
        return self.project_to_steps(context.unsqueeze(-1))


@dataclass
class QuantizerStats:
    """What one quantised batch says about code use (fairseq's code and prob perplexities)."""

    code_perplexity: torch.Tensor  # sum over groups of exp(entropy) of the batch's hard code counts
    prob_perplexity: torch.Tensor  # the same of the batch-mean softmax (differentiable)
    frame_perplexity: torch.Tensor  # mean over frames of the sum over groups of each frame's softmax perplexity


class VqWav2VecTrainer(nn.Module):
    """The full training network; `feature_extractor` and `vector_quantizer` are the inference modules."""

    def __init__(self, config: VqWav2VecTrainConfig):
        super().__init__()
        self.config = config
        model_cfg = config.model_config()
        self.feature_extractor = ConvFeatureExtractor(model_cfg)
        self.vector_quantizer = GumbelQuantizer(model_cfg)
        agg_dim = config.aggregator_layers[-1][0]
        self.feature_aggregator = ConvAggregator(config.aggregator_layers, model_cfg.quantized_dim,
                                                 config.activation, config.residual_scale)
        self.wav2vec_predictions = StepPredictions(agg_dim, model_cfg.quantized_dim, config.prediction_steps)
        # fairseq's initialisation: codebook U[0, 1) (or N(0, 1)); a one-layer projection N(0, std) with zero
        # bias, whose logits start large enough that the argmax already depends on the input
        if config.codebook_init == "normal":
            nn.init.normal_(self.vector_quantizer.vars)
        else:
            nn.init.uniform_(self.vector_quantizer.vars)
        if config.vq_depth == 1:
            nn.init.normal_(self.vector_quantizer.weight_proj.weight, mean=0.0, std=config.proj_init_std)
            nn.init.zeros_(self.vector_quantizer.weight_proj.bias)

    def quantize(self, features: torch.Tensor, temperature: float,
                 generator: torch.Generator | None) -> tuple[torch.Tensor, torch.Tensor, QuantizerStats]:
        """(B, C, T) features -> quantised (B, D, T), indices (B, T, G); Gumbel-sampled when a generator is given."""
        logits = self.vector_quantizer.logits(features).float()  # (B, T, G, V)
        if generator is not None:
            # Gumbel noise from our own generator (F.gumbel_softmax would draw from the global one)
            uniform = torch.rand(logits.shape, generator=generator).to(logits.device)
            exponential = (-torch.log(uniform.clamp_min(1e-10))).clamp_min(1e-10)
            noise = -torch.log(exponential)
            soft = torch.softmax((logits + noise) / temperature, dim=-1)
            index = soft.argmax(-1)
            hard = F.one_hot(index, soft.shape[-1]).to(soft.dtype)
            onehot = hard - soft.detach() + soft  # straight through: hard forward, soft gradient
        else:
            index = logits.argmax(-1)
            onehot = F.one_hot(index, logits.shape[-1]).to(logits.dtype)
        quantized = torch.einsum("btgv,gvd->btgd", onehot, self.vector_quantizer.codebook())
        quantized = quantized.reshape(*quantized.shape[:2], -1).transpose(1, 2)
        counts = F.one_hot(index, logits.shape[-1]).flatten(0, 1).float().mean(0)  # (G, V)
        probs = torch.softmax(logits, dim=-1)  # (B, T, G, V), without noise or temperature, as fairseq logs it
        frame_ppl = torch.exp(-(probs * torch.log(probs + 1e-7)).sum(-1)).sum(-1).mean()
        stats = QuantizerStats(_perplexity(counts), _perplexity(probs.flatten(0, 1).mean(0)), frame_ppl)
        return quantized, index, stats

    def loss(self, wav: torch.Tensor, temperature: float, generator: torch.Generator) -> dict[str, torch.Tensor]:
        """The training loss of a (B, L) batch of crops, and what to log of it."""
        features = self.feature_extractor(wav)
        quantized, _, stats = self.quantize(features, temperature, generator)
        context = self.feature_aggregator(quantized)
        predictions = self.wav2vec_predictions(context)
        batch, _, steps = quantized.shape
        negatives = sample_negatives(batch, steps, self.config.n_negatives, generator, wav.device)
        cpc, accuracy = context_prediction_loss(predictions, quantized, negatives, self.config.step_offset,
                                                infonce=self.config.loss == "infonce")
        n_vars = AUDIO_GROUPS * UNITS_PER_GROUP
        diversity = (n_vars - stats.prob_perplexity) / n_vars
        total = (cpc + self.config.diversity_weight * diversity
                 + self.config.confidence_weight * stats.frame_perplexity / n_vars)
        return {"loss": total, "cpc_loss": cpc, "accuracy": accuracy, "diversity": diversity,
                "code_perplexity": stats.code_perplexity}

    def inference_model(self) -> VqWav2Vec:
        """The code-producing part as a CPU `VqWav2Vec` in eval mode, sharing nothing with this trainer."""
        model = VqWav2Vec(self.config.model_config())
        state = {k: v.detach().cpu().clone() for k, v in self.state_dict().items()
                 if k.startswith(("feature_extractor.", "vector_quantizer."))}
        model.load_state_dict(state)  # strict: the keys are exactly the inference model's
        return model.eval()


def _perplexity(probs: torch.Tensor) -> torch.Tensor:
    """Sum over groups of exp(entropy) of (G, V) distributions."""
    return torch.exp(-(probs * torch.log(probs + 1e-7)).sum(-1)).sum()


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
