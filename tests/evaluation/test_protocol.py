"""Protocol registry and parameters, method names, per-query seeds, and the printed tables."""
from __future__ import annotations

import json
import math
from dataclasses import fields

import numpy as np
import pytest

from pipeline.evaluation.common import MeanStd
from pipeline.evaluation.inputs import Reference, Sequences
from pipeline.evaluation.naming import (
    encoder_profile,
    encoder_profiles,
    method_label,
    profile_departures,
    profiles_line,
    query_seed,
)
from pipeline.evaluation.protocol import (
    GROUND_TRUTH,
    ScoredRow,
    format_table,
    get_protocol,
    protocol_names,
    score_methods,
)
from pipeline.motion.positions import POSITION_JOINTS
from warehouse.models import EncoderRecord


def test_every_protocol_names_its_source_and_parameters():
    assert protocol_names() == ("genea", "repr", "beat")
    genea, repr_, beat = (json.loads(json.dumps(get_protocol(n).params())) for n in protocol_names())
    assert genea["protocol"] == "genea" and "genea_numerical_evaluations" in genea["source"]
    # GENEA's Hellinger compares the all-joint "Total"; the authors' variant the wrists
    assert genea["fps"] == 60 and genea["derivative_fps"] == 60 and genea["hist_joints"] == list(POSITION_JOINTS)
    assert repr_["hist_joints"] == ["RightHand", "LeftHand"]
    assert (genea["hist_bin_width"], genea["hist_max_speed"], genea["cca_solver"]) == (1.0, 49.0, "sklearn")
    assert (genea["cca_max_iter"], genea["cca_tol"], genea["cca_min_std"]) == (1500, 1e-6, 1e-8)
    assert repr_["cca_max_iter"] == 500  # UnifiedGesture's cca.py: sklearn's default
    assert repr_["derivative_fps"] == 20.0 and repr_["hist_max_speed"] == 59.0 and repr_["clip_frames"] == 240
    assert (beat["sigma_s"], beat["order"], beat["order_fps"], beat["trim_s"], beat["onset_hop"]) == (
        0.3, 7, 30.0, 2.0, 512)
    # EMAGE's 7 frames at 30 fps: 14 frames at 60 fps, 7/30 s either side
    assert beat["order_frames"] == 14 and beat["order_window_s"] == pytest.approx(7 / 30)
    assert beat["l1div_joints"] == list(POSITION_JOINTS) and (beat["l1div_unit"], beat["srgr_unit"]) == ("m", "m")
    assert (beat["metres_per_unit"], beat["srgr_threshold_m"], beat["speed_threshold"]) == (0.01, 0.1, 0.3)
    assert len(beat["joints"]) == 14 and "protocol beat (PantoMatrix/PantoMatrix scripts/EMAGE_2024" in \
        get_protocol("beat").describe()
    with pytest.raises(ValueError, match="unknown evaluation protocol 'fgd'; choose from genea, repr, beat"):
        get_protocol("fgd")


@pytest.mark.parametrize("name", ["genea", "repr", "beat"])
def test_protocol_json_holds_every_constant(name):
    protocol = get_protocol(name)
    stored = json.loads(ScoredRow("random", protocol).params_json)
    for f in fields(protocol):  # every parameter the metrics read, JSON as it is
        value = getattr(protocol, f.name)
        assert stored[f.name] == (list(value) if isinstance(value, tuple) else value), f.name
    for key, value in protocol.derived().items():
        assert stored[key] == (list(value) if isinstance(value, tuple) else value), key
    assert (stored["protocol"], stored["source"]) == (protocol.name, protocol.source)
    # the joints another dataset lacks are left out of every joint set, L1div's included
    smplx = protocol.for_positions(tuple(j for j in POSITION_JOINTS if j not in ("Spine3", "Neck1")))
    narrowed = json.loads(ScoredRow("random", smplx).params_json)
    assert len(narrowed["available"]) == len(narrowed["joints"]) == 12
    assert len(narrowed["hist_joints" if name != "beat" else "l1div_joints"]) == (2 if name == "repr" else 12)


