"""BEAT's BeatAlign (sigma, order, threshold, trimming), L1div and SRGR against hand-computed values."""
from __future__ import annotations

import math

import numpy as np
import pytest

from pipeline.evaluation.beat import (
    BeatProtocol,
    joint_beats,
    joint_speeds,
    l1_divergence,
    mean_speeds,
    onset_times,
    semantic_weights,
    sequence_beat_align,
    srgr_rate,
)
from pipeline.evaluation.inputs import Reference, Sequences
from tests.evaluation.clicks import click_track

FPS = 60


def _swinging(amplitude: float, seconds: float = 6.0, joints: int = 1) -> np.ndarray:
    """x(t) = t + amplitude sin(2 pi t) / (2 pi): speed 1 + amplitude cos(2 pi t), minima at t = k + 0.5 s."""
    t = np.arange(int(seconds * FPS)) / FPS
    p = np.zeros((t.size, joints, 3))
    p[:, :, 0] = (t + amplitude * np.sin(2 * np.pi * t) / (2 * np.pi))[:, None]
    return p


def test_central_difference_speeds():
    p = np.zeros((4, 1, 3))
    p[:, 0, 0] = [0.0, 1.0, 3.0, 6.0]
    # ends one-sided (1, 3), inside (3 - 0) / 2 and (6 - 1) / 2; times the frame rate
    assert joint_speeds(p, 10)[:, 0].tolist() == pytest.approx([10.0, 15.0, 25.0, 30.0])
    assert mean_speeds([p], 10).tolist() == pytest.approx([20.0])


def test_joint_beats_order_threshold_and_trimming():
    p = _swinging(0.5)
    # untrimmed: minima at 0.5 .. 5.5 s (normalised speed 0.5 > 0.3)
    assert joint_beats(p, np.ones(1), FPS, order=7)[0] == pytest.approx([0.5, 1.5, 2.5, 3.5, 4.5, 5.5])
    # 2 s trimmed at both ends: frames 120 .. 239 remain, their minima at 2.5 and 3.5 s, i.e. 0.5 and 1.5 s in
    assert joint_beats(p, np.ones(1), FPS, order=7, trim_frames=2 * FPS)[0] == pytest.approx([0.5, 1.5])
    # a deeper swing reaches 0.1 x the mean speed at its minima: under the 0.3 threshold, no beat survives
    assert joint_beats(_swinging(0.9), np.ones(1), FPS, order=7)[0].size == 0
    # dividing by a mean speed of 0.1 lifts the same minima to 1.0: they count again
    assert joint_beats(_swinging(0.9), np.full(1, 0.1), FPS, order=7)[0].size == 6


def test_sequence_score_is_the_mean_over_joints():
    onsets = np.array([1.0, 1.3])
    beats = [np.array([1.0]), np.array([5.0])]  # joint 2 far from both onsets: exp(-16 / 0.18) ~ 0
    expected = ((1 + math.exp(-0.09 / (2 * 0.09))) / 2 + 0.0) / 2  # sigma 0.3: d = 0.3 scores exp(-1/2)
    assert sequence_beat_align(beats, onsets, 0.3) == pytest.approx(expected, abs=1e-12)
    assert math.isnan(sequence_beat_align(beats, np.array([]), 0.3))


def _by_hand(onsets: np.ndarray, beats: np.ndarray, sigma: float = 0.3) -> float:
    d = np.abs(onsets[:, None] - beats[None, :]).min(axis=1)
    return float(np.mean(np.exp(-d ** 2 / (2 * sigma ** 2))))


