"""The GENEA variant of QPGesture's authors (YoungSeng/ReprGesture visualizations/genea_numerical_evaluations_1,
YoungSeng/UnifiedGesture genea_numerical_evaluations): GENEA's scripts with their own constants, plus diversity
and Bailando's beat-align score.

What differs from GENEA:
- calk_jerk_or_acceleration.py and calc_histogram.py multiply frame differences by 20 ("frame rate was 20
  fps") whatever the data's rate; the histogram's bins run to 59 cm/s.
- hellinger_distance.py compares the wrists, not GENEA's all-joint "Total": get_histograms reads
  `(original_array[:, -2] + original_array[:, -5]) / original_array[:, -1]`, the two wrists' counts divided bin
  by bin by all joints' count. Here the wrists' counts are added and normalised (hist_normalisation "sum", the
  distribution of wrist speeds); "per_bin_total" is the released division.
- cca.py's find_CCA_scaling_vectors builds `CCA(n_components=1)` (UnifiedGesture genea_numerical_evaluations
  cca.py line 19): sklearn's default max_iter=500, where GENEA's cca.py sets 1500.
- Diversity.py, in feature space: Bailando's kinetic features of a clip (per joint the mean horizontal and
  vertical kinetic energy of a velocity averaged over +-2 frames, and the mean magnitude of an acceleration
  averaged the same way), normalised by the ground truth's per-feature mean and std (+1e-10), then the mean
  Euclidean distance over all pairs of generated clips. The released acceleration divides only the earlier
  position by the frame time (an operator-precedence slip inherited from Bailando); here it is the second
  difference over dt^2. The features' scale cancels in the normalisation, so the frame time does not matter.
- Diversity in raw space: the same mean pair distance between the clips' flattened positions.
- beat.py: Bailando's BA, mean over the speech onsets of exp(-d^2 / (2 sigma^2)), d the distance to the
  nearest minimum of the Gaussian-smoothed (sigma 5 frames) mean joint speed. The released code compares
  librosa onset *frame indices* (512-sample hops) with motion frame indices; here both are seconds, onsets
  at a 10 ms hop snapped to the motion frames, and sigma is Bailando's 3 frames at 60 fps.
"""
from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.signal import argrelextrema

from pipeline.contract import AUDIO_HOP, FPS, FRAMES_PER_WINDOW, SAMPLE_RATE
from pipeline.evaluation.common import MeanStd, check_positions, clips, mean_pair_distance
from pipeline.evaluation.genea import WRISTS, GeneaProtocol, fgd_pair
from pipeline.evaluation.inputs import Reference, Sequences

# Diversity.py's normalisation: (f - mean) / (std + this).
FEATURE_STD_EPS = 1e-10


# --- diversity -----------------------------------------------------------------------------------

def _window_means(values: np.ndarray, first: int, last: int, centre: np.ndarray, half: int) -> np.ndarray:
    """Mean of values[m] over m in [max(first, c - half), min(last, c + half)] for every centre c (cumsum)."""
    lo, hi = np.maximum(first, centre - half), np.minimum(last, centre + half)
    csum = np.concatenate([np.zeros((1, *values.shape[1:])), np.cumsum(values, axis=0)])
    # values[m] sits at csum index m - first + 1: the sum over [lo, hi] is csum[hi - first + 1] - csum[lo - first]
    total = csum[hi - first + 1] - csum[lo - first]
    return total / (hi - lo + 1).reshape(-1, *([1] * (values.ndim - 1)))


def kinetic_features(positions: np.ndarray, fps: float = FPS, up_axis: int = 1, window: int = 2) -> np.ndarray:
    """(3 J,) Bailando kinetic features of one (F >= 4, J, 3) clip: per joint [horizontal kinetic energy, vertical
    kinetic energy, energy expenditure], each a mean over frames 1 .. F-1 of a quantity averaged over +-window
    frames (only the frames that exist)."""
    p = check_positions(positions, min_frames=4, what="kinetic-feature clips")
    n, dt = p.shape[0], 1.0 / float(fps)
    frames = np.arange(1, n)
    # velocity at frame i: the mean of the steps p[t] - p[t-1], t in [i - w, i + w] ∩ [1, F - 1], over dt
    velocity = _window_means(np.diff(p, axis=0), 1, n - 1, frames, window) / dt  # (F - 1, J, 3)
    # acceleration at m in [1, F - 2]: (p[m+1] - 2 p[m] + p[m-1]) / dt^2, averaged over m in [i - w, i + w]
    accel = _window_means(np.diff(p, n=2, axis=0) / dt ** 2, 1, n - 2, frames, window)
    horizontal = [a for a in range(3) if a != up_axis]
    ke_h = np.square(velocity[..., horizontal]).sum(-1).mean(0)
    ke_v = np.square(velocity[..., up_axis]).mean(0)
    energy = np.linalg.norm(accel, axis=-1).mean(0)
    return np.stack([ke_h, ke_v, energy], axis=1).ravel().astype(np.float64)


