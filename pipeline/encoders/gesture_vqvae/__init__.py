"""Gesture VQ-VAE (QPGesture / Bailando): 8-frame gesture units of 135-d rotation-matrix frames as codes.

One module per job: `config` (VQVAEConfig), `model` (the network, the trained model and its checkpoint
state), `train` (train_vqvae), `encode` (codes, decoding, signatures) and `kind` (the registry's
`gesture_vqvae` kind, which `pipeline.encoders.registry` imports). The names below are the package's
public API, so callers import them from here.
"""
from __future__ import annotations

from pipeline.encoders.lazy_exports import lazy_exports

# public name -> the submodule it lives in; imported on first use, so the registry's import of `kind` loads no torch
_EXPORTS = {
    "ENCODE_SCOPES": "config", "SIGNATURE_SPACES": "config", "VQVAEConfig": "config", "SIGNATURE_REPEATS": "encode",
    "code_signatures": "encode", "decode_codes": "encode", "encode_takes": "encode", "encode_takes_whole": "encode",
    "signatures_as_features": "encode", "window_plan": "encode", "EMACodebook": "model", "GestureVQVAE": "model",
    "TrainedVQVAE": "model", "state_for_checkpoint": "model", "trained_from_checkpoint": "model",
    "fit_normalizer": "pipeline.encoders.normalizer", "train_vqvae": "train", "window_batches": "train",
}
__all__ = list(_EXPORTS)
__getattr__ = lazy_exports(__name__, _EXPORTS)
