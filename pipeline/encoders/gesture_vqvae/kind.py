"""The `gesture_vqvae` encoder kind: how the registry trains, loads and encodes with a gesture VQ-VAE."""
from __future__ import annotations

from typing import TYPE_CHECKING

from pipeline.encoders.gesture_vqvae.config import VQVAEConfig
from pipeline.encoders.registry import (
    EncoderInput,
    EncoderKind,
    Fitted,
    StoredEncoder,
    TrainingSet,
    TrainRequest,
    fit_trained_model,
    register,
)
from pipeline.encoders.released import normalizer_metrics, pose_training_inputs

if TYPE_CHECKING:
    from pipeline.encoders.gesture_vqvae.model import TrainedVQVAE

# The model, training and encoding modules (torch) load inside the functions below: registering the kind, which
# every lookup of names and groups does, imports only the config.


def _fit(data: TrainingSet, request: TrainRequest) -> Fitted:
    from pipeline.encoders.gesture_vqvae.encode import code_signatures
    from pipeline.encoders.gesture_vqvae.model import state_for_checkpoint
    from pipeline.encoders.gesture_vqvae.train import train_vqvae

    fitted = fit_trained_model(VQVAEConfig, train_vqvae, state_for_checkpoint, data, request,
                               prepare=pose_training_inputs, extra_metrics=normalizer_metrics)
    fitted.n_codes = fitted.model.config.n_codes
    fitted.outputs = {"code_signatures": code_signatures(fitted.model)}
    return fitted


def _load(stored: StoredEncoder) -> TrainedVQVAE:
    from pipeline.encoders.gesture_vqvae.model import trained_from_checkpoint

    return trained_from_checkpoint(stored.state)


def _encode(trained: TrainedVQVAE, item: EncoderInput, config: dict) -> dict:
    from pipeline.encoders.gesture_vqvae.encode import encode_takes

    return {"gesture_codes": encode_takes(trained, [item.poses])[0]}


GESTURE_VQVAE = register(EncoderKind(
    name="gesture_vqvae", group="gesture", id_prefix="vq", config_type=VQVAEConfig, reads="poses",
    trains_on="poses", tables=("gesture_codes",), train_tables=("code_signatures",), fit=_fit,
    load=_load, encode=_encode, released=VQVAEConfig.released_options))
