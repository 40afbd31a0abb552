"""Discrete audio units with the vq-wav2vec contract, from MFCCs and product-quantised k-means.

QPGesture matches speech by Levenshtein distance over vq-wav2vec codes: every 10 ms step
carries two group indices in [0, 320), computed on non-overlapping 4 s windows of 16 kHz
audio. This module gives the same contract without a pretrained network: per step an MFCC
vector (+ deltas) over a 465-sample frame with a 160-sample hop (vq-wav2vec's receptive
field and stride, so a 4 s window gives the same 398 steps), split into two halves, each
half quantised by its own 320-centroid k-means codebook (product quantisation, the idea
HuBERT used for its first-iteration MFCC targets).

Per-window normalisation: vq-wav2vec's feature encoder ends every conv layer with
GroupNorm(1, C), whose mean and variance run over all channels *and the whole chunk*, so a
window's codes depend on the whole window and not on its gain. Here each 4 s window of
waveform is scaled to zero mean / unit variance over its 64,000 samples (the zero padding of
the last window included), as fairseq's `normalize` option does to a whole utterance. Units
therefore do not change when the audio is scaled, and a window is encoded the same way
wherever it came from. Per-window *feature* mean removal (CMN) is deliberately not done:
it would erase the spectral shape of a window holding one steady sound, so two different
steady tones would map to the same units.
"""
from __future__ import annotations

import time
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
import scipy.fft
import scipy.sparse

from pipeline.contract import (
    AUDIO_GROUPS,
    AUDIO_HOP,
    AUDIO_RECEPTIVE_FIELD,
    SAMPLE_RATE,
    STEPS_PER_WINDOW,
    UNITS_PER_GROUP,
)
from pipeline.encoders.audio_windows import split_windows, window_valid_steps
from pipeline.encoders.config import ModelConfig
from pipeline.encoders.registry import (
    EncoderInput,
    EncoderKind,
    Fitted,
    TrainingSet,
    TrainRequest,
    apply_options,
    register,
)

_N_FFT = 512  # next power of two above the 465-sample frame
_PRE_EMPHASIS = 0.97
_FMIN_HZ = 20.0
_FMAX_HZ = SAMPLE_RATE / 2
# Band-energy floor for the log: a unit-variance window puts ~1e3 in an average band, so this
# is ~60 dB down; quieter detail than that is noise the units should not spend codes on.
_LOG_FLOOR = 1e-3
_STD_FLOOR = 1e-8  # an all-zero (or denormal) window stays silent instead of dividing by 0
_DELTA_REACH = 2  # regression deltas over +-2 steps, the usual HTK/Kaldi choice
_FEATURE_STD_FLOOR = 1e-6
_ASSIGN_CHUNK = 65536  # rows per distance block: (2, 65536, 320) float32 is 168 MB
_WINDOW_CHUNK = 64  # windows per feature block when encoding, bounding the rfft buffers
_STATE_FORMAT = "gesturedb.mfcc_units"
_STATE_VERSION = 1


def frame_signal(windows: np.ndarray) -> np.ndarray:
    """View (W, L) windows as (W, step_count(L), 465) frames with a 160-sample hop (no centring)."""
    windows = np.asarray(windows)
    return np.lib.stride_tricks.sliding_window_view(windows, AUDIO_RECEPTIVE_FIELD, axis=-1)[..., ::AUDIO_HOP, :]


def normalise_windows(windows: np.ndarray) -> np.ndarray:
    """Scale each window to zero mean and unit variance over all its samples (see module doc)."""
    windows = np.asarray(windows, dtype=np.float32)
    mean = windows.mean(axis=-1, keepdims=True, dtype=np.float64)
    std = windows.std(axis=-1, keepdims=True, dtype=np.float64)
    return ((windows - mean) / np.maximum(std, _STD_FLOOR)).astype(np.float32)


def _hz_to_mel(hz: np.ndarray | float) -> np.ndarray:
    """HTK mel scale."""
    return 2595.0 * np.log10(1.0 + np.asarray(hz, dtype=np.float64) / 700.0)


