"""BEAT's metrics as EMAGE evaluates them (PantoMatrix/PantoMatrix scripts/EMAGE_2024: test.py,
emage_trainer.py `test`, utils/metric.py): BeatAlign, L1div and SRGR. Each constant is cited where it is set.

Definitions, as the code computes them:
- BeatAlign (`alignment(sigma=0.3, order=7)`, test.py BaseTrainer.__init__): the first and last 2 s of a
  sequence are skipped (`align_mask = 60` frames at EMAGE's 30 fps). Speech onsets:
  librosa.onset.onset_detect(units="time", hop 512) of the trimmed audio. Motion beats, per joint: the speed
  from central differences (one-sided at the ends) over dt, divided by that joint's mean speed over the training
  data; its strict local minima with `order` frames on either side (scipy argrelextrema) inside the trimmed
  range, kept where the normalised speed exceeds 0.3. EMAGE runs at 30 fps (emage_trainer.py passes 30 to
  load_pose and calculate_align), so its window is 7 frames of 30 fps, +-0.233 s; at 60 fps the same window is
  14 frames (`order_frames`; order 7 at 60 fps would be +-0.117 s). The score of a joint is the mean over
  onsets of exp(-d^2 / (2 sigma^2)), d (s) the distance to its nearest beat (`GAHR`); a sequence scores the
  mean over the upper-body joints, and sequences are averaged weighted by their trimmed length. (EMAGE tests
  the 0.3 threshold at the untrimmed index of a trimmed-range beat; here the threshold is read at the beat's
  own frame.)
- L1div (`L1div.run`): per sequence, sum over frames and coordinates of |x - the sequence's mean pose|; summed
  over sequences and divided by their total frame count. EMAGE feeds it the 55 SMPL-X joints of the generated
  motion in metres (emage_trainer.py test: `joints_rec = ...[:, :55*3]`, `self.l1_calculator.run(joints_rec)`).
  The warehouse holds only the upper-body rotations, so here it runs over every joint the positions hold
  (BEAT: the 14 joints above Spine, relative to Spine; `l1div_joints`), in metres (BEAT's BVH offsets are cm):
  the same unit as EMAGE's, over fewer joints, so still not EMAGE's numbers.
- SRGR (`SRGR(threshold, joints)`): a joint of a frame is recalled when the L1 distance (|dx|+|dy|+|dz|)
  between generated and real position is below the threshold (0.1, SRGR's default, here metres); recalls are
  weighted by the frame's semantic score (the score of the BEAT .txt label that covers it, 0 where none does)
  times 1 / 0.165 ("srgr == 0.165 when all success"); a sequence's rate is the weighted recalls over frames x
  joints, and sequences are averaged weighted by their frame counts.

The protocol follows EMAGE only. BEAT_2022's own evaluation (scripts/BEAT_2022 camn_trainer.py and test.py)
used `alignment(0.3, 2)` at 15 fps (utils/config.py `--pose_fps` default 15) on the frame differences of
Euler-angle channels, scoring one joint's beats against librosa's RMS-backtracked onsets, and `SRGR(4, 47)` and
L1div on the de-normalised Euler angles (degrees) of 47 joints, fingers included. The warehouse stores neither
finger rotations nor Euler angles of them, so no `beat2022` protocol is offered.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from scipy.signal import argrelextrema

from pipeline.contract import FPS, SAMPLE_RATE
from pipeline.evaluation.common import MeanStd, ProtocolBase, check_positions
from pipeline.evaluation.inputs import Reference, Sequences
from pipeline.evaluation.reprgesture import beat_align_score
from pipeline.motion.positions import POSITION_JOINTS, joint_indices

# EMAGE's alignment keeps motion beats only where speed / mean speed exceeds this:
# scripts/EMAGE_2024/utils/metric.py alignment.__init__, `self.threshold = 0.3`.
SPEED_THRESHOLD = 0.3
# SRGR rescales by this: utils/metric.py SRGR.run, "srgr == 0.165 when all success, scale range to [0, 1]",
# `success[i, :] *= semantic[i] * (1/0.165)`.
SRGR_SCALE = 1.0 / 0.165
# The positions are in cm (BEAT's BVH offsets); EMAGE's SMPL-X joints are in metres.
METRES_PER_POSITION_UNIT = 0.01


# --- BeatAlign -----------------------------------------------------------------------------------

def joint_speeds(positions: np.ndarray, fps: float = FPS) -> np.ndarray:
    """(F, J) speeds: |central difference| / (2 dt) inside, one-sided |difference| / dt at the two ends (EMAGE)."""
    p = check_positions(positions, min_frames=2)
    v = np.empty_like(p)
    v[0], v[-1] = p[1] - p[0], p[-1] - p[-2]
    v[1:-1] = (p[2:] - p[:-2]) / 2.0
    return np.linalg.norm(v, axis=-1) * float(fps)


def mean_speeds(sequences: Sequence[np.ndarray], fps: float = FPS) -> np.ndarray:
    """(J,) mean speed of every joint over all frames of the sequences: BEAT's velocity normaliser (`mmae`)."""
    return np.concatenate([joint_speeds(p, fps) for p in sequences]).mean(axis=0)


