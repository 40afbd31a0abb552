"""vq-wav2vec (Baevski et al. 2020) in plain torch: the two parts that produce the discrete codes.

Only the convolutional feature extractor and the vector quantiser (gumbel or k-means) are built.
fairseq's own recipe for codes (`examples/wav2vec/vq-wav2vec_featurize.py`, README "Example usage")
quantises the feature extractor output directly - `z = model.feature_extractor(wav); _, idx =
model.vector_quantizer.forward_idx(z)` - so the feature aggregator and the CPC prediction heads are
never run and their weights are ignored on load (`checkpoint.load_vqwav2vec`).

Architecture, as in fairseq's `ConvFeatureExtractionModel`: every conv layer is
`Sequential(Conv1d(bias=False), Dropout, GroupNorm(1, C), activation)`; GroupNorm with one
group normalises over all channels and the whole chunk, which is why codes depend on how the
audio is cut into windows. Optional residual skips (`skip_connections_feat`, scaled by
sqrt(residual_scale)) join layers of equal width, and `log_compression` ends with log(|x|+1).
The default (512,10,5),(512,8,4),(512,4,2)x3,(512,1,1)x3 stack has receptive field 465 and
stride 160, so a 4 s window of 16 kHz audio gives 398 steps.

Quantisers at inference: gumbel -> per group, the argmax of the `weight_proj` logits (no
gumbel noise in eval); k-means -> per group, the nearest `embedding` row to the grouped
`projection` output (Conv1d k=1 + GroupNorm(groups, C)).
"""
from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import torch
import torch.nn.functional as F
from torch import nn

from pipeline.encoders.vqwav2vec.config import VqWav2VecConfig

STATE_FORMAT = "gesturedb.vqwav2vec"
STATE_VERSION = 1


def activation_layer(name: str) -> nn.Module:
    """fairseq's nn.ReLU / exact-erf nn.GELU."""
    return nn.GELU() if name == "gelu" else nn.ReLU()