def _mel_to_hz(mel: np.ndarray) -> np.ndarray:
    """Inverse of the HTK mel scale."""
    return 700.0 * (10.0 ** (np.asarray(mel) / 2595.0) - 1.0)


def mel_filterbank(n_mels: int, n_fft: int = _N_FFT, sample_rate: int = SAMPLE_RATE,
                   fmin: float = _FMIN_HZ, fmax: float = _FMAX_HZ) -> np.ndarray:
    """(n_fft//2+1, n_mels) triangular filters equally spaced on the HTK mel scale."""
    edges = _mel_to_hz(np.linspace(_hz_to_mel(fmin), _hz_to_mel(fmax), n_mels + 2))
    bins = np.fft.rfftfreq(n_fft, 1.0 / sample_rate)[:, None]
    lo, centre, hi = edges[None, :-2], edges[None, 1:-1], edges[None, 2:]
    rising = (bins - lo) / (centre - lo)
    falling = (hi - bins) / (hi - centre)
    return np.maximum(0.0, np.minimum(rising, falling)).astype(np.float32)


def _dct_matrix(n_in: int, n_out: int) -> np.ndarray:
    """(n_in, n_out) orthonormal DCT-II basis, so log-mel @ basis gives the first n_out cepstra."""
    k = np.arange(n_out)[None, :]
    n = np.arange(n_in)[:, None]
    basis = np.cos(np.pi * k * (2 * n + 1) / (2 * n_in)) * np.sqrt(2.0 / n_in)
    basis[:, 0] /= np.sqrt(2.0)
    return basis.astype(np.float32)


def _deltas(x: np.ndarray) -> np.ndarray:
    """Regression deltas along axis -2 (steps) within each window, edges replicated."""
    reach = _DELTA_REACH
    padded = np.pad(x, [(0, 0)] * (x.ndim - 2) + [(reach, reach), (0, 0)], mode="edge")
    n_steps = x.shape[-2]
    num = sum(k * (padded[..., reach + k: reach + k + n_steps, :]
                   - padded[..., reach - k: reach - k + n_steps, :]) for k in range(1, reach + 1))
    return num / (2.0 * sum(k * k for k in range(1, reach + 1)))


@dataclass(frozen=True)
class MFCCUnitConfig(ModelConfig):
    """Feature and k-means settings of an MFCC unit model; the feature vector is split in two halves."""

    n_mels: int = 40
    n_mfcc: int = 13
    deltas: int = 1  # 0, 1 or 2 orders; with 1 the halves are exactly statics | deltas
    n_units: int = UNITS_PER_GROUP
    seed: int = 0
    max_fit_frames: int = 200_000
    kmeans_iters: int = 25

    def __post_init__(self) -> None:
        if not 1 <= self.n_mfcc <= self.n_mels:
            raise ValueError(f"n_mfcc must be in [1, n_mels={self.n_mels}], got {self.n_mfcc}")
        if self.deltas not in (0, 1, 2):
            raise ValueError(f"deltas must be 0, 1 or 2, got {self.deltas}")
        if self.feature_dim % AUDIO_GROUPS:
            raise ValueError(f"feature dim n_mfcc*(1+deltas) = {self.feature_dim} must be even "
                             f"to split into {AUDIO_GROUPS} groups")
        if not 1 <= self.n_units <= UNITS_PER_GROUP:
            raise ValueError(f"n_units must be in [1, {UNITS_PER_GROUP}] so symbols stay unique, got {self.n_units}")
        if self.max_fit_frames < self.n_units:
            raise ValueError(f"max_fit_frames ({self.max_fit_frames}) must be >= n_units ({self.n_units})")
        if self.kmeans_iters < 1:
            raise ValueError(f"kmeans_iters must be >= 1, got {self.kmeans_iters}")

    @property
    def feature_dim(self) -> int:
        """Length D of the per-step feature vector."""
        return self.n_mfcc * (1 + self.deltas)


