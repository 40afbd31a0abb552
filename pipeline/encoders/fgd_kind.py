"""The `fgd_autoencoder` encoder kind: GENEA's FGD feature extractor, trained on the split's poses.

torch loads inside the functions: registering the kind, which every lookup of names and groups does, imports
only the config.
"""
from __future__ import annotations

from dataclasses import replace
from typing import TYPE_CHECKING

import numpy as np

from pipeline.encoders.fgd_config import FGDConfig, chain_fields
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
from pipeline.motion.joint_maps import BEAT
from pipeline.motion.positions import upper_body_chain

if TYPE_CHECKING:
    from pipeline.encoders.fgd_autoencoder import TrainedFGD


def _fit(data: TrainingSet, request: TrainRequest) -> Fitted:
    width = int(np.asarray(data.clips[0]).shape[-1]) if data.clips else BEAT.pose_dim
    if width != BEAT.pose_dim:  # another dataset's joint map: positions on its first speaker's bone lengths
        sk = data.skeleton
        if sk is None or sk.joint_map.pose_dim != width or not np.abs(sk.offsets).any():
            raise ValueError(f"the FGD autoencoder needs bone lengths for these {width}-value poses, and the "
                             f"training speakers' skeleton has none (BEAT2: ingest with --smplx-model)")
        chain = upper_body_chain(sk.names, sk.parents, sk.offsets, joint_map=sk.joint_map)
        request = replace(request, options={**request.options, **chain_fields(chain)})
    from pipeline.encoders.fgd_autoencoder import state_for_checkpoint, train_fgd

    return fit_trained_model(FGDConfig, train_fgd, state_for_checkpoint, data, request)


def _load(stored: StoredEncoder) -> TrainedFGD:
    from pipeline.encoders.fgd_autoencoder import trained_from_checkpoint

    return trained_from_checkpoint(stored.state)


def _encode(trained: TrainedFGD, item: EncoderInput, config: dict) -> dict:
    return {}  # no per-take table: evaluate embeds the windows it scores


FGD_AUTOENCODER = register(EncoderKind(
    name="fgd_autoencoder", group="fgd", id_prefix="fgd", config_type=FGDConfig, reads="poses", trains_on="poses",
    tables=(), fit=_fit, load=_load, encode=_encode))
