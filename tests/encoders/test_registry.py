"""The encoder registry: kinds, checkpoints, configs, and a new kind running through the flows unchanged."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from pipeline.contract import AUDIO_HOP, STEPS_PER_WINDOW
from pipeline.encoders import registry
from pipeline.encoders.audio_windows import split_windows
from pipeline.encoders.config import ModelConfig
from pipeline.encoders.registry import (
    EncoderKind,
    Fitted,
    TrainRequest,
    check_kind_names,
    kind_for_training,
    pack_checkpoint,
    unpack_checkpoint,
)


def test_every_group_has_its_kinds():
    kinds = {k.name: k for k in registry.encoder_kinds()}
    assert registry.groups() == ("gesture", "phase", "audio", "text", "fgd")
    assert {n: k.group for n, k in kinds.items()} == {
        "gesture_vqvae": "gesture", "phase_pae": "phase", "audio_units_mfcc": "audio",
        "audio_units_vqwav2vec": "audio", "text_minilm": "text", "fgd_autoencoder": "fgd"}
    assert {k.id_prefix for k in kinds.values()} == {"vq", "pae", "mfcc", "w2v", "txt", "fgd"}
    assert [k.name for k in kinds.values() if k.default] == ["audio_units_vqwav2vec"]
    # vq-wav2vec registers a fairseq file (--vqwav2vec), the text encoder a sentence-transformers folder (--text-model)
    assert [k.name for k in kinds.values() if k.takes_checkpoint] == ["audio_units_vqwav2vec", "text_minilm"]
    assert [k.name for k in kinds.values() if k.released] == ["gesture_vqvae", "phase_pae", "audio_units_vqwav2vec"]
    assert kinds["gesture_vqvae"].tables == ("gesture_codes",)
    assert kinds["gesture_vqvae"].train_tables == ("code_signatures",)
    assert kinds["text_minilm"].reads == "words" and kinds["text_minilm"].trains_on is None


def test_listing_kinds_and_the_package_names_load_no_torch():
    """Which encoders exist (every search-database load, `--kind` check and encoder lookup asks) is known
    without torch; a model's name, taken from its package, brings torch in."""
    import subprocess
    import sys

    from tests.conftest import ROOT

    code = ("import sys; from pipeline.encoders import registry; registry.groups(); "
            "[k.config_type() for k in registry.encoder_kinds() if k.config_type]; import warehouse.search_db; "
            "print('torch' in sys.modules); from pipeline.encoders.gesture_vqvae import GestureVQVAE; "
            "print('torch' in sys.modules, GestureVQVAE.__module__)")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=60)
    assert out.stdout.split() == ["False", "True", "pipeline.encoders.gesture_vqvae.model"], out.stderr
    with pytest.raises(AttributeError, match="no attribute 'Nothing'"):
        from pipeline.encoders import phase_pae

        phase_pae.Nothing  # noqa: B018


def test_audio_trains_vqwav2vec_by_default_and_mfcc_units_by_name():
    vq = kind_for_training("audio", TrainRequest())
    assert vq.name == "audio_units_vqwav2vec" and vq.trains_on == "audio"
    assert vq.needs_training_data(TrainRequest())
    mfcc = kind_for_training("audio_units_mfcc", TrainRequest())
    assert mfcc.name == "audio_units_mfcc" and mfcc.needs_training_data(TrainRequest())
    # a checkpoint file is registered by the same kind, which then reads no training audio
    named = TrainRequest(checkpoint="x.pt")
    assert kind_for_training("audio", named).name == "audio_units_vqwav2vec"
    assert kind_for_training("audio_units_vqwav2vec", named).name == "audio_units_vqwav2vec"
    assert not vq.needs_training_data(named)
    assert kind_for_training("phase_pae", TrainRequest()).name == "phase_pae"
    with pytest.raises(ValueError, match="--kind gesture takes no checkpoint"):
        kind_for_training("gesture", TrainRequest(checkpoint="x.pt"))
    with pytest.raises(ValueError, match="--kind audio_units_mfcc takes no checkpoint"):
        kind_for_training("audio_units_mfcc", named)
    with pytest.raises(ValueError, match="unknown encoder kind.*bogus.*gesture, phase, audio, text"):
        check_kind_names(["gesture", "bogus"])
    assert check_kind_names(None) == ["gesture", "phase", "audio", "text", "fgd"]


def test_checkpoint_envelope_names_its_kind():
    state = {"w": [1.0, 2.0]}
    packed = pack_checkpoint("phase_pae", state)
    assert packed["format"] == "gesturedb.encoder" and unpack_checkpoint("phase_pae", packed) == state
    with pytest.raises(ValueError, match="a phase_pae checkpoint, expected gesture_vqvae"):
        unpack_checkpoint("gesture_vqvae", packed, "m.pt")
    with pytest.raises(ValueError, match="m.pt: checkpoint version 99"):
        unpack_checkpoint("phase_pae", {**packed, "version": 99}, "m.pt")
    assert unpack_checkpoint("phase_pae", state) == state  # written before the envelope