def _record(kind: str, profile: str, **config) -> EncoderRecord:
    return EncoderRecord(encoder_id=f"{kind}-x", kind=kind, profile=profile, config=config)


def _paper(kind: str, **changes) -> EncoderRecord:
    from pipeline.encoders.registry import encoder_kind

    config = {**encoder_kind(kind).config_type.paper().to_dict(), "seed": 3, "feature_dim": 117, **changes}
    return _record(kind, "paper", **config)


def test_qpgesture_only_with_the_papers_encoders():
    # units alone (no profiles given): as before
    assert method_label("qpgesture", "audio_units_vqwav2vec") == "qpgesture"
    assert method_label("qpgesture", "audio_units_mfcc") == "qpgesture[mfcc]"
    assert method_label("random", "audio_units_mfcc") == "random"
    small = {"gesture": _record("gesture_vqvae", "small"), "phase": _record("phase_pae", "small"),
             "audio": _record("audio_units_vqwav2vec", "small"), "text": _record("text_minilm", "loaded"),
             "fgd": _record("fgd_autoencoder", "small")}
    profiles = encoder_profiles(small)
    assert profiles == {"gesture": "small", "phase": "small", "audio": "small", "text": "loaded", "fgd": "small"}
    assert method_label("qpgesture", "audio_units_vqwav2vec", profiles) == "qpgesture[small]"
    assert method_label("qpgesture", "audio_units_mfcc", {**profiles, "audio": "default"}) == "qpgesture[small,mfcc]"
    assert method_label("no_phase", "audio_units_vqwav2vec", profiles) == "no_phase"  # baselines keep their names
    # paper-profile VQ-VAE and PAE (seed and feature_dim are per run) with fairseq's vq-wav2vec: the paper's method
    paper = {"gesture": _paper("gesture_vqvae"), "phase": _paper("phase_pae"),
             "audio": _record("audio_units_vqwav2vec", "loaded"), "text": _record("text_minilm", "loaded"), "fgd": None}
    assert encoder_profiles(paper)["gesture"] == "paper"
    assert method_label("qpgesture", "audio_units_vqwav2vec", encoder_profiles(paper)) == "qpgesture"
    assert method_label("qpgesture", "audio_units_mfcc", encoder_profiles(paper)) == "qpgesture[mfcc]"
    # paper-size encoders trained by `train --released` (profile `released`) are the released method's too
    released = {**paper, "gesture": _record("gesture_vqvae", "released"), "phase": _record("phase_pae", "released")}
    assert method_label("qpgesture", "audio_units_vqwav2vec", encoder_profiles(released)) == "qpgesture"
    # mixed profiles name each search encoder's
    mixed = encoder_profiles({**paper, "phase": _record("phase_pae", "small")})
    assert method_label("qpgesture", "audio_units_vqwav2vec", mixed) == \
        "qpgesture[gesture=paper,phase=small,audio=loaded]"
    # `--profile paper --steps 2000` is not the paper's VQ-VAE
    short = _paper("gesture_vqvae", steps=2000)
    assert profile_departures(short) == {"steps": (2000, 100_000)} and encoder_profile(short) == "custom"
    assert method_label("qpgesture", "audio_units_vqwav2vec",
                        encoder_profiles({**paper, "gesture": short})) == "qpgesture[gesture=custom,phase=paper,audio=loaded]"


