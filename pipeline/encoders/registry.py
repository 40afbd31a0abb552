"""The encoder registry: every encoder kind declares, in its own module, how it trains, loads and encodes.

A kind (`gesture_vqvae`, `phase_pae`, `audio_units_mfcc`, `audio_units_vqwav2vec`, `text_minilm`) belongs to
a group, the name `--kind` takes on the command line (`gesture`, `phase`, `audio`, `text`); a group with
several kinds trains the one flagged `default` (vq-wav2vec for `audio`; MFCC units by name). The flows look
kinds up here and never branch on their names. To add an encoder: write its module (for a trained model,
a package like `gesture_vqvae/`, whose `kind` module registers it), end it with `register(EncoderKind(...))`,
and list the registering module in `ENCODER_MODULES`.
"""
from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

# Modules that register kinds, imported on first lookup (torch loads only when an encoder is needed); a kind
# sorts by the module its `fit` is defined in, so each is the module that defines its kind's functions.
ENCODER_MODULES = (
    "pipeline.encoders.gesture_vqvae.kind",
    "pipeline.encoders.phase_pae.kind",
    "pipeline.encoders.mfcc_units",
    "pipeline.encoders.vqwav2vec.kind",
    "pipeline.encoders.text_minilm",
    "pipeline.encoders.fgd_kind",
)
INPUTS = ("poses", "audio", "words")
PROFILES = ("small", "paper")
CHECKPOINT_FORMAT = "gesturedb.encoder"
CHECKPOINT_VERSION = 1


@dataclass(frozen=True)
class EncoderInput:
    """What one encode call sees of a take or of a query; only the field the kind `reads` is set."""

    poses: np.ndarray | None = None  # (F, 135) float32 at 60 fps
    audio: np.ndarray | None = None  # 16 kHz mono float32
    words: tuple[np.ndarray, np.ndarray, list[str]] | None = None  # starts, ends (s), words
    n_codes: int = 0  # gesture units the sequence spans


@dataclass
class TrainingSet:
    """One split's data, as a kind that trains on poses or audio sees it."""

    clips: list[np.ndarray]  # pose segments (F, 135) or audio clips (16 kHz), by the kind's `trains_on`
    fingerprint: str  # hash of the take commits and ranges the clips came from
    speakers: list[int]
    split: str
    n_takes: int
    skeleton: Any = None  # poses: the first training speaker's Skeleton (bone lengths, joint map)
    rotation_convention: str | None = None  # poses: how the takes' matrices were made (physical, qpgesture)
    # poses: every committed take of the warehouse (all speakers and splits), loaded when called; for the
    # normaliser of normalizer_scope="all"
    all_clips: Callable[[], list[np.ndarray]] | None = None

    @property
    def n_items(self) -> int:
        """Frames (poses) or samples (audio) over all clips."""
        return int(sum(len(c) for c in self.clips))


@dataclass(frozen=True)
class TrainRequest:
    """The user's choices for one training run."""

    profile: str = "small"
    seed: int = 0
    steps: int | None = None  # overrides the profile's training steps
    checkpoint: str | None = None  # a pretrained file to register instead of training (vq-wav2vec)
    trust_checkpoint: bool = False
    options: dict[str, Any] = field(default_factory=dict)  # config fields to set (`train --option FIELD=VALUE`)


@dataclass
class Fitted:
    """A trained (or registered) encoder, ready to be stored as a checkpoint and an `encoders` row."""

    model: Any
    config: dict
    identity: tuple  # what the encoder id hashes: weights, data fingerprint, model id, ...
    state: dict | None = None  # checkpoint to store; None when the weights live in a package or a user file
    metrics: dict = field(default_factory=dict)
    n_codes: int | None = None
    model_id: str | None = None
    weights_sha256: str | None = None
    checkpoint: str | None = None  # path of an external checkpoint (registered, not copied)
    profile: str | None = None  # what the `encoders` row says instead of the request's profile
    outputs: dict[str, Any] = field(default_factory=dict)  # table -> value written once at training


@dataclass(frozen=True)
class StoredEncoder:
    """What loading an encoder gets back from its `encoders` row and checkpoint."""

    encoder_id: str
    config: dict
    state: dict | None
    checkpoint: str | None
    weights_sha256: str | None


