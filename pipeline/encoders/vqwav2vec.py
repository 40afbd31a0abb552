"""vq-wav2vec (Baevski et al. 2020) unit indices in plain torch, loading fairseq checkpoints without fairseq.

Only the two parts that produce the discrete codes are built: the convolutional feature
extractor and the vector quantiser (gumbel or k-means). fairseq's own recipe for codes
(`examples/wav2vec/vq-wav2vec_featurize.py`, README "Example usage") quantises the feature
extractor output directly - `z = model.feature_extractor(wav); _, idx =
model.vector_quantizer.forward_idx(z)` - so the feature aggregator and the CPC prediction
heads are never run and their weights are ignored on load.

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

import argparse
import ast
import io
import math
import os
import pickle
import re
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import torch
import torch.nn.functional as F
from torch import nn

from pipeline.contract import AUDIO_GROUPS, UNITS_PER_GROUP
from pipeline.encoders.audio_windows import split_windows
from pipeline.encoders.config import ModelConfig
from pipeline.encoders.registry import (
    CHECKPOINT_FORMAT,
    EncoderInput,
    EncoderKind,
    Fitted,
    StoredEncoder,
    TrainingSet,
    TrainRequest,
    register,
    unpack_checkpoint,
)
from pipeline.errors import InputError
from pipeline.formats.sources import sha256_file

DEFAULT_CONV_LAYERS: tuple[tuple[int, int, int], ...] = (
    (512, 10, 5), (512, 8, 4), (512, 4, 2), (512, 4, 2), (512, 4, 2), (512, 1, 1), (512, 1, 1), (512, 1, 1))
_STATE_FORMAT = "gesturedb.vqwav2vec"
_STATE_VERSION = 1
_BATCH_WINDOWS = 8  # 4 s windows per forward pass: ~250 MB of activations at the first conv

# Defaults fairseq filled in for settings an old checkpoint's args lacked. Old argparse-era
# checkpoints (the official vq-wav2vec ones) got them from `base_wav2vec_architecture`;
# newer `cfg` checkpoints from the `Wav2VecConfig` dataclass, whose defaults differ.
_ARGPARSE_DEFAULTS: dict[str, Any] = {
    "conv_feature_layers": "[(512, 10, 5)] + [(512, 8, 4)] + [(512, 4, 2)] * 3",
    "activation": "relu", "log_compression": False, "skip_connections_feat": False,
    "residual_scale": 0.5, "non_affine_group_norm": False, "vq_type": "none", "vq_vars": 320,
    "vq_groups": 2, "vq_dim": 0, "vq_depth": 1, "combine_groups": False, "normalize": False,
}
_DATACLASS_DEFAULTS: dict[str, Any] = {
    **_ARGPARSE_DEFAULTS,
    "conv_feature_layers": str(list(DEFAULT_CONV_LAYERS)), "log_compression": True,
}

_TRUST_HINT = (
    "It holds pickled Python objects besides tensors ({reason}); the official fairseq "
    "vq-wav2vec.pt / vq-wav2vec_kmeans.pt keep their training options as an argparse.Namespace, "
    "for instance. torch.load(weights_only=True) refuses such files because unpickling can run "
    "arbitrary code. If you trust where this file came from, pass --trust-checkpoint "
    "(load_vqwav2vec(..., trust_checkpoint=True)); it is then read with a restricted unpickler "
    "that allows only tensors, containers, argparse.Namespace and numpy scalars, and turns "
    "fairseq/omegaconf objects into inert placeholders."
)


class CheckpointError(InputError):
    """A vq-wav2vec checkpoint that cannot be read or does not match the architecture it claims."""

    stage = "vqwav2vec"


def _receptive_field(layers: tuple[tuple[int, int, int], ...]) -> tuple[int, int]:
    """(receptive field, stride) in samples of a stack of (dim, kernel, stride) convolutions."""
    field, jump = 1, 1
    for _, kernel, stride in layers:
        field += (kernel - 1) * jump
        jump *= stride
    return field, jump


@dataclass(frozen=True)
class VqWav2VecConfig(ModelConfig):
    """What the code-producing part of a vq-wav2vec model looks like; defaults = the official vq-wav2vec.pt."""

    conv_layers: tuple[tuple[int, int, int], ...] = DEFAULT_CONV_LAYERS
    activation: str = "gelu"
    log_compression: bool = False
    skip_connections: bool = False
    residual_scale: float = 0.5
    affine_group_norm: bool = True
    vq_type: str = "gumbel"
    vq_vars: int = UNITS_PER_GROUP
    vq_groups: int = AUDIO_GROUPS
    vq_dim: int = 0  # 0 means the feature width, as in fairseq
    vq_depth: int = 2
    combine_groups: bool = True
    normalize: bool = False

    def __post_init__(self) -> None:
        object.__setattr__(self, "conv_layers", tuple(tuple(int(v) for v in layer) for layer in self.conv_layers))
        if not self.conv_layers or any(len(layer) != 3 or min(layer) < 1 for layer in self.conv_layers):
            raise ValueError(f"conv_layers must be non-empty (dim, kernel, stride) triples, got {self.conv_layers}")
        if self.activation not in ("relu", "gelu"):
            raise ValueError(f"activation must be 'relu' or 'gelu', got {self.activation!r}")
        if self.vq_type not in ("gumbel", "kmeans"):
            raise ValueError(f"vq_type must be 'gumbel' or 'kmeans', got {self.vq_type!r}")
        if self.quantized_dim % self.vq_groups:
            raise ValueError(f"vq_dim {self.quantized_dim} is not divisible by vq_groups {self.vq_groups}")
        if self.vq_type == "kmeans" and self.quantized_dim != self.embed_dim:
            # fairseq views the projected features as (groups, vq_dim/groups), so they must be equal
            raise ValueError(f"k-means vq needs vq_dim == feature width {self.embed_dim}, got {self.quantized_dim}")
        if self.vq_depth < 1 or self.vq_vars < 1 or self.vq_groups < 1:
            raise ValueError("vq_depth, vq_vars and vq_groups must be >= 1")

    @property
    def embed_dim(self) -> int:
        """Channels of the feature extractor output."""
        return self.conv_layers[-1][0]

    @property
    def quantized_dim(self) -> int:
        """Width of the quantised vectors (vq_dim, or the feature width when vq_dim is 0)."""
        return self.vq_dim if self.vq_dim > 0 else self.embed_dim

    @property
    def receptive_field(self) -> int:
        """Samples one output step sees (465 for the default stack)."""
        return _receptive_field(self.conv_layers)[0]

    @property
    def stride(self) -> int:
        """Samples between output steps (160 for the default stack)."""
        return _receptive_field(self.conv_layers)[1]


def _activation(name: str) -> nn.Module:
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
                _activation(config.activation),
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
            blocks = [nn.Sequential(nn.Linear(dim if i == 0 else inner, inner), _activation(config.activation))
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
        return {"format": _STATE_FORMAT, "version": _STATE_VERSION, "config": self.config.to_dict(),
                "model": {k: v.detach().clone() for k, v in self.state_dict().items()}}

    @classmethod
    def from_state(cls, state: Mapping[str, Any]) -> VqWav2Vec:
        """Rebuild from `to_state` output."""
        if state.get("format") != _STATE_FORMAT or state.get("version") != _STATE_VERSION:
            raise ValueError(f"not a {_STATE_FORMAT} v{_STATE_VERSION} state: "
                             f"format={state.get('format')!r} version={state.get('version')!r}")
        model = cls(VqWav2VecConfig.from_dict(state["config"]))
        model.load_state_dict(state["model"])
        return model.eval()


def encode_units_vqwav2vec(model: VqWav2Vec, audio: np.ndarray,
                           batch_windows: int = _BATCH_WINDOWS) -> np.ndarray:
    """Encode 16 kHz mono audio to (W, T, groups) int16 codes per 4 s window; (W, 398, 2) for official models."""
    windows = torch.from_numpy(split_windows(audio))
    model.eval()
    with torch.inference_mode():
        parts = [model(windows[i: i + batch_windows]) for i in range(0, windows.shape[0], batch_windows)]
    return torch.cat(parts).numpy().astype(np.int16)


# ---------------------------------------------------------------- checkpoint reading

class _StandIn:
    """Inert placeholder for a pickled training-framework object: keeps what it was given, runs nothing."""

    def __init__(self, *args: Any, **kwargs: Any):
        self.args, self.kwargs, self.state, self.items = args, kwargs, None, {}

    def __setstate__(self, state: Any) -> None:
        self.state = state

    def __setitem__(self, key: Any, value: Any) -> None:
        self.items[key] = value

    def append(self, value: Any) -> None:
        self.items[len(self.items)] = value

    def extend(self, values: Any) -> None:
        for value in values:
            self.append(value)


# Frameworks whose pickled objects (meters, enums, configs) ride along in training checkpoints
# but are never needed for the weights; they are usually not installed here.
_STANDIN_ROOTS = frozenset({"fairseq", "fairseq_cli", "omegaconf", "hydra"})
_ALLOWED_GLOBALS = frozenset({
    ("collections", "OrderedDict"), ("collections", "defaultdict"), ("argparse", "Namespace"),
    ("builtins", "set"), ("builtins", "frozenset"), ("builtins", "slice"), ("builtins", "complex"),
    ("builtins", "bytearray"), ("builtins", "list"), ("builtins", "dict"), ("builtins", "tuple"),
    ("builtins", "int"), ("builtins", "float"), ("builtins", "str"), ("builtins", "bool"),
    ("_codecs", "encode"),  # how protocol-2 pickles spell bytes (numpy scalars hold raw bytes)
    ("torch._utils", "_rebuild_tensor"), ("torch._utils", "_rebuild_tensor_v2"),
    ("torch._utils", "_rebuild_parameter"), ("torch._utils", "_rebuild_parameter_with_state"),
    ("torch._tensor", "_rebuild_from_type_v2"), ("torch.nn.parameter", "Parameter"),
    ("torch", "Tensor"), ("torch", "Size"), ("torch", "device"),
    ("numpy.core.multiarray", "scalar"), ("numpy._core.multiarray", "scalar"),
    ("numpy.core.multiarray", "_reconstruct"), ("numpy._core.multiarray", "_reconstruct"),
    ("numpy", "dtype"), ("numpy", "ndarray"),
})
_standin_classes: dict[tuple[str, str], type] = {}


def _allowed(module: str, name: str) -> bool:
    """Whether a global is plain data plumbing (containers, tensor rebuilders, dtypes)."""
    if (module, name) in _ALLOWED_GLOBALS:
        return True
    if module == "torch" and isinstance(getattr(torch, name, None), torch.dtype):
        return True
    return module == "numpy.dtypes" and name.endswith("DType")


class _RestrictedUnpickler(pickle.Unpickler):
    """Unpickler for trusted-but-foreign checkpoints: data globals pass, fairseq & co become stand-ins."""

    def find_class(self, module: str, name: str) -> Any:
        if _allowed(module, name):
            return super().find_class(module, name)
        if module.split(".")[0] in _STANDIN_ROOTS:
            key = (module, name)
            if key not in _standin_classes:
                _standin_classes[key] = type(name, (_StandIn,), {"__module__": module, "__qualname__": name})
            return _standin_classes[key]
        raise pickle.UnpicklingError(f"refusing to unpickle global {module}.{name}: it is neither "
                                     "checkpoint data nor a fairseq/omegaconf object")


class _RestrictedPickleModule:
    """The `pickle_module` torch.load needs: a `load` and an `Unpickler`."""

    Unpickler = _RestrictedUnpickler

    @staticmethod
    def load(file: io.BufferedIOBase, **kwargs: Any) -> Any:
        """Unpickle one object from `file` with the restricted rules."""
        return _RestrictedUnpickler(file, **kwargs).load()


def _harmless_globals() -> list[Any]:
    """Non-tensor globals torch's weights_only loader may admit: Namespace and numpy scalars/dtypes."""
    allowed: list[Any] = [argparse.Namespace, np.dtype]
    core = np._core if hasattr(np, "_core") else np.core  # numpy 2 renamed the package
    scalar = core.multiarray.scalar
    allowed += [(scalar, "numpy.core.multiarray.scalar"), (scalar, "numpy._core.multiarray.scalar")]
    allowed += [getattr(np.dtypes, n) for n in dir(np.dtypes) if n.endswith("DType")]
    return allowed


