"""pipeline/demo/take.py: a take's labels as the BEAT readers give them, and takes it refuses to make."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.demo.corpus import DEMO_TAKES
from pipeline.demo.take import DemoTake, synthesize_take
from tests.demo.synth_cache import synth


def test_labels_lie_inside_the_take_on_millisecond_times():
    happy = next(t for t in DEMO_TAKES if t.take_id == "10_kieks_0_65_65")  # BEAT takes 65-72: happiness
    s = synth(happy)
    assert s.emotion.labels == ["neutral", "happiness"] and s.emotion.scores.tolist() == [0.0, 1.0]
    assert s.emotion.starts[0] == 0.0 and s.emotion.ends[-1] == happy.duration_s
    assert s.emotion.ends[0] == s.emotion.starts[1] == round(float(s.words.starts[0]), 3)
    sem = s.semantic
    assert sem.kind == "semantic" and len(sem) >= 3
    assert (sem.starts >= 0).all() and (sem.ends <= happy.duration_s).all() and (sem.ends > sem.starts).all()
    assert (sem.starts[1:] - sem.ends[:-1] >= 2.0).all()  # 2-8 s apart
    np.testing.assert_array_equal(np.round(sem.starts, 3), sem.starts)
    assert all(bool(k) == (t not in ("beat_align", "habit")) for t, k in zip(sem.labels, sem.keywords))


def test_unknown_speaker_and_mismatched_name_are_refused():
    with pytest.raises(ValueError):
        synthesize_take(DemoTake("3_solomon_0_1_1", 3, 60.0, 1))
    with pytest.raises(ValueError, match="does not belong"):
        synthesize_take(DemoTake("2_kieks_0_1_1", 2, 60.0, 1))
