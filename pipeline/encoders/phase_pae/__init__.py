"""DeepPhase periodic autoencoder (PAE): per-frame phase features of 135-d rotation-matrix motion.

One module per job: `config` (PAEConfig), `model` (the network, its velocity input, the trained model and
its checkpoint state), `train` (train_pae), `encode` (phase features of a take) and `kind` (the registry's
`phase_pae` kind, which `pipeline.encoders.registry` imports). The names below are the package's public
API, so callers import them from here.
"""
from __future__ import annotations

from pipeline.encoders.lazy_exports import lazy_exports

# public name -> the submodule it lives in; imported on first use, so the registry's import of `kind` loads no torch
_EXPORTS = {
    "PAEConfig": "config", "TIME_AXES": "config", "ENCODE_METHODS": "encode", "PhaseFeatures": "encode",
    "encode_phase": "encode", "encode_phase_naive": "encode", "sliding_first_conv": "encode", "CONV_METHODS": "model",
    "PeriodicAutoencoder": "model", "TrainedPAE": "model", "fft_parameters": "model", "same_conv1d": "model",
    "state_for_checkpoint": "model", "take_velocity": "model", "trained_from_checkpoint": "model",
    "velocity": "model", "window_times": "model", "fit_normalizer": "pipeline.encoders.normalizer",
    "pae_loss": "train", "train_pae": "train",
}
__all__ = list(_EXPORTS)
__getattr__ = lazy_exports(__name__, _EXPORTS)
