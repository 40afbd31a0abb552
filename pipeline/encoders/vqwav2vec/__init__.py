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

from pipeline.encoders.lazy_exports import lazy_exports

# public name -> the submodule it lives in; imported on first use, so the registry's import of `kind` loads no torch
_EXPORTS = {
    "CheckpointError": "checkpoint", "load_vqwav2vec": "checkpoint", "DEFAULT_CONV_LAYERS": "config",
    "VqWav2VecConfig": "config", "VqWav2VecTrainConfig": "config", "encode_units_vqwav2vec": "encode",
    "ConvFeatureExtractor": "model", "GumbelQuantizer": "model", "KmeansQuantizer": "model", "VqWav2Vec": "model",
}
__all__ = list(_EXPORTS)
__getattr__ = lazy_exports(__name__, _EXPORTS)