def window_features(windows: np.ndarray, config: MFCCUnitConfig) -> np.ndarray:
    """(W, 64000) windows -> (W, 398, D) float32 MFCC(+delta) features after per-window normalisation."""
    windows = np.asarray(windows, dtype=np.float32)
    if windows.ndim != 2 or windows.shape[1] < AUDIO_RECEPTIVE_FIELD:
        raise ValueError(f"windows must be (W, L>={AUDIO_RECEPTIVE_FIELD}), got shape {windows.shape}")
    frames = frame_signal(normalise_windows(windows))
    # pre-emphasis inside each frame keeps a step's input exactly its own 465 samples
    emphasised = np.empty(frames.shape, dtype=np.float32)
    emphasised[..., 0] = frames[..., 0]
    np.subtract(frames[..., 1:], _PRE_EMPHASIS * frames[..., :-1], out=emphasised[..., 1:])
    emphasised *= np.hanning(AUDIO_RECEPTIVE_FIELD).astype(np.float32)
    spectrum = scipy.fft.rfft(emphasised, n=_N_FFT, axis=-1)  # stays complex64, unlike np.fft
    power = spectrum.real ** 2 + spectrum.imag ** 2
    log_mel = np.log(power @ mel_filterbank(config.n_mels) + _LOG_FLOOR)
    ceps = log_mel @ _dct_matrix(config.n_mels, config.n_mfcc)
    parts = [ceps]
    for _ in range(config.deltas):
        parts.append(_deltas(parts[-1]))
    return np.concatenate(parts, axis=-1).astype(np.float32)


def _nearest(x: np.ndarray, centroids: np.ndarray) -> np.ndarray:
    """Index of the nearest centroid per row: x (G, n, d), centroids (G, k, d) -> (G, n) int64."""
    out = np.empty(x.shape[:2], dtype=np.int64)
    c_sq = np.einsum("gkd,gkd->gk", centroids, centroids)[:, None, :]
    minus_2ct = np.ascontiguousarray(-2.0 * centroids.transpose(0, 2, 1), dtype=x.dtype)
    for start in range(0, x.shape[1], _ASSIGN_CHUNK):  # blocks bound memory, not a per-row loop
        # ||x||^2 is the same for every centroid, so it does not change the argmin
        score = np.matmul(x[:, start: start + _ASSIGN_CHUNK], minus_2ct)
        score += c_sq
        out[:, start: start + _ASSIGN_CHUNK] = score.argmin(axis=-1)
    return out


def _kmeans_pp(x: np.ndarray, k: int, rng: np.random.Generator) -> np.ndarray:
    """k-means++ seeding for each group of x (G, n, d) -> (G, k, d), sampling D^2-proportionally."""
    n_groups, n, _ = x.shape
    groups = np.arange(n_groups)
    centroids = np.empty((n_groups, k, x.shape[2]), dtype=x.dtype)
    centroids[:, 0] = x[groups, rng.integers(n, size=n_groups)]
    closest = ((x - centroids[:, :1]) ** 2).sum(-1, dtype=np.float64)
    # k-means++ is sequential by nature: each pick depends on all previous ones
    for j in range(1, k):
        total = closest.sum(axis=1, keepdims=True)
        # a group whose points all coincide with chosen centroids falls back to uniform picks
        weights = np.where(total > 0, closest / np.where(total > 0, total, 1.0), 1.0 / n)
        cumulative = np.cumsum(weights, axis=1)
        draws = rng.random(n_groups)[:, None] * cumulative[:, -1:]
        picks = np.minimum((cumulative < draws).sum(axis=1), n - 1)
        centroids[:, j] = x[groups, picks]
        closest = np.minimum(closest, ((x - centroids[:, j: j + 1]) ** 2).sum(-1, dtype=np.float64))
    return centroids


