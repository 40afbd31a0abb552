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


@pytest.mark.slow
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


def test_the_window_is_emages_7_frames_at_30_fps():
    # EMAGE: argrelextrema(order=7) on 30 fps speeds, a minimum must undercut 7 frames = 7/30 s either side.
    # At 60 fps that is 14 frames (order 7 at 60 fps would be 7/60 s).
    assert (BeatProtocol().order_frames, BeatProtocol(fps=30.0).order_frames) == (14, 7)
    assert BeatProtocol(fps=120.0).order_frames == 28 and BeatProtocol().params()["order_window_s"] == 7 / 30
    # Speed minima every 0.2 s (12 frames at 60 fps), alternately deep (0.5 at t = 0.4 k) and shallow (0.7):
    # speed 1 - 0.4 cos(2 pi t / 0.2) - 0.1 cos(pi t / 0.2). Within +-7/30 s of a shallow minimum lies a deeper
    # one, 0.2 s away, so EMAGE's window keeps only the deep ones; a +-7/60 s window keeps both.
    def swing(fps: float) -> np.ndarray:
        t = np.arange(int(6 * fps)) / fps
        speed = 1 - 0.4 * np.cos(2 * np.pi * t / 0.2) - 0.1 * np.cos(np.pi * t / 0.2)
        p = np.zeros((t.size, 1, 3))
        p[1:, 0, 0] = np.cumsum((speed[1:] + speed[:-1]) / 2) / fps  # x(t) with x' = speed, the trapezoid rule
        return p

    deep = np.arange(1, 15) * 0.4  # 0.4 .. 5.6 s (the minimum at 0 is the first frame: no left side)
    for fps in (60.0, 30.0):
        beats = joint_beats(swing(fps), np.ones(1), fps, order=BeatProtocol(fps=fps).order_frames)[0]
        assert beats == pytest.approx(deep, abs=1.5 / fps), fps
    both = joint_beats(swing(60.0), np.ones(1), 60.0, order=7)[0]  # order 7 at 60 fps: every 0.2 s
    assert both == pytest.approx(np.arange(1, 30) * 0.2, abs=1.5 / 60)


def test_l1div_in_metres_over_every_joint():
    # One joint moving 0 -> 200 cm along x, one 0 -> 100 cm along y, the rest still (positions are cm): per
    # sequence |x - mean| sums to 100 + 100 cm and 50 + 50 cm over 2 frames, 300 cm = 3 m over 2 frames: 1.5 m.
    p = np.zeros((2, 14, 3))
    p[1, 0, 0], p[1, 13, 1] = 200.0, 100.0
    protocol = BeatProtocol(joints=("Spine1",))  # BeatAlign's and SRGR's joints do not narrow L1div
    assert protocol.l1div(Sequences([p])) == pytest.approx(1.5)
    assert protocol.score(Sequences([p]), Reference(Sequences([p])))["l1div"] == pytest.approx(1.5)
    assert l1_divergence([p]) == pytest.approx(150.0)  # the same in the positions' cm
    assert BeatProtocol().params()["l1div_joints"] == list(BeatProtocol().available) and \
        BeatProtocol().params()["l1div_unit"] == "m"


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
    # The protocol on the first two joints: the same sequence in cm (x 100), plus a one-frame exact one
    # (2 x 0.5 / 0.165 / 2), averaged weighted by frames (2 and 1). Its threshold is SRGR's 0.1, in metres.
    protocol = BeatProtocol(joints=("Spine1", "Spine2"))
    padded, real = np.zeros((2, 14, 3)), np.zeros((2, 14, 3))
    padded[:, :2] = gen * 100.0
    ref = Reference(Sequences([real, real[:1]]), semantic=[weights, weights[:1]])
    second = 2 * 0.5 / 0.165 / 2
    assert protocol.srgr(Sequences([padded, real[:1]]), ref) == pytest.approx((2 * expected + second) / 3)
