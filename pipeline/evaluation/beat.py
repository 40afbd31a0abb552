"""BEAT's metrics (PantoMatrix: BEAT 2022 and EMAGE utils/metric.py): BeatAlign, L1div and SRGR.

Definitions, as the code computes them:
- BeatAlign (`alignment(sigma=0.3, order=7)`, EMAGE's trainer): the first and last 2 s of a sequence are
  skipped (`align_mask`). Speech onsets: librosa.onset.onset_detect(units="time", hop 512) of the trimmed
  audio. Motion beats, per joint: the speed from central differences (one-sided at the ends) over dt, divided
  by that joint's mean speed over the training data; its strict local minima with `order` frames on either
  side (scipy argrelextrema) inside the trimmed range, kept where the normalised speed exceeds 0.3. The score
  of a joint is the mean over onsets of exp(-d^2 / (2 sigma^2)), d (s) the distance to its nearest beat
  (`GAHR`); a sequence scores the mean over the upper-body joints, and sequences are averaged weighted by
  their trimmed length. (EMAGE tests the 0.3 threshold at the untrimmed index of a trimmed-range beat; here
  the threshold is read at the beat's own frame.)
- L1div (`L1div`): per sequence, sum over frames and coordinates of |x - the sequence's mean pose|; summed
  over sequences and divided by their total frame count.
- SRGR (`SRGR(threshold, joints)`): a joint of a frame is recalled when the L1 distance (|dx|+|dy|+|dz|)
  between generated and real position is below the threshold; recalls are weighted by the frame's semantic
  score (the score of the BEAT .txt label that covers it, 0 where none does) times 1 / 0.165 ("srgr == 0.165
  when all success"); a sequence's rate is the weighted recalls over frames x joints, and sequences are
  averaged weighted by their frame counts. The code thresholds BEAT's own pose units at 0.1; positions here
  are in cm and the default threshold is 10 cm (0.1 m).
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
from pipeline.evaluation.positions import POSITION_JOINTS, joint_indices
from pipeline.evaluation.reprgesture import beat_align_score

# EMAGE's alignment keeps motion beats only where speed / mean speed exceeds this.
SPEED_THRESHOLD = 0.3
# BEAT's SRGR rescales by this ("srgr == 0.165 when all success, scale range to [0, 1]").
SRGR_SCALE = 1.0 / 0.165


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
    """BEAT's BeatAlign, L1div and SRGR with every parameter the code fixes."""

    name: ClassVar[str] = "beat"
    source: ClassVar[str] = "PantoMatrix/PantoMatrix BEAT_2022 + EMAGE_2024 utils/metric.py"
    columns: ClassVar[tuple[tuple[str, str, int], ...]] = (
        ("beat_align", "BeatAlign", 3), ("l1div", "L1div", 2), ("srgr", "SRGR", 3))

    fps: float = FPS
    sample_rate: int = SAMPLE_RATE
    sigma_s: float = 0.3  # alignment(0.3, ...)
    order: int = 7  # argrelextrema order, in frames of this fps (EMAGE ran at 30 fps)
    trim_s: float = 2.0  # align_mask: 60 frames at 30 fps skipped at both ends
    speed_threshold: float = SPEED_THRESHOLD
    onset_hop: int = 512  # EMAGE's hop_length
    joints: tuple[str, ...] = POSITION_JOINTS  # EMAGE's upper_body: spine to wrists
    available: tuple[str, ...] = POSITION_JOINTS  # the joints the positions hold, in order (for_positions)
    speed_normaliser: str = "database split mean speed per joint"
    srgr_threshold_cm: float = 10.0
    srgr_scale: float = SRGR_SCALE

    def beat_align(self, seqs: Sequences, ref: Reference) -> float:
        """Trimmed-length-weighted mean over sequences of the joints' mean beat-align score."""
        if not ref.audio or ref.mean_speed is None:
            return float("nan")
        idx = joint_indices(self.joints, self.available)
        trim = round(self.trim_s * self.fps)
        onsets = ref.cached(("beat_onsets", self.sample_rate, self.onset_hop, self.trim_s), lambda: [
            onset_times(a, self.sample_rate, self.onset_hop, self.trim_s) for a in ref.audio])
        scores, weights = [], []
        for p, o in zip(seqs.positions, onsets):  # one score per sequence
            if len(p) - 2 * trim < 2 * self.order + 1:
                continue  # nothing left between the trimmed ends
            beats = joint_beats(np.asarray(p)[:, idx], ref.mean_speed[idx], self.fps, self.order, trim,
                                self.speed_threshold)
            scores.append(sequence_beat_align(beats, o, self.sigma_s))
            weights.append(len(p) - 2 * trim)
        return weighted_mean(scores, weights)

    def srgr(self, seqs: Sequences, ref: Reference) -> float:
        """Frame-weighted mean over sequences of SRGR against the ground truth; NaN without semantic scores."""
        if not ref.semantic:
            return float("nan")
        idx = joint_indices(self.joints, self.available)
        rates = [srgr_rate(np.asarray(g)[:, idx], np.asarray(t)[:, idx], w, self.srgr_threshold_cm, self.srgr_scale)
                 for g, t, w in zip(seqs.positions, ref.truth.positions, ref.semantic)]
        return weighted_mean(rates, [min(len(g), len(t)) for g, t in zip(seqs.positions, ref.truth.positions)])

    def score(self, seqs: Sequences, ref: Reference) -> dict[str, float | MeanStd]:
        """Every metric of this protocol for one method's sequences against the speaker's reference."""
        idx = joint_indices(self.joints, self.available)
        return {"beat_align": self.beat_align(seqs, ref),
                "l1div": l1_divergence([np.asarray(p)[:, idx] for p in seqs.positions]),
                "srgr": self.srgr(seqs, ref)}
