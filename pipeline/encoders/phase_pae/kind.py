"""The `phase_pae` encoder kind: how the registry trains, loads and encodes with a phase PAE."""
from __future__ import annotations

from typing import TYPE_CHECKING

from pipeline.encoders.phase_pae.config import PAEConfig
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
    from pipeline.encoders.phase_pae.model import TrainedPAE

# torch loads inside the functions below: registering the kind imports only the config.


def _fit(data: TrainingSet, request: TrainRequest) -> Fitted:
    from pipeline.encoders.phase_pae.model import state_for_checkpoint
    from pipeline.encoders.phase_pae.train import train_pae

    return fit_trained_model(PAEConfig, train_pae, state_for_checkpoint, data, request,
                             prepare=pose_training_inputs, extra_metrics=normalizer_metrics)


def _load(stored: StoredEncoder) -> TrainedPAE:
    from pipeline.encoders.phase_pae.model import trained_from_checkpoint

    return trained_from_checkpoint(stored.state)


def _encode(trained: TrainedPAE, item: EncoderInput, config: dict) -> dict:
    from pipeline.encoders.phase_pae.encode import encode_phase

    return {"phase": encode_phase(trained, item.poses)}


PHASE_PAE = register(EncoderKind(
    name="phase_pae", group="phase", id_prefix="pae", config_type=PAEConfig, reads="poses", trains_on="poses",
    tables=("phase",), fit=_fit, load=_load, encode=_encode, released=PAEConfig.released_options))