def feature_diversity(gen_features: np.ndarray, truth_features: np.ndarray) -> float:
    """Mean pair distance of generated feature vectors after normalising by the ground truth's mean and std."""
    gen, truth = np.asarray(gen_features, np.float64), np.asarray(truth_features, np.float64)
    mean, std = truth.mean(0), truth.std(0)
    return mean_pair_distance((gen - mean) / (std + FEATURE_STD_EPS))


def raw_diversity(clip_list: Sequence[np.ndarray]) -> float:
    """Mean pair distance between clips flattened to vectors (positions, no normalisation)."""
    return mean_pair_distance(np.stack([np.asarray(c, np.float64).ravel() for c in clip_list]))


# --- Bailando's beat-align score -----------------------------------------------------------------

def audio_beats(audio: np.ndarray, sr: int = SAMPLE_RATE, fps: float = FPS, hop_length: int = AUDIO_HOP) -> np.ndarray:
    """Speech onset times in seconds (librosa.onset.onset_detect), snapped to the motion frame grid k / fps."""
    import librosa  # first import compiles numba kernels (~20 s): pay it only when onsets are needed

    y = np.asarray(audio, dtype=np.float32)
    if y.ndim != 1:
        raise ValueError(f"audio must be mono 1-D, got shape {y.shape}")
    onsets = librosa.onset.onset_detect(y=y, sr=sr, hop_length=hop_length, units="time")
    return np.unique(np.round(np.asarray(onsets) * fps)) / fps


def mean_joint_speed(positions: np.ndarray) -> np.ndarray:
    """Bailando's kinetic envelope: mean over joints of |p[i+1] - p[i]|, one value per frame step."""
    p = check_positions(positions)
    return np.linalg.norm(np.diff(p, axis=0), axis=-1).mean(axis=1)


def motion_beats(positions: np.ndarray, fps: float = FPS, sigma: float = 5.0) -> np.ndarray:
    """Times (s) of the strict local minima of the mean joint speed smoothed by a Gaussian of `sigma` frames
    (Bailando's calc_db); envelope index i, the step from frame i to i + 1, is reported as frame i."""
    smooth = gaussian_filter1d(mean_joint_speed(positions), sigma)
    return argrelextrema(smooth, np.less)[0] / fps


def nearest_distances(targets: np.ndarray, beats: np.ndarray) -> np.ndarray:
    """For every target time, the distance to the nearest beat (inf when there are no beats)."""
    beats = np.sort(np.asarray(beats, dtype=np.float64).ravel())
    targets = np.asarray(targets, dtype=np.float64).ravel()
    if beats.size == 0:
        return np.full(targets.shape, np.inf)
    after = np.clip(np.searchsorted(beats, targets), 0, beats.size - 1)
    before = np.clip(after - 1, 0, beats.size - 1)
    return np.minimum(np.abs(targets - beats[before]), np.abs(targets - beats[after]))


def beat_align_score(motion_beat_times: np.ndarray, audio_beat_times: np.ndarray, sigma: float) -> float:
    """Mean over audio beats of exp(-d^2 / (2 sigma^2)), d the distance to the nearest motion beat (seconds).

    Extra motion beats cost nothing. NaN when there are no audio beats; 0 when there are no motion beats.
    """
    audio = np.asarray(audio_beat_times, dtype=np.float64).ravel()
    if audio.size == 0:
        return float("nan")
    d = nearest_distances(audio, motion_beat_times)
    return float(np.exp(-np.square(d) / (2.0 * sigma ** 2)).mean())