def _kmeans(x: np.ndarray, k: int, iters: int, rng: np.random.Generator) -> np.ndarray:
    """Lloyd k-means per group of x (G, n, d) after k-means++ seeding; empty clusters keep their centre."""
    centroids = _kmeans_pp(x, k, rng)
    n_groups, n, d = x.shape
    for _ in range(iters):
        assign = _nearest(x, centroids)
        updated = np.empty_like(centroids)
        for g in range(n_groups):  # two groups; the per-point work is one sparse matmul each
            member = scipy.sparse.csr_matrix(
                (np.ones(n, dtype=np.float64), (assign[g], np.arange(n))), shape=(k, n))
            counts = np.asarray(member.sum(axis=1))
            sums = member @ x[g].astype(np.float64)
            updated[g] = np.where(counts > 0, sums / np.maximum(counts, 1), centroids[g])
        if np.array_equal(updated, centroids):
            break
        centroids = updated
    return centroids


@dataclass
class MFCCUnits:
    """A fitted MFCC unit model: global feature standardisation and two 320-centroid codebooks."""

    config: MFCCUnitConfig
    centroids: np.ndarray  # (2, n_units, D/2) float32, in standardised feature space
    feature_mean: np.ndarray  # (D,) float32 over the training frames
    feature_std: np.ndarray  # (D,) float32

    def __post_init__(self) -> None:
        half = self.config.feature_dim // AUDIO_GROUPS
        self.centroids = np.ascontiguousarray(self.centroids, dtype=np.float32)
        self.feature_mean = np.asarray(self.feature_mean, dtype=np.float32).reshape(-1)
        self.feature_std = np.asarray(self.feature_std, dtype=np.float32).reshape(-1)
        if self.centroids.shape != (AUDIO_GROUPS, self.config.n_units, half):
            raise ValueError(f"centroids shape {self.centroids.shape} does not fit the config: "
                             f"expected {(AUDIO_GROUPS, self.config.n_units, half)}")
        for name in ("feature_mean", "feature_std"):
            if getattr(self, name).shape != (self.config.feature_dim,):
                raise ValueError(f"{name} shape {getattr(self, name).shape} != ({self.config.feature_dim},)")

    def to_state(self) -> dict[str, Any]:
        """Plain dict of primitives and tensors that torch.load(weights_only=True) can read back."""
        import torch  # only the state round trip needs torch; features and k-means are numpy

        return {
            "format": _STATE_FORMAT,
            "version": _STATE_VERSION,
            "config": self.config.to_dict(),
            "centroids": torch.from_numpy(self.centroids.copy()),
            "feature_mean": torch.from_numpy(self.feature_mean.copy()),
            "feature_std": torch.from_numpy(self.feature_std.copy()),
        }

    @classmethod
    def from_state(cls, state: dict[str, Any]) -> MFCCUnits:
        """Rebuild from `to_state` output (tensors or numpy arrays)."""
        if state.get("format") != _STATE_FORMAT:
            raise ValueError(f"not an MFCC unit state: format {state.get('format')!r} != {_STATE_FORMAT!r}")
        if state.get("version") != _STATE_VERSION:
            raise ValueError(f"unsupported MFCC unit state version {state.get('version')!r}")

        def array(value: Any) -> np.ndarray:
            return value.numpy() if hasattr(value, "numpy") else np.asarray(value)

        return cls(MFCCUnitConfig.from_dict(state["config"]), array(state["centroids"]),
                   array(state["feature_mean"]), array(state["feature_std"]))


def _standardised_groups(units_model: MFCCUnits, features: np.ndarray) -> np.ndarray:
    """(n, D) features -> (2, n, D/2) standardised halves."""
    z = (features - units_model.feature_mean) / units_model.feature_std
    return np.ascontiguousarray(z.reshape(z.shape[0], AUDIO_GROUPS, -1).transpose(1, 0, 2))