def _weights_only_reason(exc: BaseException) -> tuple[str, bool]:
    """(short reason, whether it is about a pickled global) from torch's long weights_only error."""
    text = str(exc)
    # torch words this differently across versions, but always names the global as "GLOBAL mod.name"
    found = re.search(r"GLOBAL ([\w.]+)", text)
    if found:
        return f"it references {found.group(1)}", True
    marker = "WeightsUnpickler error:"
    tail = text.split(marker, 1)[1] if marker in text else text
    return tail.strip().split("\n")[0].strip() or type(exc).__name__, False


def _read_checkpoint(path: Path, trust_checkpoint: bool) -> Any:
    """torch.load a checkpoint as safely as it allows; see load_vqwav2vec for the order tried."""
    try:
        return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError as exc:
        reason, about_global = _weights_only_reason(exc)
        if not about_global:
            raise CheckpointError(path, f"not a readable torch checkpoint ({reason})") from exc
        if not trust_checkpoint:
            raise CheckpointError(path, "refusing to unpickle this checkpoint without --trust-checkpoint. "
                                  + _TRUST_HINT.format(reason=reason)) from None
    except Exception as exc:  # torch's readers fail on corrupt bytes with assorted error types
        raise CheckpointError(path, f"not a readable torch checkpoint ({type(exc).__name__}: {exc})") from exc
    try:
        with torch.serialization.safe_globals(_harmless_globals()):
            return torch.load(path, map_location="cpu", weights_only=True)
    except pickle.UnpicklingError:
        pass  # more than Namespace/numpy inside: fall through to the restricted unpickler
    try:
        return torch.load(path, map_location="cpu", weights_only=False, pickle_module=_RestrictedPickleModule)
    except pickle.UnpicklingError as exc:
        raise CheckpointError(path, f"refused even with --trust-checkpoint: {exc}") from exc
    except Exception as exc:
        raise CheckpointError(path, f"not a readable torch checkpoint ({type(exc).__name__}: {exc})") from exc