# --- the protocol --------------------------------------------------------------------------------

@dataclass(frozen=True)
class ReprProtocol(GeneaProtocol):
    """The scripts QPGesture's authors published with ReprGesture / UnifiedGesture."""

    name: ClassVar[str] = "repr"
    source: ClassVar[str] = ("YoungSeng/ReprGesture genea_numerical_evaluations_1 + "
                             "YoungSeng/UnifiedGesture Diversity.py, beat.py")
    columns: ClassVar[tuple[tuple[str, str, int], ...]] = (
        ("jerk", "Jerk", 2), ("acceleration", "Acceleration", 2), ("global_cca", "Global CCA", 3),
        ("cca", "Per-seq CCA", 3), ("diversity_feature", "Diversity", 3), ("diversity", "Diversity raw", 1),
        ("beat_align", "BeatAlign", 3), ("hellinger", "Hellinger", 3), ("fgd", "FGD", 3), ("fgd_raw", "FGD raw", 1))

    derivative_fps: float = 20.0  # written into calk_jerk_or_acceleration.py and calc_histogram.py
    hist_max_speed: float = 59.0  # cm/s: bins np.arange(0, 59 + w, w)
    # UnifiedGesture / ReprGesture hellinger_distance.py get_histograms: columns -2 and -5, "for wrists"
    hist_joints: tuple[str, ...] = WRISTS
    # UnifiedGesture genea_numerical_evaluations cca.py line 19: `CCA(n_components=1)`, sklearn's max_iter=500
    # (ReprGesture's genea_numerical_evaluations_1/calc_cca.py imports its own cca.py, not available to check)
    cca_max_iter: int = 500
    clip_frames: int = FRAMES_PER_WINDOW  # diversity clips: the search's 4 s window
    kinetic_window: int = 2  # KineticFeatures' sliding_window
    up_axis: int = 1  # y up, as BEAT's BVH and KineticFeatures' default
    beat_smoothing_frames: float = 5.0  # calc_db: gaussian_filter(..., 5)
    beat_sigma_s: float = 3.0 / FPS  # BA's exp(-d^2 / 2 / 9), d in 60 fps frames
    onset_hop: int = AUDIO_HOP  # 10 ms: librosa's 512 splits single clicks and is coarser than a frame
    sample_rate: int = SAMPLE_RATE

    def diversity(self, seqs: Sequences, ref: Reference) -> tuple[float, float]:
        """(feature-space diversity, raw diversity) over the clips of the sequences; NaN with fewer than 2 clips."""
        mine, truth = clips(seqs.positions, self.clip_frames), clips(ref.truth.positions, self.clip_frames)
        if len(mine) < 2:
            return float("nan"), float("nan")
        feats = [kinetic_features(c, self.fps, self.up_axis, self.kinetic_window) for c in (*mine, *truth)]
        gen, gt = np.stack(feats[: len(mine)]), np.stack(feats[len(mine):])
        return feature_diversity(gen, gt) if len(truth) >= 2 else float("nan"), raw_diversity(mine)

    def beat_align(self, seqs: Sequences, ref: Reference) -> float:
        """Mean over sequences of BA(motion beats, speech onsets); sequences without onsets skipped."""
        if not ref.audio:
            return float("nan")
        onsets = ref.cached(("bailando_onsets", self.sample_rate, self.fps, self.onset_hop), lambda: [
            audio_beats(a, self.sample_rate, self.fps, self.onset_hop) for a in ref.audio])
        scores = np.array([
            beat_align_score(motion_beats(p, self.fps, self.beat_smoothing_frames), o, self.beat_sigma_s)
            for p, o in zip(seqs.positions, onsets)])
        return float(np.nanmean(scores)) if (~np.isnan(scores)).any() else float("nan")

    def score(self, seqs: Sequences, ref: Reference) -> dict[str, float | MeanStd]:
        """Every metric of this protocol for one method's sequences against the speaker's reference."""
        feature, raw = self.diversity(seqs, ref)
        fgd, fgd_raw = fgd_pair(seqs, ref.truth)
        return {**self.kinematics(seqs, ref), "diversity_feature": feature, "diversity": raw,
                "beat_align": self.beat_align(seqs, ref), "fgd": fgd, "fgd_raw": fgd_raw}