@dataclass(frozen=True)
class _Cfg(ModelConfig):
    RENAMED_KEYS = {"old": "size"}
    size: int = 3
    layers: tuple[tuple[int, int], ...] = ((1, 2),)


def test_one_strict_from_dict_for_every_config():
    cfg = _Cfg(size=5, layers=((3, 4), (5, 6)))
    assert cfg.to_dict() == {"size": 5, "layers": [[3, 4], [5, 6]]}
    assert _Cfg.from_dict(cfg.to_dict()) == cfg
    assert _Cfg.from_dict({"old": 7}) == _Cfg(size=7)
    with pytest.raises(ValueError, match=r"unknown _Cfg keys: \['typo'\]"):
        _Cfg.from_dict({"typo": 1})


# A sixth encoder kind, written as a user would, to show that train and encode need no edits for it:
# per 10 ms step, the log energy of its 160 samples, binned at quantiles of the training audio.
def _step_energy(audio: np.ndarray) -> np.ndarray:
    windows = split_windows(audio)
    steps = windows[:, : STEPS_PER_WINDOW * AUDIO_HOP].reshape(len(windows), STEPS_PER_WINDOW, AUDIO_HOP)
    return np.log1p((steps.astype(np.float64) ** 2).sum(-1))


def _energy_units(audio: np.ndarray, edges: np.ndarray) -> np.ndarray:
    g0 = np.searchsorted(edges, _step_energy(audio))
    return np.stack([g0, np.zeros_like(g0)], -1).astype(np.int16)


def _fit(data, request):
    edges = np.quantile(np.concatenate([_step_energy(c).ravel() for c in data.clips]), np.linspace(0, 1, 9)[1:-1])
    return Fitted(edges, {"bins": 8}, identity=(edges, data.fingerprint), state={"edges": edges.tolist()})


ENERGY = EncoderKind(name="audio_units_energy", group="audio", id_prefix="nrg", reads="audio", trains_on="audio",
                     tables=("audio_units",), fit=_fit, load=lambda stored: np.asarray(stored.state["edges"]),
                     encode=lambda edges, item, config: {"audio_units": _energy_units(item.audio, edges)})


@pytest.mark.slow
def test_a_new_kind_trains_and_encodes_through_the_unchanged_flows(tmp_path, prefect_harness, monkeypatch):
    from flows.encode import run_encode
    from flows.ingest import run_ingest
    from flows.train import run_train
    from pipeline.demo.corpus import DemoTake, write_demo_corpus
    from warehouse.catalog import query
    from warehouse.features import list_takes, take_audio
    from warehouse.models import load_encoder
    from warehouse.store import Warehouse

    monkeypatch.setitem(registry._KINDS, ENERGY.name, ENERGY)
    # a kind added to a group without the default flag leaves the group's default alone
    assert kind_for_training("audio", TrainRequest()).name == "audio_units_vqwav2vec"
    takes = (DemoTake("2_scott_0_9_9", 2, 6.0, 1), DemoTake("2_scott_0_1_1", 2, 5.0, 2))
    write_demo_corpus(tmp_path / "src", takes)
    assert run_ingest(tmp_path / "src", tmp_path / "wh", workers=1, quiet=True).count("ok") == 2
    eid = run_train(tmp_path / "wh", kinds=["audio_units_energy"], quiet=True)["audio_units_energy"]
    assert eid.startswith("nrg-")
    summary = run_encode(tmp_path / "wh", kinds=["audio_units_energy"], workers=1, quiet=True)
    assert summary.count("ok") == 2 and summary.count("failed") == 0
    wh = Warehouse(tmp_path / "wh")
    row = query(wh, f"SELECT kind, train_takes FROM encoders WHERE encoder_id = '{eid}'").to_pylist()
    assert row == [{"kind": "audio_units_energy", "train_takes": 1}]  # 2_scott_0_1_1 is a test take
    # the edges were fitted on the train take's audio alone
    train_audio = take_audio(wh, "2_scott_0_9_9")
    expected_edges = np.quantile(_step_energy(train_audio).ravel(), np.linspace(0, 1, 9)[1:-1])
    edges = load_encoder(wh, "audio", eid).model
    np.testing.assert_allclose(edges, expected_edges)
    for take in list_takes(wh):
        got = query(wh, f"SELECT g0 FROM audio_units WHERE encoder_id = '{eid}' AND take_id = '{take.take_id}' "
                        "ORDER BY \"window\", step").column("g0").to_numpy()
        np.testing.assert_array_equal(got, _energy_units(take_audio(wh, take.take_id), expected_edges)[..., 0].ravel())