def _parse_layers(spec: Any, path: Path) -> tuple[tuple[int, int, int], ...]:
    """Evaluate fairseq's conv layer expression ('[(512, 10, 5)] + [(512, 4, 2)] * 3') without eval()."""
    if not isinstance(spec, str):
        return tuple(tuple(layer) for layer in spec)

    def value(node: ast.AST) -> Any:
        if isinstance(node, ast.Constant) and isinstance(node.value, int):
            return node.value
        if isinstance(node, (ast.List, ast.Tuple)):
            items = [value(e) for e in node.elts]
            return items if isinstance(node, ast.List) else tuple(items)
        if isinstance(node, ast.BinOp) and isinstance(node.op, (ast.Add, ast.Mult)):
            left, right = value(node.left), value(node.right)
            if isinstance(node.op, ast.Mult) and max(abs(v) for v in (left, right) if isinstance(v, int)) > 1000:
                raise ValueError("repeat count over 1000")  # '[(1,1,1)] * 10**12' would exhaust memory
            return left + right if isinstance(node.op, ast.Add) else left * right
        raise ValueError(f"unsupported syntax {ast.dump(node)}")

    try:
        layers = value(ast.parse(spec, mode="eval").body)
        return tuple(tuple(int(v) for v in layer) for layer in layers)
    except (SyntaxError, ValueError, TypeError) as exc:
        raise CheckpointError(path, f"cannot parse conv_feature_layers {spec!r}: {exc}") from exc


