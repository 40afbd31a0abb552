"""Tests for pipeline.encoders.vqwav2vec: fairseq-layout checkpoints, safe loading, codes and their geometry."""
from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest
import torch
import torch.nn.functional as F
from torch import nn

from pipeline.contract import AUDIO_HOP, AUDIO_RECEPTIVE_FIELD, STEPS_PER_WINDOW
from pipeline.encoders.audio_windows import step_count
from pipeline.encoders.vqwav2vec import (
    CheckpointError,
    VqWav2Vec,
    VqWav2VecConfig,
    checkpoint,
    encode_units_vqwav2vec,
    load_vqwav2vec,
)
from tests.encoders.vqwav2vec_fixtures import make_random_checkpoint, official_shapes

SR = 16000
SMALL = 32  # channels of the fast test models; 512 is the official width


def speechy(seconds: float, seed: int = 0) -> np.ndarray:
    """Harmonics with a gliding pitch plus a little noise."""
    t = np.arange(int(SR * seconds)) / SR
    phase = 2 * np.pi * np.cumsum(150 + 40 * np.sin(2 * np.pi * 0.5 * t)) / SR
    rng = np.random.default_rng(seed)
    return (0.1 * sum(np.sin(k * phase) / k for k in range(1, 8))
            + 0.01 * rng.standard_normal(t.size)).astype(np.float32)


