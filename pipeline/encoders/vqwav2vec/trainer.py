"""The vq-wav2vec training network (Baevski, Schneider & Auli, ICLR 2020) with a Gumbel quantiser, in plain torch.

The network wraps the inference modules of `pipeline.encoders.vqwav2vec.model` under fairseq's attribute
names, so its `feature_extractor.*` and `vector_quantizer.*` weights are exactly the keys an official
checkpoint holds, and the units come out of the same `VqWav2Vec.forward` (argmax of the `weight_proj`
logits) an official checkpoint runs. Training adds, as fairseq's `Wav2VecModel`:

- Gumbel-softmax over the logits, hard with a straight-through gradient: the forward pass picks one code
  vector per group, the backward pass uses the softmax of (logits + Gumbel noise) / tau (tau's schedule:
  `train.gumbel_temperature`).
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
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn

from pipeline.contract import AUDIO_GROUPS, UNITS_PER_GROUP
from pipeline.encoders.vqwav2vec.config import VqWav2VecTrainConfig
from pipeline.encoders.vqwav2vec.model import ConvFeatureExtractor, GumbelQuantizer, VqWav2Vec, activation_layer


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
                nn.GroupNorm(1, dim), activation_layer(activation)))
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
