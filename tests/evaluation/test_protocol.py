"""Protocol registry and parameters, method names, per-query seeds, and the printed tables."""
from __future__ import annotations

import json
import math

import numpy as np
import pytest

from pipeline.evaluation.common import MeanStd
from pipeline.evaluation.inputs import Reference, Sequences
from pipeline.evaluation.naming import method_label, query_seed
from pipeline.evaluation.protocol import (
    GROUND_TRUTH,
    ScoredRow,
    format_table,
    get_protocol,
    protocol_names,
    score_methods,
)


def test_every_protocol_names_its_source_and_parameters():
    assert protocol_names() == ("genea", "repr", "beat")
    genea, repr_, beat = (json.loads(json.dumps(get_protocol(n).params())) for n in protocol_names())
    assert genea["protocol"] == "genea" and "genea_numerical_evaluations" in genea["source"]
    assert genea["fps"] == 60 and genea["derivative_fps"] == 60 and genea["hist_joints"] == ["RightHand", "LeftHand"]
    assert (genea["hist_bin_width"], genea["hist_max_speed"], genea["cca_solver"]) == (1.0, 49.0, "sklearn")
    assert repr_["derivative_fps"] == 20.0 and repr_["hist_max_speed"] == 59.0 and repr_["clip_frames"] == 240
    assert (beat["sigma_s"], beat["order"], beat["trim_s"], beat["onset_hop"]) == (0.3, 7, 2.0, 512)
    assert len(beat["joints"]) == 14 and "protocol beat (PantoMatrix" in get_protocol("beat").describe()
    with pytest.raises(ValueError, match="unknown evaluation protocol 'fgd'; choose from genea, repr, beat"):
        get_protocol("fgd")


def test_qpgesture_only_with_vq_wav2vec_units():
    assert method_label("qpgesture", "audio_units_vqwav2vec") == "qpgesture"
    assert method_label("qpgesture", "audio_units_mfcc") == "qpgesture[mfcc]"
    assert method_label("random", "audio_units_mfcc") == "random"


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