def _checkpoint_args(checkpoint: Mapping[str, Any], path: Path) -> dict[str, Any]:
    """Flat training options from an old `args` Namespace or a new `cfg` dict, with fairseq's defaults."""
    args = checkpoint.get("args")
    if args is not None:
        if isinstance(args, argparse.Namespace):
            args = vars(args)
        if not isinstance(args, Mapping):
            raise CheckpointError(path, f"'args' is a {type(args).__name__}, expected an argparse.Namespace")
        # fairseq parsed model options with SUPPRESS, so unset ones are absent (or None): use its defaults
        return {**_ARGPARSE_DEFAULTS, **{k: v for k, v in args.items() if v is not None}}
    cfg = checkpoint.get("cfg")
    if isinstance(cfg, Mapping):
        sections = [cfg.get("task") or {}, cfg.get("model") or {}]
        merged: dict[str, Any] = {}
        for section in sections:  # model options win over task options of the same name
            merged.update(vars(section) if isinstance(section, argparse.Namespace) else dict(section))
        return {**_DATACLASS_DEFAULTS, **{k: v for k, v in merged.items() if v is not None}}
    raise CheckpointError(path, "has neither 'args' nor 'cfg': cannot tell the model's architecture")


def _config_from_checkpoint(args: Mapping[str, Any], state: Mapping[str, Any], path: Path) -> VqWav2VecConfig:
    """Build the config a checkpoint's options describe, cross-checked with its keys."""
    if "vector_quantizer.vars" in state:
        kind = "gumbel"
    elif "vector_quantizer.embedding" in state:
        kind = "kmeans"
    else:
        raise CheckpointError(path, "has no vector_quantizer.vars or vector_quantizer.embedding: not a "
                              "vq-wav2vec checkpoint (plain wav2vec or wav2vec 2.0?)")
    if args.get("vq_type") in ("gumbel", "kmeans") and args["vq_type"] != kind:
        raise CheckpointError(path, f"args say vq_type={args['vq_type']!r} but the weights are {kind}")
    try:
        return VqWav2VecConfig(
            conv_layers=_parse_layers(args["conv_feature_layers"], path),
            activation=str(args["activation"]),
            log_compression=bool(args["log_compression"]),
            skip_connections=bool(args["skip_connections_feat"]),
            residual_scale=float(args["residual_scale"]),
            affine_group_norm=not bool(args["non_affine_group_norm"]),
            vq_type=kind,
            vq_vars=int(args["vq_vars"]),
            vq_groups=int(args["vq_groups"]),
            vq_dim=int(args["vq_dim"]),
            vq_depth=int(args["vq_depth"]),
            combine_groups=bool(args["combine_groups"]),
            normalize=bool(args["normalize"]),
        )
    except (ValueError, TypeError) as exc:
        raise CheckpointError(path, f"unsupported model options: {exc}") from exc