def joint_beats(positions: np.ndarray, mean_speed: np.ndarray, fps: float = FPS, order: int = 7,
                trim_frames: int = 0, threshold: float = SPEED_THRESHOLD) -> list[np.ndarray]:
    """Per joint, the beat times (s, from the end of the trimmed start) of the motion's trimmed range."""
    speed = joint_speeds(positions, fps) / np.maximum(np.asarray(mean_speed, dtype=np.float64), 1e-12)
    part = speed[trim_frames: speed.shape[0] - trim_frames]
    out = []
    for j in range(part.shape[1]):  # one argrelextrema per joint (14), each vectorised over frames
        minima = argrelextrema(part[:, j], np.less, order=order)[0]
        out.append(minima[part[minima, j] > threshold] / float(fps))
    return out


def onset_times(audio: np.ndarray, sr: int = SAMPLE_RATE, hop_length: int = 512, trim_s: float = 0.0) -> np.ndarray:
    """Speech onsets in seconds from the trimmed start (librosa.onset.onset_detect, units="time")."""
    import librosa

    y = np.asarray(audio, dtype=np.float32)
    if y.ndim != 1:
        raise ValueError(f"audio must be mono 1-D, got shape {y.shape}")
    cut = round(trim_s * sr)
    y = y[cut: len(y) - cut]
    if len(y) == 0:
        return np.zeros(0)
    return np.asarray(librosa.onset.onset_detect(y=y, sr=sr, hop_length=hop_length, units="time"), np.float64)


def sequence_beat_align(beats: Sequence[np.ndarray], onsets: np.ndarray, sigma: float) -> float:
    """Mean over joints of the beat-align score of their beats against the onsets (NaN without onsets)."""
    if np.asarray(onsets).size == 0 or not beats:
        return float("nan")
    return float(np.mean([beat_align_score(b, onsets, sigma) for b in beats]))


def weighted_mean(values: Sequence[float], weights: Sequence[float]) -> float:
    """Sum of value x weight over the finite values, divided by their weights' sum (NaN when none)."""
    v, w = np.asarray(values, np.float64), np.asarray(weights, np.float64)
    keep = np.isfinite(v) & (w > 0)
    return float((v[keep] * w[keep]).sum() / w[keep].sum()) if keep.any() else float("nan")


# --- L1div and SRGR ------------------------------------------------------------------------------

def l1_divergence(sequences: Sequence[np.ndarray]) -> float:
    """BEAT's L1div: sum over sequences, frames and coordinates of |x - sequence mean| over the total frame count."""
    total, frames = 0.0, 0
    for s in sequences:  # per sequence: its own mean pose
        x = np.asarray(s, dtype=np.float64).reshape(len(s), -1)
        total += float(np.abs(x - x.mean(axis=0)).sum())
        frames += x.shape[0]
    return total / frames if frames else float("nan")


def semantic_weights(n_frames: int, fps: float, start_s: float, starts: np.ndarray, ends: np.ndarray,
                     scores: np.ndarray) -> np.ndarray:
    """(F,) score of the first label (in file order) with start <= t <= end at each frame time t = start_s + i / fps;
    0 where no label covers the frame (BEAT's per-frame semantic score)."""
    t = start_s + np.arange(n_frames) / float(fps)
    starts, ends = np.asarray(starts, np.float64), np.asarray(ends, np.float64)
    if starts.size == 0:
        return np.zeros(n_frames)
    covered = (starts[None, :] <= t[:, None]) & (t[:, None] <= ends[None, :])  # (F, L)
    first = covered.argmax(axis=1)
    return np.where(covered.any(axis=1), np.asarray(scores, np.float64)[first], 0.0)


def srgr_rate(gen: np.ndarray, truth: np.ndarray, weights: np.ndarray, threshold: float,
              scale: float = SRGR_SCALE) -> float:
    """One sequence's SRGR: recalled joints (L1 distance < threshold) weighted by frame score x scale, over F x J."""
    g, t = check_positions(gen, 1), check_positions(truth, 1)
    n = min(len(g), len(t), len(weights))
    recalled = np.abs(g[:n] - t[:n]).sum(axis=-1) < threshold  # (F, J)
    return float((recalled * (np.asarray(weights[:n], np.float64)[:, None] * scale)).sum() / recalled.size)


# --- the protocol --------------------------------------------------------------------------------