class ConvFeatureExtractor(nn.Module):
    """fairseq's ConvFeatureExtractionModel: raw (B, L) audio -> (B, C, T) features."""

    def __init__(self, config: VqWav2VecConfig):
        super().__init__()
        self.conv_layers = nn.ModuleList()
        in_dim = 1
        for dim, kernel, stride in config.conv_layers:
            # index layout (0 conv, 1 dropout, 2 norm, 3 act) fixes the state-dict key names
            self.conv_layers.append(nn.Sequential(
                nn.Conv1d(in_dim, dim, kernel, stride=stride, bias=False),
                nn.Dropout(p=0.0),
                nn.GroupNorm(1, dim, affine=config.affine_group_norm),
                activation_layer(config.activation),
            ))
            in_dim = dim
        self.log_compression = config.log_compression
        self.skip_connections = config.skip_connections
        self.residual_scale = math.sqrt(config.residual_scale)

    def forward(self, wav: torch.Tensor) -> torch.Tensor:
        """(B, L) float audio -> (B, C, T) features."""
        x = wav.unsqueeze(1)
        for layer in self.conv_layers:
            residual = x
            x = layer(x)
            if self.skip_connections and x.size(1) == residual.size(1):
                # subsample the residual to the strided length, as fairseq does
                residual = residual[..., :: residual.size(2) // x.size(2)][..., : x.size(2)]
                x = (x + residual) * self.residual_scale
        if self.log_compression:
            x = x.abs().add(1.0).log()  # same op order as fairseq, not log1p, to match it bit for bit
        return x


class GumbelQuantizer(nn.Module):
    """fairseq's GumbelVectorQuantizer at inference: per-group argmax of the projected logits."""

    def __init__(self, config: VqWav2VecConfig):
        super().__init__()
        dim, groups, n_vars = config.embed_dim, config.vq_groups, config.vq_vars
        self.groups, self.num_vars = groups, n_vars
        var_groups = 1 if config.combine_groups else groups
        # the code vectors; indices never need them, but they are the model's codebook
        self.vars = nn.Parameter(torch.zeros(1, var_groups * n_vars, config.quantized_dim // groups))
        if config.vq_depth > 1:
            inner = dim * 2  # fairseq's weight_proj_factor for wav2vec
            blocks = [nn.Sequential(nn.Linear(dim if i == 0 else inner, inner), activation_layer(config.activation))
                      for i in range(config.vq_depth - 1)]
            self.weight_proj = nn.Sequential(*blocks, nn.Linear(inner, groups * n_vars))
        else:
            self.weight_proj = nn.Linear(dim, groups * n_vars)

    def logits(self, features: torch.Tensor) -> torch.Tensor:
        """(B, C, T) features -> (B, T, groups, vars) logits of the code choice (training samples from them)."""
        logits = self.weight_proj(features.transpose(1, 2))
        return logits.reshape(*logits.shape[:2], self.groups, self.num_vars)

    def codebook(self) -> torch.Tensor:
        """(groups, vars, dim/groups) code vectors; with combine_groups every group shares one set."""
        var_groups = self.vars.shape[1] // self.num_vars
        book = self.vars.reshape(var_groups, self.num_vars, -1)
        return book.expand(self.groups, -1, -1) if var_groups == 1 else book

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """(B, C, T) features -> (B, T, groups) long indices."""
        return self.logits(features).argmax(dim=-1)


class KmeansQuantizer(nn.Module):
    """fairseq's KmeansVectorQuantizer at inference: per-group nearest embedding of the projection."""

    def __init__(self, config: VqWav2VecConfig):
        super().__init__()
        dim, groups = config.embed_dim, config.vq_groups
        self.groups, self.num_vars, self.var_dim = groups, config.vq_vars, config.quantized_dim // groups
        self.embedding = nn.Parameter(torch.zeros(config.vq_vars, 1 if config.combine_groups else groups,
                                                  self.var_dim))
        self.projection = nn.Sequential(
            nn.Conv1d(dim, dim, kernel_size=1, groups=groups, bias=False),
            nn.GroupNorm(groups, dim),
        )

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        """(B, C, T) features -> (B, T, groups) long indices."""
        batch, _, steps = features.shape
        ze = self.projection(features).reshape(batch, self.groups, self.var_dim, steps)
        ze = ze.permute(1, 0, 3, 2).reshape(self.groups, batch * steps, self.var_dim)
        codebook = self.embedding.expand(self.num_vars, self.groups, self.var_dim).transpose(0, 1)
        # explicit differences, like fairseq's norm(ze - e), so near-ties resolve the same way
        dist = torch.cdist(ze, codebook.contiguous(), compute_mode="donot_use_mm_for_euclid_dist")
        return dist.argmin(dim=-1).reshape(self.groups, batch, steps).permute(1, 2, 0)


class VqWav2Vec(nn.Module):
    """Feature extractor + vector quantiser of vq-wav2vec; state-dict keys match fairseq's."""

    def __init__(self, config: VqWav2VecConfig | None = None):
        super().__init__()
        self.config = config or VqWav2VecConfig()
        self.feature_extractor = ConvFeatureExtractor(self.config)
        quantizer = GumbelQuantizer if self.config.vq_type == "gumbel" else KmeansQuantizer
        self.vector_quantizer = quantizer(self.config)

    @property
    def kind(self) -> str:
        """'gumbel' or 'kmeans': which quantiser the checkpoint trained."""
        return self.config.vq_type

    def features(self, wav: torch.Tensor) -> torch.Tensor:
        """(B, L) 16 kHz audio -> (B, C, T) continuous features (layer-normed first if the model says so)."""
        if self.config.normalize:
            # fairseq's `normalize` task option: zero mean / unit variance over each chunk
            wav = F.layer_norm(wav, wav.shape[-1:])
        return self.feature_extractor(wav)

    def forward(self, wav: torch.Tensor) -> torch.Tensor:
        """(B, L) 16 kHz audio -> (B, T, groups) long code indices."""
        return self.vector_quantizer(self.features(wav))

    def to_state(self) -> dict[str, Any]:
        """Config dict + state dict: a file torch.load(weights_only=True) reads and load_vqwav2vec accepts."""
        return {"format": STATE_FORMAT, "version": STATE_VERSION, "config": self.config.to_dict(),
                "model": {k: v.detach().clone() for k, v in self.state_dict().items()}}

    @classmethod
    def from_state(cls, state: Mapping[str, Any]) -> VqWav2Vec:
        """Rebuild from `to_state` output."""
        if state.get("format") != STATE_FORMAT or state.get("version") != STATE_VERSION:
            raise ValueError(f"not a {STATE_FORMAT} v{STATE_VERSION} state: "
                             f"format={state.get('format')!r} version={state.get('version')!r}")
        model = cls(VqWav2VecConfig.from_dict(state["config"]))
        model.load_state_dict(state["model"])
        return model.eval()