def _load_weights(model: VqWav2Vec, state: Mapping[str, Any], path: Path) -> None:
    """Copy the checkpoint's tensors into `model`, naming the first missing, misshapen or extra key."""
    expected = model.state_dict()
    for key, target in expected.items():
        if key not in state:
            raise CheckpointError(path, f"missing key {key!r} needed by a {model.config.vq_type} vq-wav2vec "
                                  "as its args describe it")
        got = state[key]
        if not torch.is_tensor(got):
            raise CheckpointError(path, f"key {key!r} is a {type(got).__name__}, not a tensor")
        if tuple(got.shape) != tuple(target.shape):
            raise CheckpointError(path, f"key {key!r} has shape {tuple(got.shape)}, expected "
                                  f"{tuple(target.shape)} from the checkpoint's args")
    extra = sorted(k for k in state if k.startswith(("feature_extractor.", "vector_quantizer."))
                   and k not in expected)
    if extra:
        raise CheckpointError(path, f"unexpected key {extra[0]!r} (and {len(extra) - 1} more): the weights "
                              "hold layers the args do not describe")
    model.load_state_dict({k: state[k].to(torch.float32) for k in expected})


def load_vqwav2vec(path: str | Path, trust_checkpoint: bool = False) -> VqWav2Vec:
    """Load a fairseq vq-wav2vec checkpoint (gumbel or k-means), a `VqWav2Vec.to_state()` file or a warehouse one, for CPU inference.

    Reading order: torch.load(weights_only=True) first, which needs no trust. Files that
    pickle other objects (the official ones hold an argparse.Namespace) are refused unless
    `trust_checkpoint`; then weights_only=True with Namespace and numpy scalars allowed is
    tried, and last a restricted unpickler that maps fairseq/omegaconf globals to inert
    stand-ins and refuses any other non-data global, so fairseq need not be installed.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(path, "no such checkpoint file")
    checkpoint = _read_checkpoint(path, trust_checkpoint)
    if not isinstance(checkpoint, Mapping):
        raise CheckpointError(path, f"holds a {type(checkpoint).__name__}, not a checkpoint dict")
    if checkpoint.get("format") == CHECKPOINT_FORMAT:
        # a warehouse checkpoint (models/audio_units_vqwav2vec/w2v-*.pt): unwrap the envelope
        if checkpoint.get("kind") != "audio_units_vqwav2vec":
            raise CheckpointError(path, f"a gesturedb {checkpoint.get('kind')} checkpoint, not a vq-wav2vec one")
        try:
            checkpoint = unpack_checkpoint("audio_units_vqwav2vec", dict(checkpoint), str(path))
        except ValueError as exc:  # a version this gesturedb cannot read; the message names the file
            raise CheckpointError(path, str(exc).split(": ", 1)[-1]) from exc
    if checkpoint.get("format") == _STATE_FORMAT:
        try:
            return VqWav2Vec.from_state(checkpoint)
        except (ValueError, KeyError, RuntimeError) as exc:
            raise CheckpointError(path, f"bad {_STATE_FORMAT} state: {exc}") from exc
    state = checkpoint.get("model")
    if not isinstance(state, Mapping):
        raise CheckpointError(path, "has no 'model' state dict")
    config = _config_from_checkpoint(_checkpoint_args(checkpoint, path), state, path)
    model = VqWav2Vec(config)
    _load_weights(model, state, path)
    return model.eval()


def _register_checkpoint(request: TrainRequest) -> Fitted:
    """Register a user's vq-wav2vec file: load it (proving it is one) and keep its code-producing weights.

    The warehouse stores the converted state (feature extractor + quantiser, weights_only-safe) like a
    trained one, so encoding needs neither the user's file nor --trust-checkpoint again, and works where
    that file is out of reach (S3 warehouses, Dask workers on other hosts).
    """
    model = load_vqwav2vec(request.checkpoint, trust_checkpoint=request.trust_checkpoint)  # refuses without trust
    sha = sha256_file(request.checkpoint)
    config = {"quantizer": model.kind, "source": os.path.abspath(request.checkpoint),
              "model": model.config.to_dict()}
    return Fitted(model, config, identity=(sha,), state=model.to_state(), n_codes=UNITS_PER_GROUP,
                  model_id="fairseq vq-wav2vec", weights_sha256=sha, profile="loaded")


def _fit(data: TrainingSet | None, request: TrainRequest) -> Fitted:
    """Train vq-wav2vec on the split's audio, or register the checkpoint file the request names."""
    if request.checkpoint is not None:
        return _register_checkpoint(request)
    from pipeline.encoders.vqwav2vec_train import fit_vqwav2vec  # the training half loads only when training

    return fit_vqwav2vec(data, request)