@dataclass(frozen=True)
class BeatProtocol(ProtocolBase):
    """EMAGE's BeatAlign, L1div and SRGR with every parameter its code fixes (metres for L1div and SRGR)."""

    name: ClassVar[str] = "beat"
    source: ClassVar[str] = "PantoMatrix/PantoMatrix scripts/EMAGE_2024 test.py + utils/metric.py"
    needs_mean_speed: ClassVar[bool] = True  # BeatAlign's speeds are normalised by the database's (joint_beats)
    columns: ClassVar[tuple[tuple[str, str, int], ...]] = (
        ("beat_align", "BeatAlign", 3), ("l1div", "L1div (m)", 3), ("srgr", "SRGR", 3))

    fps: float = FPS  # frame rate of the positions (pipeline.contract)
    sample_rate: int = SAMPLE_RATE  # utils/metric.py alignment.load_audio: `sr_audio=16000`
    sigma_s: float = 0.3  # test.py BaseTrainer.__init__: `metric.alignment(0.3, 7, ...)`, GAHR's sigma in s
    order: int = 7  # the same call's order: argrelextrema's window, in frames at order_fps
    # emage_trainer.py test: `load_pose(joints_rec, self.align_mask, n-self.align_mask, 30, True)`: EMAGE's 30 fps
    order_fps: float = 30.0
    trim_s: float = 2.0  # test.py BaseTrainer.__init__: `self.align_mask = 60`, frames at 30 fps
    speed_threshold: float = SPEED_THRESHOLD  # utils/metric.py alignment.__init__: `self.threshold = 0.3`
    onset_hop: int = 512  # utils/metric.py alignment.load_audio: `hop_length = 512`
    # test.py: `upper_body=[3,6,9,12,13,14,15,16,17,18,19,20,21]`, SMPL-X spine1 .. the wrists; here the
    # upper-body joints above Spine (Spine itself is the positions' fixed origin)
    joints: tuple[str, ...] = POSITION_JOINTS
    available: tuple[str, ...] = POSITION_JOINTS  # the joints the positions hold, in order (for_positions)
    # test.py: `metric.alignment(..., self.train_data.avg_vel, ...)` (mean_vel_smplxflame_30.npy): `mmae`
    speed_normaliser: str = "database split mean speed per joint"
    metres_per_unit: float = METRES_PER_POSITION_UNIT  # cm positions to EMAGE's metres (L1div, SRGR)
    srgr_threshold_m: float = 0.1  # utils/metric.py SRGR.__init__: `threshold=0.1`, on an L1 distance (run)
    srgr_scale: float = SRGR_SCALE  # utils/metric.py SRGR.run: `* (1/0.165)`

    @property
    def order_frames(self) -> int:
        """argrelextrema's order in frames of this fps: EMAGE's window, `order` frames at `order_fps`."""
        return max(1, round(self.order * self.fps / self.order_fps))

    def derived(self) -> dict[str, object]:
        """The window in this fps's frames and seconds, and the joints and unit of L1div and SRGR."""
        return {"order_frames": self.order_frames, "order_window_s": self.order / self.order_fps,
                "l1div_joints": self.available, "l1div_unit": "m", "srgr_unit": "m"}

    def beat_align(self, seqs: Sequences, ref: Reference) -> float:
        """Trimmed-length-weighted mean over sequences of the joints' mean beat-align score."""
        if not ref.audio or ref.mean_speed is None:
            return float("nan")
        idx = joint_indices(self.joints, self.available)
        trim, order = round(self.trim_s * self.fps), self.order_frames
        onsets = ref.cached(("beat_onsets", self.sample_rate, self.onset_hop, self.trim_s), lambda: [
            onset_times(a, self.sample_rate, self.onset_hop, self.trim_s) for a in ref.audio])
        scores, weights = [], []
        for p, o in zip(seqs.positions, onsets):  # one score per sequence
            if len(p) - 2 * trim < 2 * order + 1:
                continue  # nothing left between the trimmed ends
            beats = joint_beats(np.asarray(p)[:, idx], ref.mean_speed[idx], self.fps, order, trim,
                                self.speed_threshold)
            scores.append(sequence_beat_align(beats, o, self.sigma_s))
            weights.append(len(p) - 2 * trim)
        return weighted_mean(scores, weights)

    def l1div(self, seqs: Sequences) -> float:
        """L1div in metres over every joint the positions hold."""
        return l1_divergence([np.asarray(p, np.float64) * self.metres_per_unit for p in seqs.positions])

    def srgr(self, seqs: Sequences, ref: Reference) -> float:
        """Frame-weighted mean over sequences of SRGR against the ground truth (metres); NaN without semantic
        scores."""
        if not ref.semantic:
            return float("nan")
        idx, m = joint_indices(self.joints, self.available), self.metres_per_unit
        rates = [srgr_rate(np.asarray(g)[:, idx] * m, np.asarray(t)[:, idx] * m, w, self.srgr_threshold_m,
                           self.srgr_scale)
                 for g, t, w in zip(seqs.positions, ref.truth.positions, ref.semantic)]
        return weighted_mean(rates, [min(len(g), len(t)) for g, t in zip(seqs.positions, ref.truth.positions)])

    def score(self, seqs: Sequences, ref: Reference) -> dict[str, float | MeanStd]:
        """Every metric of this protocol for one method's sequences against the speaker's reference."""
        return {"beat_align": self.beat_align(seqs, ref), "l1div": self.l1div(seqs), "srgr": self.srgr(seqs, ref)}
