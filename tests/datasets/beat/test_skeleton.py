"""The BEAT skeleton the package ships (pipeline.datasets.beat.skeleton): hierarchy, channels, per-speaker offsets."""
from __future__ import annotations

import json

import numpy as np
import pytest

from pipeline.datasets.beat.skeleton import (
    BEAT_CHANNEL_NAMES,
    BEAT_CHANNELS,
    BEAT_JOINT_NAMES,
    BEAT_PARENTS,
    beat_skeleton,
)
from pipeline.formats.bvh import Bvh, format_bvh

SKELETON_JSON = "fixtures/beat/derived/beat_skeleton_offsets_spk2_spk10.json"  # decoded from the real BEAT files


def test_skeleton_shape_and_speakers_share_hierarchy():
    s2, s10 = beat_skeleton(2), beat_skeleton(10)
    for s in (s2, s10):
        assert len(s.names) == 75 and s.offsets.shape == (75, 3) and s.offsets.dtype == np.float64
        assert s.parents.dtype == np.int32 and s.parents[0] == -1 and (s.parents[1:] < np.arange(1, 75)).all()
        assert s.n_channels == 228 == len(BEAT_CHANNEL_NAMES)
        assert s.end_site_parents.shape == (13,) and s.end_site_offsets.shape == (13, 3)
    assert s2.names == s10.names == BEAT_JOINT_NAMES
    assert list(s2.parents) == list(s10.parents) == list(BEAT_PARENTS)
    assert s2.channels == s10.channels == BEAT_CHANNELS
    assert BEAT_CHANNELS[0] == ("Xposition", "Yposition", "Zposition", "Xrotation", "Yrotation", "Zrotation")
    assert set(BEAT_CHANNELS[1:]) == {("Xrotation", "Yrotation", "Zrotation")}
    assert list(s2.end_site_parents) == list(s10.end_site_parents)
    assert not np.allclose(s2.offsets, s10.offsets)  # only the offsets are per speaker
    with pytest.raises(ValueError, match="no BEAT skeleton"):
        beat_skeleton(3)


def test_skeleton_offsets_equal_the_decoded_beat_values(shared_file):
    data = json.loads(shared_file(SKELETON_JSON).read_text())
    for spk in (2, 10):
        entries = data["speakers"][str(spk)]
        joints = [e for e in entries if not e["end_site"]]
        ends = [e for e in entries if e["end_site"]]
        s = beat_skeleton(spk)
        assert list(s.names) == [e["name"] for e in joints]
        assert [s.names[p] if p >= 0 else None for p in s.parents] == [e["parent"] for e in joints]
        assert [list(c) for c in s.channels] == [e["channels"] for e in joints]
        np.testing.assert_array_equal(s.offsets, [e["offset"] for e in joints])
        assert [s.names[p] for p in s.end_site_parents] == [e["parent"] for e in ends]
        np.testing.assert_array_equal(s.end_site_offsets, [e["offset"] for e in ends])
    assert list(BEAT_CHANNEL_NAMES) == data["channel_names_228"]


def test_packaged_skeleton_writes_the_hierarchy_of_the_beat_fixture(shared_file):
    # bench/parse_bvh.py writes this skeleton when ../shared is absent: it must be the real BEAT layout.
    fixture = shared_file("fixtures/beat/synthetic/beat_skeleton_spk2_synthetic_120fps.bvh").read_text()
    s = beat_skeleton(2)
    bvh = Bvh(s.names, s.parents, s.offsets, s.channels, s.end_site_parents, s.end_site_offsets, 1 / 120, 1,
              np.zeros((1, s.n_channels), np.float32))
    hierarchy = format_bvh(bvh).split("\n")[:428]  # up to MOTION
    assert hierarchy == fixture.split("\n")[:428] and fixture.split("\n")[428] == "MOTION"