@dataclass(frozen=True)
class EncoderKind:
    """One encoder kind: its group, id prefix, config type, inputs, tables and the functions that run it."""

    name: str
    group: str
    id_prefix: str
    reads: str  # what `encode` needs of a take: one of INPUTS
    tables: tuple[str, ...]  # per-take tables `encode` returns values for
    fit: Callable[[TrainingSet | None, TrainRequest], Fitted]
    load: Callable[[StoredEncoder], Any]
    encode: Callable[[Any, EncoderInput, dict], dict[str, Any]]
    config_type: type | None = None
    trains_on: str | None = None  # "poses" or "audio"; None: registered, nothing to train on
    default: bool = False  # what `--kind GROUP` trains when the group has several kinds
    takes_checkpoint: bool = False  # registers a user's checkpoint file instead of training when one is named
    from_checkpoint: bool = False  # its weights stay in the user's file; the warehouse keeps only the path
    train_tables: tuple[str, ...] = ()  # tables `fit` fills through Fitted.outputs
    # the config fields `train --released` sets, for a profile and its step count: (profile, steps) -> options
    released: Callable[[str, int | None], dict[str, Any]] | None = None

    def __post_init__(self) -> None:
        if self.reads not in INPUTS:
            raise ValueError(f"encoder kind {self.name}: reads must be one of {INPUTS}, got {self.reads!r}")
        if self.trains_on not in (None, "poses", "audio"):
            raise ValueError(f"encoder kind {self.name}: trains_on must be poses, audio or None")

    def needs_training_data(self, request: TrainRequest) -> bool:
        """Whether `fit` reads a split for this request (a named checkpoint file is registered instead)."""
        return self.trains_on is not None and not (self.takes_checkpoint and request.checkpoint is not None)


_KINDS: dict[str, EncoderKind] = {}
_loaded = False


def register(kind: EncoderKind) -> EncoderKind:
    """Add a kind to the registry (each encoder module calls this once, at import)."""
    known = _KINDS.get(kind.name)
    if known is not None and known.fit.__module__ != kind.fit.__module__:  # a re-import may register again
        raise ValueError(f"encoder kind {kind.name!r} is registered by {known.fit.__module__} already")
    _KINDS[kind.name] = kind
    return kind


def _load_modules() -> None:
    global _loaded
    if not _loaded:
        for module in ENCODER_MODULES:
            importlib.import_module(module)
        _loaded = True


def encoder_kinds() -> list[EncoderKind]:
    """Every registered kind, in the order of ENCODER_MODULES (kinds registered elsewhere last)."""
    _load_modules()
    rank = {m: i for i, m in enumerate(ENCODER_MODULES)}
    return sorted(_KINDS.values(), key=lambda k: rank.get(k.fit.__module__, len(rank)))


def encoder_kind(name: str) -> EncoderKind:
    """The kind of this name (as stored in `encoders.kind`)."""
    _load_modules()
    if name not in _KINDS:
        raise ValueError(f"unknown encoder kind {name!r}; known: {', '.join(_KINDS)}")
    return _KINDS[name]


def groups() -> tuple[str, ...]:
    """The `--kind` names, in the order training and encoding run them."""
    return tuple(dict.fromkeys(k.group for k in encoder_kinds()))


def check_kind_names(names: list[str] | None) -> list[str]:
    """Groups or kind names as `--kind` takes them (all groups when none), refusing unknown ones."""
    valid = groups() + tuple(k.name for k in encoder_kinds())
    names = list(names or groups())
    unknown = [n for n in names if n not in valid]
    if unknown:
        raise ValueError(f"unknown encoder kind(s) {', '.join(unknown)}; choose from {', '.join(groups())} "
                         f"(or a kind: {', '.join(k.name for k in encoder_kinds())})")
    return names


def kinds_of_group(group: str) -> list[EncoderKind]:
    """The kinds a `--kind` group covers, e.g. both audio unit encoders for `audio`."""
    found = [k for k in encoder_kinds() if k.group == group]
    if not found:
        raise ValueError(f"unknown encoder kind {group!r}; choose from {', '.join(groups())}")
    return found


def kind_for_training(group: str, request: TrainRequest) -> EncoderKind:
    """The kind `train --kind NAME` runs: NAME itself if it is a kind, else the group's default kind
    (the one flagged `default`, or its only kind), or, when a checkpoint file is named, the one that
    registers it."""
    wanted = request.checkpoint is not None
    if group not in groups():
        kind = encoder_kind(group)
        if wanted and not kind.takes_checkpoint:
            raise ValueError(f"--kind {group} takes no checkpoint file")
        return kind
    kinds = kinds_of_group(group)
    if wanted:
        takers = [k for k in kinds if k.takes_checkpoint]
        if not takers:
            raise ValueError(f"--kind {group} takes no checkpoint file")
        return takers[0]
    # a kind added to a group without the flag (a user's own) does not displace the group's default
    return next((k for k in kinds if k.default), kinds[0])


def pack_checkpoint(kind: str, state: dict) -> dict:
    """The one on-disk checkpoint layout: a tagged envelope around the kind's own state dict."""
    return {"format": CHECKPOINT_FORMAT, "version": CHECKPOINT_VERSION, "kind": kind, "state": state}