def fit_mfcc_units(audios: list[np.ndarray], config: MFCCUnitConfig | None = None) -> MFCCUnits:
    """Fit the unit model on 16 kHz mono float audio: standardisation stats and two k-means codebooks."""
    config = config or MFCCUnitConfig()
    if not audios:
        raise ValueError("fit_mfcc_units needs at least one audio array")
    chunks = []
    for audio in audios:
        windows = split_windows(audio)
        feats = window_features(windows, config)
        # steps that start in the last window's zero padding are not speech: keep them out of the fit
        keep = np.arange(STEPS_PER_WINDOW)[None, :] < window_valid_steps(len(audio))[:, None]
        chunks.append(feats[keep])
    features = np.concatenate(chunks, axis=0)
    if features.shape[0] < config.n_units:
        raise ValueError(f"{features.shape[0]} training steps is fewer than n_units={config.n_units}; "
                         f"give at least {config.n_units * AUDIO_HOP / SAMPLE_RATE:.1f} s of audio")
    rng = np.random.default_rng(config.seed)
    if features.shape[0] > config.max_fit_frames:
        pick = np.sort(rng.choice(features.shape[0], config.max_fit_frames, replace=False))
        features = features[pick]
    mean = features.mean(axis=0, dtype=np.float64)
    std = np.maximum(features.std(axis=0, dtype=np.float64), _FEATURE_STD_FLOOR)
    # standardising first stops c0 (loudness, largest variance) from dominating the distances
    model = MFCCUnits(config, np.zeros((AUDIO_GROUPS, config.n_units, config.feature_dim // AUDIO_GROUPS)),
                      mean, std)
    model.centroids = _kmeans(_standardised_groups(model, features), config.n_units,
                              config.kmeans_iters, rng).astype(np.float32)
    return model


def encode_units(units_model: MFCCUnits, audio: np.ndarray) -> np.ndarray:
    """Encode 16 kHz mono audio to (W, 398, 2) int16 unit indices, one row of steps per 4 s window."""
    windows = split_windows(audio)
    out = np.empty((windows.shape[0], STEPS_PER_WINDOW, AUDIO_GROUPS), dtype=np.int16)
    for start in range(0, windows.shape[0], _WINDOW_CHUNK):  # bounds the rfft buffers on long audio
        block = windows[start: start + _WINDOW_CHUNK]
        feats = window_features(block, units_model.config).reshape(-1, units_model.config.feature_dim)
        idx = _nearest(_standardised_groups(units_model, feats), units_model.centroids)
        out[start: start + block.shape[0]] = idx.T.reshape(block.shape[0], STEPS_PER_WINDOW, AUDIO_GROUPS)
    return out


def unit_symbols(units: np.ndarray) -> np.ndarray:
    """Fuse (..., 2) group indices into one int32 symbol g0*320 + g1 per step, for edit distance."""
    units = np.asarray(units)
    if units.shape[-1] != AUDIO_GROUPS:
        raise ValueError(f"units must end in a group axis of {AUDIO_GROUPS}, got shape {units.shape}")
    return units[..., 0].astype(np.int32) * UNITS_PER_GROUP + units[..., 1].astype(np.int32)


def _fit(data: TrainingSet, request: TrainRequest) -> Fitted:
    # one profile: k-means is cheap at any size
    config = apply_options(replace(MFCCUnitConfig(), seed=request.seed), request.options)
    t0 = time.perf_counter()
    units = fit_mfcc_units(data.clips, config)
    state = units.to_state()
    return Fitted(units, config.to_dict(), identity=(state, data.fingerprint), state=state,
                  metrics={"fit_seconds": round(time.perf_counter() - t0, 2)}, n_codes=UNITS_PER_GROUP,
                  profile="default")


def _encode(units: MFCCUnits, item: EncoderInput, config: dict) -> dict:
    return {"audio_units": encode_units(units, item.audio)}


AUDIO_UNITS_MFCC = register(EncoderKind(
    name="audio_units_mfcc", group="audio", id_prefix="mfcc", config_type=MFCCUnitConfig, reads="audio",
    trains_on="audio", tables=("audio_units",), fit=_fit, load=lambda stored: MFCCUnits.from_state(stored.state),
    encode=_encode))
