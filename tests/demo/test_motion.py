"""pipeline/demo/motion.py: a standing rest pose, and a right wrist that moves with the speech (after
syllable onsets, more for louder strokes, still in pauses)."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import stats

from pipeline.contract import SAMPLE_RATE
from pipeline.datasets.beat.names import BEAT_FPS
from pipeline.datasets.beat.skeleton import BEAT_CHANNEL_NAMES
from pipeline.demo.corpus import DEMO_TAKES
from pipeline.demo.take import SynthTake
from tests.demo.synth_cache import synth

_WRIST_CHAIN = ("Hips", "Spine", "Spine1", "Spine2", "Spine3", "RightShoulder", "RightArm", "RightForeArm",
                "RightHand")


def _axis_rotation(axis: str, deg: np.ndarray) -> np.ndarray:
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    r = np.zeros(a.shape + (3, 3))
    i, j = {"X": (1, 2), "Y": (2, 0), "Z": (0, 1)}[axis]
    k = 3 - i - j
    r[..., k, k] = 1.0
    r[..., i, i] = r[..., j, j] = c
    r[..., i, j], r[..., j, i] = -s, s
    return r


def _right_wrist(s: SynthTake) -> np.ndarray:
    """(F, 3) world position of RightHand by BVH forward kinematics (R = Rx Ry Rz, channel order)."""
    m = s.motion_120fps.astype(np.float64)
    col = {name: i for i, name in enumerate(BEAT_CHANNEL_NAMES)}
    pos = np.column_stack([m[:, col[f"Hips_{a}position"]] for a in "XYZ"])
    rot = np.broadcast_to(np.eye(3), (m.shape[0], 3, 3))
    for name in _WRIST_CHAIN:
        j = s.skeleton.index(name)
        if name != "Hips":
            pos = pos + np.einsum("fij,j->fi", rot, s.skeleton.offsets[j])
        for a in "XYZ":
            rot = rot @ _axis_rotation(a, m[:, col[f"{name}_{a}rotation"]])
    return pos


def _wrist_speed(s: SynthTake) -> np.ndarray:
    """(F,) right wrist speed in cm/s."""
    v = np.linalg.norm(np.diff(_right_wrist(s), axis=0), axis=1) * BEAT_FPS
    return np.append(v, v[-1])


def _blocks(x: np.ndarray, size: int) -> np.ndarray:
    n = x.shape[0] // size
    return x[: n * size].reshape(n, size)


def test_rest_pose_is_standing_with_arms_down():
    for spk, take in ((2, DEMO_TAKES[0]), (10, DEMO_TAKES[4])):
        s = synth(take)
        assert np.isfinite(s.motion_120fps).all() and s.motion_120fps.shape[1] == 228
        sk = s.skeleton
        leg = -sk.offsets[[sk.index(j) for j in ("RightLeg", "RightFoot", "RightForeFoot")], 1].sum()
        hips_y = s.motion_120fps[:, BEAT_CHANNEL_NAMES.index("Hips_Yposition")]
        assert 80.0 < leg < hips_y.min() and hips_y.max() < leg + 6.0
        wrist = _right_wrist(s)
        # At rest (the first frame, before any speech) the hand hangs near hip height, beside the body.
        assert wrist[0, 1] < hips_y[0] + 10.0 and wrist[0, 0] < -15.0
        assert np.abs(s.motion_120fps[:, 3:]).max() < 180.0


@pytest.mark.parametrize("take", DEMO_TAKES, ids=lambda t: t.take_id)
def test_wrist_moves_after_syllable_onsets_and_rests_in_pauses(take):
    s = synth(take)
    speed = _wrist_speed(s)
    t = np.arange(speed.shape[0]) / BEAT_FPS
    # Frames within 0.5 s after any syllable onset, and pause frames: 0.6 s past a word's end (a
    # stroke outlasts its syllable) and 0.3 s before the next word (strokes may anticipate speech).
    k = np.searchsorted(s.syllable_onsets_s, t, side="right") - 1
    after = (k >= 0) & (t - s.syllable_onsets_s[np.maximum(k, 0)] < 0.5)
    near_word = np.zeros(t.shape[0] + 1)
    np.add.at(near_word, np.searchsorted(t, s.words.starts - 0.3), 1)
    np.add.at(near_word, np.searchsorted(t, s.words.ends + 0.6), -1)
    pause = np.cumsum(near_word[:-1]) == 0
    assert pause.sum() > BEAT_FPS  # at least a second of real pause to compare against
    assert speed[after].mean() > 4.0 * speed[pause].mean()
    assert stats.mannwhitneyu(speed[after], speed[pause], alternative="greater").pvalue < 1e-6

    # At 0.1 s resolution the wrist speed tracks the loudness of the speech...
    speed_10hz = _blocks(speed, BEAT_FPS // 10).mean(axis=1)
    rms_10hz = np.sqrt((_blocks(s.audio.astype(np.float64), SAMPLE_RATE // 10) ** 2).mean(axis=1))
    n = min(speed_10hz.shape[0], rms_10hz.shape[0])
    r = stats.pearsonr(speed_10hz[:n], rms_10hz[:n]).statistic
    assert r > 0.3, f"{take.take_id}: wrist speed vs audio RMS r = {r:.3f}"
    # ...and not merely because both are positive: 10 s out of step the relation is gone.
    r_shifted = stats.pearsonr(speed_10hz[:n], np.roll(rms_10hz[:n], 100)).statistic
    assert abs(r_shifted) < r / 2


def test_louder_strokes_move_the_wrist_more():
    s = synth(DEMO_TAKES[0])
    speed = _wrist_speed(s)
    onsets = s.syllable_onsets_s[s.syllable_stressed]
    loud = s.syllable_loudness[s.syllable_stressed]
    frames = np.round(onsets * BEAT_FPS).astype(int)
    window = np.arange(int(0.4 * BEAT_FPS))
    peak = speed[np.clip(frames[:, None] + window, 0, speed.shape[0] - 1)].max(axis=1)
    assert stats.spearmanr(loud, peak).statistic > 0.3
