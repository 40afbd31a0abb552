"""DeepPhase periodic autoencoder (PAE): per-frame phase features of 135-d rotation-matrix motion.

One module per job: `config` (PAEConfig), `model` (the network, its velocity input, the trained model and
its checkpoint state), `train` (train_pae), `encode` (phase features of a take) and `kind` (the registry's
`phase_pae` kind, which `pipeline.encoders.registry` imports). The names below are the package's public
API, so callers import them from here.
"""
from __future__ import annotations

from pipeline.encoders.normalizer import fit_normalizer  # the normaliser train_pae fits, for callers building models
from pipeline.encoders.phase_pae.config import TIME_AXES, PAEConfig
from pipeline.encoders.phase_pae.encode import (
    ENCODE_METHODS,
    PhaseFeatures,
    encode_phase,
    encode_phase_naive,
    sliding_first_conv,
)
from pipeline.encoders.phase_pae.model import (
    CONV_METHODS,
    PeriodicAutoencoder,
    TrainedPAE,
    fft_parameters,
    same_conv1d,
    state_for_checkpoint,
    take_velocity,
    trained_from_checkpoint,
    velocity,
    window_times,
)
from pipeline.encoders.phase_pae.train import pae_loss, train_pae

__all__ = [
    "CONV_METHODS", "ENCODE_METHODS", "TIME_AXES", "PAEConfig", "PeriodicAutoencoder", "PhaseFeatures",
    "TrainedPAE", "encode_phase", "encode_phase_naive", "fft_parameters", "fit_normalizer", "pae_loss",
    "same_conv1d", "sliding_first_conv", "state_for_checkpoint", "take_velocity", "train_pae",
    "trained_from_checkpoint", "velocity", "window_times",
]
