"""Reading vq-wav2vec checkpoints without fairseq: official fairseq files, `VqWav2Vec.to_state()` files and
warehouse checkpoints, as safely as each allows."""
from __future__ import annotations

import argparse
import ast
import io
import pickle
import re
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import torch

from pipeline.encoders.registry import CHECKPOINT_FORMAT, unpack_checkpoint
from pipeline.encoders.vqwav2vec.config import DEFAULT_CONV_LAYERS, VqWav2VecConfig
from pipeline.encoders.vqwav2vec.model import STATE_FORMAT, VqWav2Vec
from pipeline.errors import InputError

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
    """Load a fairseq vq-wav2vec checkpoint (gumbel or k-means), a `VqWav2Vec.to_state()` file or a warehouse
    one, for CPU inference.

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
    if checkpoint.get("format") == STATE_FORMAT:
        try:
            return VqWav2Vec.from_state(checkpoint)
        except (ValueError, KeyError, RuntimeError) as exc:
            raise CheckpointError(path, f"bad {STATE_FORMAT} state: {exc}") from exc
    state = checkpoint.get("model")
    if not isinstance(state, Mapping):
        raise CheckpointError(path, "has no 'model' state dict")
    config = _config_from_checkpoint(_checkpoint_args(checkpoint, path), state, path)
    model = VqWav2Vec(config)
    _load_weights(model, state, path)
    return model.eval()
