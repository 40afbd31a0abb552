"""Gesture VQ-VAE (QPGesture / Bailando): 8-frame gesture units of 135-d rotation-matrix frames as codes.

One module per job: `config` (VQVAEConfig), `model` (the network, the trained model and its checkpoint
state), `train` (train_vqvae), `encode` (codes, decoding, signatures) and `kind` (the registry's
`gesture_vqvae` kind, which `pipeline.encoders.registry` imports). The names below are the package's
public API, so callers import them from here.
"""
from __future__ import annotations

from pipeline.encoders.gesture_vqvae.config import ENCODE_SCOPES, SIGNATURE_SPACES, VQVAEConfig
from pipeline.encoders.gesture_vqvae.encode import (
    SIGNATURE_REPEATS,
    code_signatures,
    decode_codes,
    encode_takes,
    encode_takes_whole,
    signatures_as_features,
    window_plan,
)
from pipeline.encoders.gesture_vqvae.model import (
    EMACodebook,
    GestureVQVAE,
    TrainedVQVAE,
    state_for_checkpoint,
    trained_from_checkpoint,
)
from pipeline.encoders.gesture_vqvae.train import train_vqvae, window_batches
from pipeline.encoders.normalizer import fit_normalizer  # the normaliser train_vqvae fits, for callers building models

__all__ = [
    "ENCODE_SCOPES", "SIGNATURE_REPEATS", "SIGNATURE_SPACES", "EMACodebook", "GestureVQVAE", "TrainedVQVAE",
    "VQVAEConfig", "code_signatures", "decode_codes", "encode_takes", "encode_takes_whole", "fit_normalizer",
    "signatures_as_features", "state_for_checkpoint", "train_vqvae", "trained_from_checkpoint", "window_batches",
    "window_plan",
]