def unpack_checkpoint(kind: str, data: dict, where: str = "checkpoint") -> dict:
    """The kind's state from a checkpoint envelope (bare states of earlier versions pass through)."""
    if not isinstance(data, dict):
        raise ValueError(f"{where}: not a gesturedb checkpoint (a {type(data).__name__})")
    if data.get("format") != CHECKPOINT_FORMAT:
        return data  # written before the envelope existed
    if data.get("version") != CHECKPOINT_VERSION:
        raise ValueError(f"{where}: checkpoint version {data.get('version')}, this gesturedb reads "
                         f"{CHECKPOINT_VERSION}")
    if data.get("kind") != kind:
        raise ValueError(f"{where}: a {data.get('kind')} checkpoint, expected {kind}")
    return data["state"]


def profile_config(config_type: Any, request: TrainRequest) -> Any:
    """The config of a request's profile (small or paper) with its seed and step override applied."""
    from dataclasses import replace

    if request.profile not in PROFILES:
        raise ValueError(f"unknown profile {request.profile!r}; choose {' or '.join(PROFILES)}")
    config = getattr(config_type, request.profile)()
    config = replace(config, seed=request.seed, **({"steps": request.steps} if request.steps else {}))
    return apply_options(config, request.options)


def apply_options(config: Any, options: dict[str, Any]) -> Any:
    """`config` with the named fields set; string values (from the command line) take the field's type."""
    from dataclasses import fields, replace

    known = {f.name: getattr(config, f.name) for f in fields(config)}
    unknown = sorted(set(options) - set(known))
    if unknown:
        raise ValueError(f"{type(config).__name__} has no field {', '.join(unknown)}; its fields: {', '.join(known)}")
    return replace(config, **{k: _typed(k, v, known[k]) for k, v in options.items()})


def _typed(name: str, value: Any, current: Any) -> Any:
    """A command-line string as the type of the field's current value (bool, int, float, str, or a tuple
    of ints or floats written "100,200")."""
    if not isinstance(value, str) or isinstance(current, str) or current is None:
        return value
    try:
        if isinstance(current, tuple):
            kind = float if any(isinstance(v, float) for v in current) else int
            return tuple(kind(v) for v in value.replace(" ", "").split(",") if v)
        if isinstance(current, bool):
            if value.lower() not in ("true", "false", "1", "0", "yes", "no"):
                raise ValueError(value)
            return value.lower() in ("true", "1", "yes")
        return type(current)(value)
    except (TypeError, ValueError):
        raise ValueError(f"option {name}={value!r}: expected a {type(current).__name__}") from None


def fit_trained_model(config_type: Any, train: Callable, to_state: Callable, data: TrainingSet,
                      request: TrainRequest, prepare: Callable | None = None,
                      extra_metrics: Callable[[dict], dict] | None = None) -> Fitted:
    """Train a model at the request's profile; its id hashes the checkpoint state and the training data.

    `train(clips, config, **extras)` returns an object with `metrics` and `history` (the loss curve);
    `prepare(data, config)` -> (config, extras) resolves what the config leaves to the data (a mirror
    axis, an all-takes normaliser), and `extra_metrics(extras)` says what the encoders row records of it."""
    import time

    config = profile_config(config_type, request)
    if hasattr(config, "feature_dim") and data.clips:  # poses are as wide as the dataset's joint map
        from dataclasses import replace

        config = replace(config, feature_dim=int(np.asarray(data.clips[0]).shape[-1]))
    config, extras = prepare(data, config) if prepare is not None else (config, {})
    t0 = time.perf_counter()
    trained = train(data.clips, config, **extras)
    seconds = time.perf_counter() - t0
    state = to_state(trained)
    metrics = {**trained.metrics, "train_seconds": round(seconds, 2), **loss_summary(trained.history),
               **(extra_metrics(extras) if extra_metrics is not None else {})}
    return Fitted(trained, config.to_dict(), identity=(state, data.fingerprint), state=state,
                  metrics=plain_metrics(metrics))


def loss_summary(history: dict | list) -> dict[str, float | None]:
    """First and last loss of a training run (means over 10 steps), from a history list or dict."""
    series = history.get("loss", next(iter(history.values()), [])) if isinstance(history, dict) else history
    if not len(series):
        return {"first_loss": None, "last_loss": None}
    return {"first_loss": float(np.mean(series[:10])), "last_loss": float(np.mean(series[-10:]))}


def plain_metrics(metrics: dict) -> dict:
    """Metrics as JSON-ready Python numbers (numpy scalars converted, other values dropped)."""
    out = {}
    for k, v in metrics.items():
        if isinstance(v, (bool, str, list, dict)) or v is None:
            out[k] = v
        elif isinstance(v, (np.integer, int)):
            out[k] = int(v)
        elif isinstance(v, (np.floating, float)):
            out[k] = float(v)
    return out