def test_the_table_header_says_which_profiles_ran():
    small = {"gesture": _record("gesture_vqvae", "small"), "phase": _record("phase_pae", "small"),
             "audio": _record("audio_units_vqwav2vec", "small"), "text": _record("text_minilm", "loaded"),
             "fgd": None}
    line = profiles_line(small)
    assert line == ("encoder profiles (not the paper's encoders): gesture small, phase small, "
                    "audio small (audio_units_vqwav2vec), text loaded, fgd none")
    paper = {"gesture": _paper("gesture_vqvae", steps=2000), "phase": _paper("phase_pae"),
             "audio": _record("audio_units_vqwav2vec", "loaded")}
    assert profiles_line(paper) == ("encoder profiles (not the paper's encoders): gesture custom (paper profile "
                                    "with steps 2000 instead of 100000), phase paper, audio loaded "
                                    "(audio_units_vqwav2vec)")
    assert profiles_line({**paper, "gesture": _paper("gesture_vqvae")}).startswith("encoder profiles (paper encoders)")
    row = ScoredRow("qpgesture[small]", get_protocol("genea"), {"jerk": MeanStd(1.0, 0.0)})
    text = format_table([row], caption=line).splitlines()
    assert text[0] == line and text[1].startswith("Name ") and text[3].startswith("qpgesture[small]")


def test_each_query_gets_its_own_seed():
    a, b = query_seed(0, "2_scott_0_1_1", 0, 1800, "random"), query_seed(0, "10_kieks_0_1_1", 0, 1800, "random")
    assert a != b and a == query_seed(0, "2_scott_0_1_1", 0, 1800, "random") and 0 <= a < 2 ** 32
    assert query_seed(1, "2_scott_0_1_1", 0, 1800, "random") != a


def _smooth(rng: np.random.Generator, frames: int = 300) -> np.ndarray:
    t = np.arange(frames)[:, None, None] / 60
    return 3.0 * np.sin(2 * np.pi * rng.uniform(0.3, 1.5, (1, 14, 3)) * t + rng.uniform(0, 6, (1, 14, 3)))


def test_ground_truth_against_itself_and_the_tables():
    rng = np.random.default_rng(0)
    truth = Sequences([_smooth(rng), _smooth(rng)], fgd_features=rng.normal(size=(8, 4)), fgd_raw=rng.normal(size=(8, 30)))
    gen = Sequences([_smooth(rng), _smooth(rng)], fgd_features=rng.normal(1.0, 1.0, (8, 4)),
                    fgd_raw=rng.normal(size=(8, 30)))
    ref = Reference(truth, audio=[], semantic=[], mean_speed=None)
    rows = score_methods(get_protocol("genea"), {"qpgesture[mfcc]": gen}, ref)
    assert [r.method for r in rows] == [GROUND_TRUTH, "qpgesture[mfcc]"]
    gt, mine = rows[0], rows[1]
    assert gt.value("hellinger") == 0.0 and gt.value("fgd") == 0.0 and gt.value("fgd_raw") == 0.0
    assert gt.value("global_cca") == pytest.approx(1.0, abs=1e-6) and gt.value("cca") == pytest.approx(1.0, abs=1e-6)
    assert mine.value("fgd") > 1.0 and 0.0 < mine.value("hellinger") <= 1.0
    assert math.isnan(mine.value("srgr")) and math.isnan(mine.std("global_cca"))  # not a genea metric / no std
    text = format_table(rows).splitlines()
    assert text[0].split("|")[0].strip() == "Name" and "FGD raw" in text[0]
    assert text[2].startswith("Ground Truth") and text[3].startswith("qpgesture[mfcc]")
    assert len({len(line) for line in text}) == 1  # columns line up
    beat = score_methods(get_protocol("beat"), {"random": gen}, ref)
    assert math.isnan(beat[1].value("beat_align")) and math.isnan(beat[1].value("srgr"))  # no audio, no labels
    assert format_table(beat).splitlines()[3].split("|")[1].strip() == "-"
    with pytest.raises(ValueError, match="one protocol"):
        format_table([rows[0], beat[1]])


def test_mean_std_cells():
    row = ScoredRow("random", get_protocol("genea"), {"jerk": MeanStd(4514.912, 12.5)})
    assert "4514.91 ± 12.50" in format_table([row])
