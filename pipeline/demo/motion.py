"""How a demo take moves: a standing rest pose, breathing and sway, and head nods and arm strokes on the
stressed syllables of its speech plan, as 120 fps BEAT channels (cm and degrees)."""
from __future__ import annotations

import numpy as np
from scipy.ndimage import gaussian_filter1d

from pipeline.datasets.beat.names import BEAT_FPS
from pipeline.datasets.beat.skeleton import BEAT_CHANNEL_NAMES, BeatSkeleton
from pipeline.demo.speech import SpeechPlan
from pipeline.demo.styles import Style


def _bumps(n_frames: int, start_s: np.ndarray, length_s: np.ndarray, amp: np.ndarray) -> np.ndarray:
    """Sum of raised-cosine bumps (one per event) sampled at the motion rate."""
    if start_s.shape[0] == 0:
        return np.zeros(n_frames)
    start = np.round(start_s * BEAT_FPS).astype(np.int64)
    length = np.maximum(np.round(length_s * BEAT_FPS).astype(np.int64), 2)
    k = np.arange(length.max())[None, :]
    w = 0.5 - 0.5 * np.cos(2 * np.pi * k / length[:, None])
    idx = start[:, None] + k
    ok = (k < length[:, None]) & (idx >= 0) & (idx < n_frames)
    return np.bincount(idx[ok], weights=(amp[:, None] * w)[ok], minlength=n_frames)


def _slow_noise(rng: np.random.Generator, n_frames: int, n: int, sigma_s: float) -> np.ndarray:
    """(n_frames, n) smooth unit-variance noise with a Gaussian correlation time of sigma_s."""
    x = gaussian_filter1d(rng.standard_normal((n_frames, n)), sigma_s * BEAT_FPS, axis=0, mode="reflect")
    return x / x.std(axis=0, keepdims=True)


_COL = {name: i for i, name in enumerate(BEAT_CHANNEL_NAMES)}
_FINGERS = ("Index", "Middle", "Ring", "Pinky")
_CURL_DEG = (12.0, 22.0, 16.0, 6.0)  # per phalanx 1..4: a relaxed, slightly closed hand


def _col(joint: str, axis: str) -> int:
    return _COL[f"{joint}_{axis}rotation"]


def _rest_pose(skel: BeatSkeleton, style: Style) -> np.ndarray:
    """(228,) standing pose: arms hanging by the sides, elbows a little bent, fingers curled."""
    pose = np.zeros(len(BEAT_CHANNEL_NAMES))
    # Floor contact: the leg chain's vertical offsets plus the ankle-to-sole height.
    leg = -sum(skel.offsets[skel.index(j), 1] for j in ("RightLeg", "RightFoot", "RightForeFoot"))
    pose[_COL["Hips_Yposition"]] = leg + style.sole_cm
    for side, sign in (("Right", 1.0), ("Left", -1.0)):
        # T-pose arms point along -X (right) / +X (left); Z rotation swings them down to the hips.
        pose[_col(f"{side}Arm", "Z")] = sign * 76.0
        pose[_col(f"{side}Arm", "X")] = -6.0  # a touch forward of the body
        pose[_col(f"{side}ForeArm", "Y")] = sign * 18.0  # elbow flexion towards the front
        pose[_col(f"{side}Hand", "Z")] = sign * 6.0
        for finger in _FINGERS:
            for p, curl in enumerate(_CURL_DEG, start=1):
                pose[_col(f"{side}Hand{finger}{p}", "Z")] = sign * curl
        for p, (y, z) in enumerate(((10.0, 5.0), (8.0, 8.0), (4.0, 10.0), (0.0, 4.0)), start=1):
            pose[_col(f"{side}HandThumb{p}", "Y")] = sign * y
            pose[_col(f"{side}HandThumb{p}", "Z")] = sign * z
    pose[_col("Spine", "X")] = 2.0
    pose[_col("Neck", "X")] = -3.0
    pose[_col("Head", "X")] = 2.0
    return pose


