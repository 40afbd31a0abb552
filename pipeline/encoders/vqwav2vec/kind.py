"""The `audio_units_vqwav2vec` encoder kind: train vq-wav2vec on the split's audio or register a user's
checkpoint file, load it back, and encode audio to units."""
from __future__ import annotations

import os
from pathlib import Path
from typing import TYPE_CHECKING

from pipeline.contract import UNITS_PER_GROUP
from pipeline.encoders.registry import (
    EncoderInput,
    EncoderKind,
    Fitted,
    StoredEncoder,
    TrainingSet,
    TrainRequest,
    register,
)
from pipeline.encoders.vqwav2vec.config import VqWav2VecConfig, VqWav2VecTrainConfig
from pipeline.formats.fingerprints import sha256_file

if TYPE_CHECKING:
    from pipeline.encoders.vqwav2vec.model import VqWav2Vec

# The model, checkpoint and encoding modules (torch) load inside the functions below: registering the kind
# imports only the configs.


def _register_checkpoint(request: TrainRequest) -> Fitted:
    """Register a user's vq-wav2vec file: load it (proving it is one) and keep its code-producing weights.

    The warehouse stores the converted state (feature extractor + quantiser, weights_only-safe) like a
    trained one, so encoding needs neither the user's file nor --trust-checkpoint again, and works where
    that file is out of reach (S3 warehouses, Dask workers on other hosts).
    """
    from pipeline.encoders.vqwav2vec.checkpoint import load_vqwav2vec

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
    from pipeline.encoders.vqwav2vec.train import fit_vqwav2vec  # the training half loads only when training

    return fit_vqwav2vec(data, request)


def _load(stored: StoredEncoder) -> VqWav2Vec:
    from pipeline.encoders.vqwav2vec.checkpoint import load_vqwav2vec
    from pipeline.encoders.vqwav2vec.model import VqWav2Vec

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
    from pipeline.encoders.vqwav2vec.encode import encode_units_vqwav2vec

    return {"audio_units": encode_units_vqwav2vec(model, item.audio)}


AUDIO_UNITS_VQWAV2VEC = register(EncoderKind(
    name="audio_units_vqwav2vec", group="audio", id_prefix="w2v", config_type=VqWav2VecConfig, reads="audio",
    trains_on="audio", tables=("audio_units",), default=True, takes_checkpoint=True, fit=_fit, load=_load,
    encode=_encode, released=VqWav2VecTrainConfig.released_options))