def reference_indices(state: dict[str, torch.Tensor], args: dict, wav: torch.Tensor) -> torch.Tensor:
    """Codes computed straight from fairseq's key names with functional ops, as fairseq's forward does."""
    act = F.gelu if args["activation"] == "gelu" else F.relu
    x = wav.unsqueeze(1)
    for i, (_, _, stride) in enumerate(ast.literal_eval(args["conv_feature_layers"])):
        x = F.conv1d(x, state[f"feature_extractor.conv_layers.{i}.0.weight"], stride=stride)
        x = act(F.group_norm(x, 1, state[f"feature_extractor.conv_layers.{i}.2.weight"],
                             state[f"feature_extractor.conv_layers.{i}.2.bias"]))
    if args["log_compression"]:
        x = (x.abs() + 1).log()
    groups, n_vars = args["vq_groups"], args["vq_vars"]
    bsz, dim, tsz = x.shape
    if "vector_quantizer.vars" in state:
        h = x.transpose(1, 2).reshape(-1, dim)
        depth = args["vq_depth"]
        for i in range(depth - 1):
            h = act(F.linear(h, state[f"vector_quantizer.weight_proj.{i}.0.weight"],
                             state[f"vector_quantizer.weight_proj.{i}.0.bias"]))
        h = F.linear(h, state[f"vector_quantizer.weight_proj.{depth - 1}.weight"],
                     state[f"vector_quantizer.weight_proj.{depth - 1}.bias"])
        return h.view(bsz * tsz * groups, -1).argmax(-1).view(bsz, tsz, groups)
    ze = F.conv1d(x, state["vector_quantizer.projection.0.weight"], groups=groups)
    ze = F.group_norm(ze, groups, state["vector_quantizer.projection.1.weight"],
                      state["vector_quantizer.projection.1.bias"])
    emb = state["vector_quantizer.embedding"].expand(n_vars, groups, dim // groups)
    ze_ = ze.view(bsz, groups, dim // groups, tsz).permute(0, 3, 1, 2)
    d = (ze_.unsqueeze(0) - emb.unsqueeze(1).unsqueeze(1)).norm(dim=-1, p=2)
    return d.argmin(dim=0)


def _raw(path: Path) -> dict:
    """Our own fixture file, read in full (trusted: the test wrote it)."""
    return torch.load(path, weights_only=False)


@pytest.mark.parametrize("kind", ["gumbel", "kmeans"])
def test_official_shapes_load_and_encode(tmp_path: Path, kind: str) -> None:
    path = make_random_checkpoint(tmp_path / f"{kind}.pt", kind=kind, activation="gelu", log_compression=False)
    model = load_vqwav2vec(path, trust_checkpoint=True)
    expected = {k for k in official_shapes(kind) if k.startswith(("feature_extractor", "vector_quantizer"))}
    assert set(model.state_dict()) == expected
    assert model.kind == model.config.vq_type == kind and model.config.activation == "gelu"
    units = encode_units_vqwav2vec(model, speechy(6.0))
    assert units.shape == (2, STEPS_PER_WINDOW, 2) and units.dtype == np.int16
    assert units.min() >= 0 and units.max() < 320


@pytest.mark.parametrize("kind", ["gumbel", "kmeans"])
@pytest.mark.parametrize("activation,log_compression", [("relu", True), ("gelu", False)])
def test_codes_match_a_functional_fairseq_reference(tmp_path: Path, kind: str, activation: str,
                                                    log_compression: bool) -> None:
    path = make_random_checkpoint(tmp_path / "c.pt", kind=kind, seed=3, activation=activation,
                                  log_compression=log_compression, channels=SMALL, combine_groups=kind == "gumbel")
    raw = _raw(path)
    wav = torch.from_numpy(np.stack([speechy(4.0, 1), speechy(4.0, 2)]))
    with torch.inference_mode():
        ours = load_vqwav2vec(path, trust_checkpoint=True)(wav)
        ref = reference_indices(raw["model"], vars(raw["args"]), wav)
    assert ours.shape == (2, STEPS_PER_WINDOW, 2)
    torch.testing.assert_close(ours, ref, rtol=0, atol=0)


def test_refuses_pickled_objects_without_trust(tmp_path: Path) -> None:
    path = make_random_checkpoint(tmp_path / "official_like.pt", channels=SMALL)
    with pytest.raises(CheckpointError) as err:
        load_vqwav2vec(path)
    message = str(err.value)
    assert "--trust-checkpoint" in message and "argparse.Namespace" in message
    assert "weights_only" in message and str(path) in message


def test_namespace_and_numpy_need_only_weights_only_with_trust(tmp_path: Path, monkeypatch) -> None:
    path = make_random_checkpoint(tmp_path / "official_like.pt", channels=SMALL)
    # the restricted unpickler is the last resort; Namespace + numpy scalars must not need it
    monkeypatch.setattr(checkpoint, "_RestrictedPickleModule", None)
    assert load_vqwav2vec(path, trust_checkpoint=True).config.vq_type == "gumbel"


def test_cfg_dict_checkpoint_needs_no_trust(tmp_path: Path) -> None:
    path = make_random_checkpoint(tmp_path / "cfg.pt", kind="kmeans", args_format="cfg", normalize=True,
                                  channels=SMALL)
    model = load_vqwav2vec(path)
    assert model.config.normalize and model.config.log_compression


def test_legacy_format_and_fairseq_objects_load_with_trust(tmp_path: Path) -> None:
    plain = make_random_checkpoint(tmp_path / "plain.pt", channels=SMALL, seed=4)
    odd = make_random_checkpoint(tmp_path / "odd.pt", channels=SMALL, seed=4, legacy_format=True,
                                 fairseq_object=True)
    with pytest.raises(CheckpointError, match="--trust-checkpoint"):
        load_vqwav2vec(odd)
    audio = speechy(4.5, 3)
    np.testing.assert_array_equal(encode_units_vqwav2vec(load_vqwav2vec(odd, trust_checkpoint=True), audio),
                                  encode_units_vqwav2vec(load_vqwav2vec(plain, trust_checkpoint=True), audio))


def test_refuses_code_globals_even_with_trust(tmp_path: Path) -> None:
    path = make_random_checkpoint(tmp_path / "evil.pt", channels=SMALL, exploit=True)
    with pytest.raises(CheckpointError, match="refused even with --trust-checkpoint.*getcwd"):
        load_vqwav2vec(path, trust_checkpoint=True)


def test_wrong_shaped_key_is_named(tmp_path: Path) -> None:
    key = "feature_extractor.conv_layers.3.0.weight"
    path = make_random_checkpoint(tmp_path / "bad.pt", channels=SMALL, state_overrides={key: torch.zeros(SMALL, SMALL, 3)})
    with pytest.raises(CheckpointError) as err:
        load_vqwav2vec(path, trust_checkpoint=True)
    message = str(err.value)
    assert key in message and str((SMALL, SMALL, 3)) in message and str((SMALL, SMALL, 4)) in message
    assert str(path) in message


def test_missing_and_unexpected_keys_are_named(tmp_path: Path) -> None:
    path = make_random_checkpoint(tmp_path / "c.pt", kind="kmeans", channels=SMALL)
    raw = _raw(path)
    del raw["model"]["vector_quantizer.projection.1.bias"]
    torch.save(raw, tmp_path / "missing.pt")
    with pytest.raises(CheckpointError, match="missing key 'vector_quantizer.projection.1.bias'"):
        load_vqwav2vec(tmp_path / "missing.pt", trust_checkpoint=True)
    raw = _raw(path)
    raw["model"]["vector_quantizer.projection.2.weight"] = torch.zeros(3)
    torch.save(raw, tmp_path / "extra.pt")
    with pytest.raises(CheckpointError, match="unexpected key 'vector_quantizer.projection.2.weight'"):
        load_vqwav2vec(tmp_path / "extra.pt", trust_checkpoint=True)


def test_not_a_checkpoint(tmp_path: Path) -> None:
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"this is not a checkpoint")
    for trust in (False, True):
        with pytest.raises(CheckpointError, match="not a readable torch checkpoint"):
            load_vqwav2vec(junk, trust_checkpoint=trust)
    with pytest.raises(CheckpointError, match="no such checkpoint"):
        load_vqwav2vec(tmp_path / "absent.pt")
    torch.save({"model": {"feature_extractor.conv_layers.0.0.weight": torch.zeros(1)}, "args": None,
                "cfg": {"model": {}}}, tmp_path / "w2v.pt")
    with pytest.raises(CheckpointError, match="not a vq-wav2vec"):
        load_vqwav2vec(tmp_path / "w2v.pt")


def test_state_round_trip_reproduces_indices(tmp_path: Path) -> None:
    model = load_vqwav2vec(make_random_checkpoint(tmp_path / "c.pt", channels=SMALL, seed=9), trust_checkpoint=True)
    torch.save(model.to_state(), tmp_path / "state.pt")
    audio = speechy(5.0, 4)
    ref = encode_units_vqwav2vec(model, audio)
    restored = VqWav2Vec.from_state(torch.load(tmp_path / "state.pt", weights_only=True))
    assert restored.config == model.config
    np.testing.assert_array_equal(encode_units_vqwav2vec(restored, audio), ref)
    # the converted file needs no trust: it holds only tensors and primitives
    np.testing.assert_array_equal(encode_units_vqwav2vec(load_vqwav2vec(tmp_path / "state.pt"), audio), ref)


def test_receptive_field_and_stride_by_impulse() -> None:
    config = VqWav2VecConfig(conv_layers=tuple((SMALL, k, s) for _, k, s in VqWav2VecConfig().conv_layers),
                             activation="relu", log_compression=True)
    assert (config.receptive_field, config.stride) == (AUDIO_RECEPTIVE_FIELD, AUDIO_HOP)
    torch.manual_seed(0)
    model = VqWav2Vec(config).eval()
    for layer in model.feature_extractor.conv_layers:
        layer[2] = nn.Identity()  # chunk-wide GroupNorm would spread any change to every step
    silence = torch.zeros(1, 64000)
    with torch.inference_mode():
        base = model.features(silence)
        for p in (0, 159, 160, 464, 465, 20000, 63999):
            wav = silence.clone()
            wav[0, p] = 1.0
            changed = (model.features(wav) != base).any(dim=1)[0].nonzero().flatten().tolist()
            assert changed == [t for t in range(STEPS_PER_WINDOW) if AUDIO_HOP * t <= p < AUDIO_HOP * t + AUDIO_RECEPTIVE_FIELD], p


def test_group_norm_makes_codes_depend_on_the_whole_window() -> None:
    torch.manual_seed(1)
    model = VqWav2Vec(VqWav2VecConfig(conv_layers=tuple((SMALL, k, s) for _, k, s in
                                                        VqWav2VecConfig().conv_layers))).eval()
    wav = torch.from_numpy(speechy(4.0, 5))[None]
    louder_end = wav.clone()
    louder_end[0, 60000:] *= 10
    with torch.inference_mode():
        diff = (model.features(wav) != model.features(louder_end)).any(dim=1)[0]
    assert diff[:100].all()  # steps far from the change still move: normalisation is chunk-wide


def test_output_length_is_the_step_formula() -> None:
    model = VqWav2Vec(VqWav2VecConfig(conv_layers=tuple((8, k, s) for _, k, s in
                                                        VqWav2VecConfig().conv_layers))).eval()
    with torch.inference_mode():
        for n in (465, 466, 624, 625, 1000, 4321, 64000):
            assert model(torch.randn(1, n)).shape[1] == step_count(n)


def test_normalize_option_removes_offset_and_gain(tmp_path: Path) -> None:
    path = make_random_checkpoint(tmp_path / "n.pt", channels=SMALL, args_format="cfg", normalize=True)
    model = load_vqwav2vec(path)
    audio = speechy(4.0, 6)
    ref = encode_units_vqwav2vec(model, audio)
    shifted = encode_units_vqwav2vec(model, (audio + 0.3) * np.float32(2.0))
    assert (shifted == ref).mean() > 0.99


def test_conv_layer_expressions_are_parsed_without_eval(tmp_path: Path) -> None:
    raw = _raw(make_random_checkpoint(tmp_path / "c.pt", channels=SMALL))
    raw["args"].conv_feature_layers = f"[({SMALL}, 10, 5)] + [({SMALL}, 8, 4)] + [({SMALL}, 4, 2)] * 3 + " \
                                      f"[({SMALL}, 1, 1)] * 3"
    torch.save(raw, tmp_path / "expr.pt")
    assert load_vqwav2vec(tmp_path / "expr.pt", trust_checkpoint=True).config.conv_layers == \
        tuple((SMALL, k, s) for _, k, s in VqWav2VecConfig().conv_layers)
    for evil in ("__import__('os').getcwd()", "[(8, 1, 1)] * 10000000000"):
        raw["args"].conv_feature_layers = evil
        torch.save(raw, tmp_path / "evil_expr.pt")
        with pytest.raises(CheckpointError, match="cannot parse conv_feature_layers"):
            load_vqwav2vec(tmp_path / "evil_expr.pt", trust_checkpoint=True)


def test_absent_options_take_fairseq_argparse_defaults(tmp_path: Path) -> None:
    raw = _raw(make_random_checkpoint(tmp_path / "c.pt", channels=SMALL, activation="gelu", log_compression=True))
    del raw["args"].activation, raw["args"].log_compression  # fairseq dropped unset options (SUPPRESS)
    raw["args"].residual_scale = None
    torch.save(raw, tmp_path / "sparse_args.pt")
    config = load_vqwav2vec(tmp_path / "sparse_args.pt", trust_checkpoint=True).config
    assert (config.activation, config.log_compression, config.residual_scale) == ("relu", False, 0.5)


def test_registering_a_checkpoint_keeps_its_weights_in_the_warehouse_state(tmp_path: Path) -> None:
    from pipeline.encoders.registry import StoredEncoder, TrainRequest, encoder_kind, pack_checkpoint

    path = make_random_checkpoint(tmp_path / "vq-wav2vec.pt", channels=SMALL, seed=5)
    kind = encoder_kind("audio_units_vqwav2vec")
    with pytest.raises(CheckpointError, match="--trust-checkpoint"):
        kind.fit(None, TrainRequest(checkpoint=str(path)))
    fitted = kind.fit(None, TrainRequest(checkpoint=str(path), trust_checkpoint=True))
    assert fitted.profile == "loaded" and fitted.config["source"] == str(path) and len(fitted.weights_sha256) == 64
    # the stored state needs no trust and no user file: delete the file, load from the state alone
    torch.save(pack_checkpoint("audio_units_vqwav2vec", fitted.state), tmp_path / "w2v-stored.pt")
    audio = speechy(5.0, 2)
    expected = encode_units_vqwav2vec(load_vqwav2vec(path, trust_checkpoint=True), audio)
    path.unlink()
    state = torch.load(tmp_path / "w2v-stored.pt", weights_only=True)["state"]
    loaded = kind.load(StoredEncoder("w2v-x", fitted.config, state, None, fitted.weights_sha256))
    np.testing.assert_array_equal(encode_units_vqwav2vec(loaded, audio), expected)
    # the warehouse file itself drops into --vqwav2vec; another kind's file is refused by name
    np.testing.assert_array_equal(encode_units_vqwav2vec(load_vqwav2vec(tmp_path / "w2v-stored.pt"), audio), expected)
    torch.save(pack_checkpoint("phase_pae", {"w": torch.zeros(1)}), tmp_path / "pae.pt")
    with pytest.raises(CheckpointError, match="a gesturedb phase_pae checkpoint, not a vq-wav2vec one"):
        load_vqwav2vec(tmp_path / "pae.pt")
