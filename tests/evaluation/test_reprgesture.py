"""The Repr variant: kinetic features, diversity in feature and raw space, Bailando's beat-align score."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.evaluation.inputs import Reference, Sequences
from pipeline.evaluation.reprgesture import (
    ReprProtocol,
    audio_beats,
    beat_align_score,
    feature_diversity,
    kinetic_features,
    mean_joint_speed,
    motion_beats,
    raw_diversity,
)
from tests.evaluation.clicks import click_track

FPS = 60


def test_kinetic_features_of_uniform_and_accelerated_motion():
    # Joint 0 moves at 3 cm/s along x (horizontal): every averaged velocity is exactly 3, no acceleration.
    # Joint 1 falls as y = t^2: steps h^2 (2k - 1), so the mean step over k in [lo, hi] is h^2 (lo + hi - 1) and
    # the averaged velocity h (lo + hi - 1); every second difference is 2 h^2: acceleration exactly 2.
    n, h = 12, 1 / FPS
    t = np.arange(n) * h
    p = np.zeros((n, 2, 3))
    p[:, 0, 0] = 3 * t
    p[:, 1, 1] = t ** 2
    feats = kinetic_features(p, FPS, up_axis=1, window=2).reshape(2, 3)
    assert feats[0] == pytest.approx([9.0, 0.0, 0.0], abs=1e-9)
    i = np.arange(1, n)
    lo, hi = np.maximum(1, i - 2), np.minimum(n - 1, i + 2)
    ke_v = np.mean((h * (lo + hi - 1)) ** 2)
    assert feats[1] == pytest.approx([0.0, ke_v, 2.0], rel=1e-9, abs=1e-9)


def test_feature_diversity_normalises_by_the_truth():
    # truth features 0 and 2: mean 1, std 1; generated 0 and 2 -> -1 and 1: distance 2
    assert feature_diversity(np.array([[0.0], [2.0]]), np.array([[0.0], [2.0]])) == pytest.approx(2.0)
    # three generated points 0, 3, 6 against truth (0, 2): normalised -1, 2, 5: pairs 3, 6, 3
    assert feature_diversity(np.array([[0.0], [3.0], [6.0]]), np.array([[0.0], [2.0]])) == pytest.approx(4.0)


def test_raw_diversity_and_clips():
    assert raw_diversity([np.zeros((4, 2, 3)), np.ones((4, 2, 3))]) == pytest.approx(math.sqrt(24.0))
    p = np.zeros((10, 14, 3))
    p[5:, 0, 0] = 1.0  # two 5-frame clips differing in 5 coordinates by 1
    div = ReprProtocol(clip_frames=5).diversity(Sequences([p]), Reference(Sequences([p])))
    assert div[1] == pytest.approx(math.sqrt(5.0))
    assert all(math.isnan(v) for v in ReprProtocol(clip_frames=10).diversity(Sequences([p]), Reference(Sequences([p]))))


def test_beat_align_by_hand():
    # One onset hit, one 0.05 s (one sigma) away: (1 + exp(-1/2)) / 2; extra motion beats cost nothing.
    assert beat_align_score(np.array([1.0, 9.0]), np.array([1.0, 1.05]), 0.05) == pytest.approx((1 + math.exp(-0.5)) / 2)
    assert math.isnan(beat_align_score(np.array([1.0]), np.array([]), 0.05))
    assert beat_align_score(np.array([]), np.array([1.0]), 0.05) == 0.0


def test_motion_beats_at_speed_minima():
    steps = np.arange(240)
    speed = 2.0 + np.cos(2 * np.pi * steps / 60)  # cm per frame step; minima at steps 30, 90, ...
    p = np.zeros((241, 2, 3))
    p[1:, 0, 0] = np.cumsum(speed)
    p[1:, 1, 1] = -np.cumsum(speed)
    assert mean_joint_speed(p) == pytest.approx(speed)
    assert motion_beats(p, FPS) == pytest.approx([0.5, 1.5, 2.5, 3.5])


@pytest.mark.slow
def test_audio_beats_on_click_track():
    times = np.array([0.5, 1.1, 1.75, 2.4, 3.05, 3.6])
    beats = audio_beats(click_track(times, 4.0), sr=16000, fps=FPS)
    assert beats.shape == times.shape and np.abs(beats - times).max() <= 1 / FPS + 1e-9
    assert np.allclose(beats * FPS, np.round(beats * FPS))  # on the motion frame grid