def _released(profile: str, steps: int | None) -> dict[str, Any]:
    from pipeline.encoders.vqwav2vec_train import VqWav2VecTrainConfig

    return VqWav2VecTrainConfig.released_options(profile, steps)


def _load(stored: StoredEncoder) -> VqWav2Vec:
    if stored.state is None and stored.checkpoint and Path(stored.checkpoint).is_absolute():
        # a row of a file registered before weights were copied into the warehouse: it still points at it
        if sha256_file(stored.checkpoint) != stored.weights_sha256:
            raise ValueError(f"{stored.checkpoint}: vq-wav2vec checkpoint changed since it was registered")
        # registering it required --trust-checkpoint; the file is unchanged, so that consent stands
        return load_vqwav2vec(stored.checkpoint, trust_checkpoint=True)
    if stored.state is None:
        raise ValueError(f"vq-wav2vec encoder {stored.encoder_id} has no stored weights: register "
                         "the checkpoint again with `gesturedb train --kind audio --vqwav2vec FILE`")
    return VqWav2Vec.from_state(stored.state)


def _encode(model: VqWav2Vec, item: EncoderInput, config: dict) -> dict:
    return {"audio_units": encode_units_vqwav2vec(model, item.audio)}


AUDIO_UNITS_VQWAV2VEC = register(EncoderKind(
    name="audio_units_vqwav2vec", group="audio", id_prefix="w2v", config_type=VqWav2VecConfig, reads="audio",
    trains_on="audio", tables=("audio_units",), default=True, takes_checkpoint=True, fit=_fit, load=_load,
    encode=_encode, released=_released))