def test_protocol_beat_align_skips_the_first_and_last_two_seconds():
    p = _swinging(0.5, joints=14)
    # clicks on the beats at 2.5 and 3.5 s, plus one at 1.0 and one at 5.0 s, between beats, in the trimmed parts
    audio = click_track(np.array([1.0, 2.5, 3.5, 5.0]), 6.0)
    full, cut = onset_times(audio, 16000, 512, 0.0), onset_times(audio, 16000, 512, 2.0)
    # trimming the audio shifts the onsets inside 2 .. 4 s to 0 .. 2 s and drops the others (librosa's 32 ms hops)
    inside = full[(full > 2) & (full < 4)] - 2
    assert cut.size >= 2 and np.abs(cut[:, None] - inside[None, :]).min(axis=1).max() <= 0.033
    ref = Reference(Sequences([p]), audio=[audio], mean_speed=np.ones(14))
    trimmed = BeatProtocol().beat_align(Sequences([p]), ref)
    assert trimmed == pytest.approx(_by_hand(cut, np.array([0.5, 1.5])))
    assert trimmed > 0.98  # both kept clicks sit on beats
    untrimmed = BeatProtocol(trim_s=0.0).beat_align(Sequences([p]), ref)
    # the clicks at 1.0 and 5.0 s lie ~0.5 s from the nearest beat: exp(-0.25 / 0.18) = 0.25 each
    assert untrimmed == pytest.approx(_by_hand(full, np.arange(6) + 0.5))
    assert untrimmed < 0.8


def test_l1_divergence_by_hand():
    a = np.zeros((2, 1, 3))
    a[1, 0, 0] = 2.0  # mean x 1: deviations 1 + 1 over 2 frames
    b = np.zeros((3, 1, 3))
    b[2, 0, 0] = 3.0  # mean x 1: deviations 1 + 1 + 2 over 3 frames
    assert l1_divergence([a]) == pytest.approx(1.0)
    assert l1_divergence([a, b]) == pytest.approx((2 + 4) / 5)


def test_semantic_weights_from_labels():
    # labels (0.0-0.5 s, 0.8) and (0.4-1.0 s, 0.3) at 10 fps from t = 0: the first covering label wins
    w = semantic_weights(13, 10, 0.0, np.array([0.0, 0.4]), np.array([0.5, 1.0]), np.array([0.8, 0.3]))
    assert w.tolist() == pytest.approx([0.8] * 6 + [0.3] * 5 + [0.0] * 2)
    # a query starting 0.7 s into the take sees the second label until 1.0 s
    assert semantic_weights(5, 10, 0.7, np.array([0.0, 0.4]), np.array([0.5, 1.0]), np.array([0.8, 0.3])).tolist() == \
        pytest.approx([0.3, 0.3, 0.3, 0.3, 0.0])
    assert semantic_weights(3, 10, 0.0, np.zeros(0), np.zeros(0), np.zeros(0)).tolist() == [0.0, 0.0, 0.0]


def test_srgr_by_hand():
    truth = np.zeros((2, 2, 3))
    gen = truth.copy()
    gen[0, 0] = [0.02, 0.02, 0.01]  # L1 0.05 < 0.1: recalled
    gen[0, 1] = [0.2, 0.0, 0.0]  # 0.2: missed
    gen[1, 1] = [0.03, 0.03, 0.03]  # 0.09: recalled (frame 1, joint 0 is exact)
    weights = np.array([0.5, 0.165])
    # frame 0: 1 recall x 0.5 / 0.165; frame 1: 2 recalls x 0.165 / 0.165; over 2 frames x 2 joints
    expected = (0.5 / 0.165 + 2.0) / 4
    assert srgr_rate(gen, truth, weights, threshold=0.1) == pytest.approx(expected)
    # The protocol on the first two joints: the same sequence, plus a one-frame exact one (2 x 0.5 / 0.165 / 2),
    # averaged weighted by frames (2 and 1).
    protocol = BeatProtocol(joints=("Spine1", "Spine2"), srgr_threshold_cm=0.1)
    padded, real = np.zeros((2, 14, 3)), np.zeros((2, 14, 3))
    padded[:, :2] = gen
    ref = Reference(Sequences([real, real[:1]]), semantic=[weights, weights[:1]])
    second = 2 * 0.5 / 0.165 / 2
    assert protocol.srgr(Sequences([padded, real[:1]]), ref) == pytest.approx((2 * expected + second) / 3)
