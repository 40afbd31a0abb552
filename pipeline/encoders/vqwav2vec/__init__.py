"""vq-wav2vec (Baevski et al. 2020) audio units in plain torch: trained here, or loaded from fairseq checkpoints
without fairseq.

One module per job: `config` (the model's and the training's configs), `model` (feature extractor and
quantisers, the code-producing part), `checkpoint` (reading fairseq, state and warehouse files), `encode`
(units of audio), `trainer` (the training network and its loss), `train` (schedules, crops, the loop) and
`kind` (the registry's `audio_units_vqwav2vec` kind, which `pipeline.encoders.registry` imports). The names
below are the package's public API, so callers import them from here; the training modules load only when
something trains.
"""
from __future__ import annotations

from pipeline.encoders.vqwav2vec.checkpoint import CheckpointError, load_vqwav2vec
from pipeline.encoders.vqwav2vec.config import DEFAULT_CONV_LAYERS, VqWav2VecConfig, VqWav2VecTrainConfig
from pipeline.encoders.vqwav2vec.encode import encode_units_vqwav2vec
from pipeline.encoders.vqwav2vec.model import ConvFeatureExtractor, GumbelQuantizer, KmeansQuantizer, VqWav2Vec

__all__ = [
    "DEFAULT_CONV_LAYERS", "CheckpointError", "ConvFeatureExtractor", "GumbelQuantizer", "KmeansQuantizer",
    "VqWav2Vec", "VqWav2VecConfig", "VqWav2VecTrainConfig", "encode_units_vqwav2vec", "load_vqwav2vec",
]