def render_motion(plan: SpeechPlan, n_frames: int, skel: BeatSkeleton, style: Style, gesture_gain: float,
                  rng: np.random.Generator) -> np.ndarray:
    """(F, 228) motion: rest pose + breathing/sway + head nods and arm strokes on stressed syllables."""
    t = np.arange(n_frames) / BEAT_FPS
    m = np.tile(_rest_pose(skel, style), (n_frames, 1))

    # Strokes: one per stressed syllable, led slightly ahead of it (gesture anticipates speech).
    on = plan.syl_start[plan.syl_stressed]
    amp = plan.syl_loud[plan.syl_stressed] * gesture_gain
    n = on.shape[0]
    length = rng.uniform(0.3, 0.6, n)
    lead = rng.uniform(-0.02, 0.08, n)
    hand = rng.choice(3, size=n, p=[style.p_right, style.p_both, 1.0 - style.p_right - style.p_both])
    # Each stroke mixes three movement directions, so gestures are not all alike.
    mix = rng.dirichlet([2.0, 1.0, 1.0], size=n)
    for side, sign, uses in (("Right", 1.0, hand != 2), ("Left", -1.0, hand != 0)):
        a = amp * uses * (1.0 if side == "Right" else 0.85)
        flex, abduct, twist = (np.tanh(_bumps(n_frames, on - lead, length, a * mix[:, g])) for g in range(3))
        m[:, _col(f"{side}Arm", "X")] -= style.stroke_deg * flex
        m[:, _col(f"{side}ForeArm", "Y")] += sign * 1.6 * style.stroke_deg * flex
        m[:, _col(f"{side}Arm", "Z")] -= sign * 0.8 * style.stroke_deg * abduct
        m[:, _col(f"{side}ForeArm", "Y")] += sign * 0.6 * style.stroke_deg * abduct
        m[:, _col(f"{side}ForeArm", "X")] += sign * 40.0 * twist
        m[:, _col(f"{side}ForeArm", "Y")] += sign * 0.9 * style.stroke_deg * twist
        m[:, _col(f"{side}Hand", "Z")] += sign * 12.0 * (flex - twist)
        m[:, _col(f"{side}Hand", "X")] += 8.0 * abduct

    # Unstressed syllables get small beats of the forearm and wrist, so every syllable moves a little.
    weak = ~plan.syl_stressed
    beat = np.tanh(_bumps(n_frames, plan.syl_start[weak], np.full(int(weak.sum()), 0.25),
                          plan.syl_loud[weak] * gesture_gain))
    for side, sign, gain in (("Right", 1.0, 1.0), ("Left", -1.0, 0.6)):
        m[:, _col(f"{side}ForeArm", "Y")] += sign * gain * 0.5 * style.stroke_deg * beat
        m[:, _col(f"{side}Hand", "Z")] += sign * gain * 10.0 * beat

    # Between strokes of a phrase the hands stay raised a little in the gesture space.
    active = np.zeros(n_frames)
    for s, e, loud in zip(plan.phrase_start, plan.phrase_end, plan.phrase_loud):
        active[int(s * BEAT_FPS): int(e * BEAT_FPS)] = loud * gesture_gain
    hold = gaussian_filter1d(active, 0.3 * BEAT_FPS)
    for side, sign in (("Right", 1.0), ("Left", -1.0)):
        m[:, _col(f"{side}ForeArm", "Y")] += sign * 20.0 * hold
        m[:, _col(f"{side}Arm", "X")] -= 8.0 * hold
    m[:, _col("Spine1", "X")] += 2.0 * hold  # lean in while talking

    # Head nods on every stressed syllable, bigger when louder.
    nod = _bumps(n_frames, on - 0.03, np.full(n, 0.3), amp)
    m[:, _col("Head", "X")] += 5.0 * nod
    m[:, _col("Neck", "X")] += 1.5 * nod

    # Breathing and slow postural sway.
    breath = np.sin(2 * np.pi * rng.uniform(0.22, 0.3) * t + rng.uniform(0, 2 * np.pi))
    m[:, _col("Spine", "X")] += 0.6 * breath
    m[:, _col("Spine1", "X")] += 0.4 * breath
    m[:, _COL["Hips_Yposition"]] += 0.15 * breath
    sway_cols = [_COL["Hips_Xposition"], _COL["Hips_Zposition"], _col("Hips", "Y"), _col("Hips", "Z"),
                 _col("Spine2", "Z"), _col("Neck", "Y"), _col("Head", "Y"), _col("Head", "Z")]
    m[:, sway_cols] += _slow_noise(rng, n_frames, len(sway_cols), 0.8) * [0.8, 0.8, 2.0, 0.5, 0.7, 3.0, 2.0, 1.0]
    # Capture-like tremor on the arms so rest is never perfectly still.
    arm_cols = [_col(f"{s}{j}", a) for s in ("Right", "Left") for j in ("Arm", "ForeArm", "Hand") for a in "XYZ"]
    m[:, arm_cols] += 0.3 * _slow_noise(rng, n_frames, len(arm_cols), 0.06)
    return m.astype(np.float32)
