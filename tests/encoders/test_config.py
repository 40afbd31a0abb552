"""ModelConfig.from_dict: a stored config that predates a field restores with that field's legacy default."""
from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, ClassVar

import pytest

from pipeline.encoders.config import ModelConfig
from pipeline.encoders.gesture_vqvae import VQVAEConfig
from pipeline.encoders.phase_pae import PAEConfig
from pipeline.encoders.vqwav2vec import VqWav2VecConfig, VqWav2VecTrainConfig


@dataclass(frozen=True)
class _Versioned(ModelConfig):
    RENAMED_KEYS: ClassVar[Mapping[str, str]] = {"old_size": "size"}
    LEGACY_DEFAULTS: ClassVar[Mapping[str, Any]] = {"mode": "earlier"}

    size: int = 1
    mode: str = "current"  # added later: stored configs without it were made the "earlier" way


def test_a_stored_dict_without_a_newer_field_takes_its_legacy_default():
    assert _Versioned.from_dict({"size": 3}) == _Versioned(size=3, mode="earlier")
    assert _Versioned.from_dict({"old_size": 4}) == _Versioned(size=4, mode="earlier")  # renamed and legacy at once
    assert _Versioned.from_dict({"size": 3, "mode": "current"}) == _Versioned(size=3, mode="current")
    assert _Versioned().mode == "current"  # a new config keeps the field's own default
    assert _Versioned.from_dict(_Versioned().to_dict()) == _Versioned()
    with pytest.raises(ValueError, match="unknown _Versioned keys"):
        _Versioned.from_dict({"size": 3, "typo": 1})


def test_gesture_vqvae_config_stored_before_encode_scope_and_signature_space():
    stored = {k: v for k, v in VQVAEConfig.small().to_dict().items() if k not in ("encode_scope", "signature_space")}
    old = VQVAEConfig.from_dict(stored)
    assert old.encode_scope == "take" and old.signature_space == "features"
    new = VQVAEConfig.small()
    assert new.encode_scope == "window" and new.signature_space == "normalised"


def test_phase_pae_config_stored_before_latent_batchnorm_and_under_the_old_width_name():
    stored = {k: v for k, v in PAEConfig.small().to_dict().items() if k not in ("latent_batchnorm", "feature_dim")}
    old = PAEConfig.from_dict({**stored, "n_features": 117})
    assert old.latent_batchnorm is False and old.feature_dim == 117
    assert PAEConfig.small().latent_batchnorm is True


def test_every_config_uses_the_one_from_dict():
    # each config declares its legacy defaults as data; none restores stored dicts its own way
    for config_type in (VQVAEConfig, PAEConfig, VqWav2VecConfig, VqWav2VecTrainConfig):
        assert "from_dict" not in vars(config_type), config_type.__name__
    assert dict(VQVAEConfig.LEGACY_DEFAULTS) == {"encode_scope": "take", "signature_space": "features"}
    assert dict(PAEConfig.LEGACY_DEFAULTS) == {"latent_batchnorm": False}
