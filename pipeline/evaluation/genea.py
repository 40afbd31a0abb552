"""The GENEA numerical evaluations: average jerk and acceleration, speed histograms and their Hellinger
distance, CCA, and FGD (genea-workshop/genea_numerical_evaluations, Kucherenko, Kaneko et al.; the constants
below are those of its commit 3c7901c7, each cited where it is set).

Definitions, as the scripts compute them:
- average jerk / acceleration (calk_jerk_or_acceleration.py): the norm of every joint's third (second)
  frame difference, averaged over frames per joint and multiplied by the frame rate cubed (squared); the
  scripts write their data's frame rate into the code. A sequence's value is the mean over its joints; the
  table shows mean ± population std over sequences.
- speed histogram (calc_histogram.py): |p[t+1] - p[t]| x frame rate of every joint, counted per joint in the
  bins np.arange(0, max + width, width) (max 49 cm/s, width 1 by default); faster steps fall outside.
  All sequences of a system are pooled. make_histogram appends the sum over all joints as the last column,
  "Total".
- Hellinger distance (hellinger_distance.py): sqrt(1 - sum sqrt(p q)) of normalised histograms. GENEA's
  get_histograms reads the last column, `original_array[:, -1]`: the all-joint "Total" (every joint the
  positions hold). The wrists-only histogram is the variant of QPGesture's authors (reprgesture.py).
- CCA (calc_cca.py, cca.py): sklearn's CCA(n_components=1, max_iter=1500) (find_CCA_scaling_vectors; the
  model calc_cca.py hands to calculate_CCA_score, which refits it on each pair) fitted to the pair after
  dropping coordinates whose std is at most 1e-8, and the Pearson correlation of the two projections; per
  sequence (each pair cut to its common length) and globally (all pairs concatenated).
- FGD (FGD/): the Fréchet distance of autoencoder features of windows, in fgd.py.
"""
from __future__ import annotations

import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from pipeline.contract import FPS
from pipeline.evaluation.common import (
    MeanStd,
    ProtocolBase,
    common_length_pairs,
    difference_norms,
    frames_by_dims,
    over_sequences,
)
from pipeline.evaluation.fgd import sample_frechet_distance
from pipeline.evaluation.inputs import Reference, Sequences
from pipeline.motion.positions import POSITION_JOINTS, joint_indices

# GENEA drops coordinates whose std is at most this before CCA (a fixed joint has no correlation):
# genea_numerical_evaluations cca.py, calculate_CCA_score: `np.where(std_of_array_one > 1e-8)`.
CONSTANT_DIM_STD = 1e-8
# genea_numerical_evaluations cca.py line 19 (find_CCA_scaling_vectors): `CCA(n_components=1, max_iter=1500)`.
GENEA_CCA_MAX_ITER = 1500
# sklearn's CCA default tolerance, which cca.py keeps (it passes no `tol`).
SKLEARN_CCA_TOL = 1e-6
# Ridge of the closed-form CCA solver: keeps the whitening finite for collinear joints.
CCA_RIDGE = 1e-6
CCA_SOLVERS = ("sklearn", "closed_form")
HIST_NORMALISATIONS = ("sum", "per_bin_total")
WRISTS = ("RightHand", "LeftHand")


# --- jerk and acceleration -----------------------------------------------------------------------

def average_derivative(positions: np.ndarray, order: int, fps: float) -> float:
    """GENEA's per-sequence average: mean over joints of the mean over frames of |order-th difference| x fps^order."""
    # Every joint has the same frame count, so the mean of per-joint means is the plain mean.
    return float(difference_norms(positions, order, fps).mean())


def jerk(positions: np.ndarray, fps: float = FPS) -> float:
    """Average jerk of one (F, J, 3) sequence in units/s^3 (GENEA's AJ)."""
    return average_derivative(positions, 3, fps)


def acceleration(positions: np.ndarray, fps: float = FPS) -> float:
    """Average acceleration of one (F, J, 3) sequence in units/s^2 (GENEA's AA)."""
    return average_derivative(positions, 2, fps)


# --- speed histograms and the Hellinger distance -------------------------------------------------

def bin_edges(width: float, max_speed: float) -> np.ndarray:
    """GENEA's np.arange(0, max + width, width), computed without float drift: edges k * width up to max."""
    if width <= 0 or max_speed <= 0:
        raise ValueError(f"bin width and maximum speed must be positive, got {width} and {max_speed}")
    return np.arange(round(max_speed / width) + 1) * float(width)


def joint_speed_counts(sequences: Sequence[np.ndarray], fps: float, edges: np.ndarray) -> np.ndarray:
    """(J, B) counts of every joint's frame-to-frame speed |p[t+1] - p[t]| x fps in the bins, pooled over sequences."""
    speeds = np.concatenate([difference_norms(p, 1, fps) for p in sequences])  # (sum F - 1, J)
    n_bins = len(edges) - 1
    # np.histogram's bins: [e_k, e_k+1), the last one closed; values outside are dropped.
    idx = np.searchsorted(edges, speeds, side="right") - 1
    idx[speeds == edges[-1]] = n_bins - 1
    inside = (speeds >= edges[0]) & (idx >= 0) & (idx < n_bins)
    joint = np.broadcast_to(np.arange(speeds.shape[1]), speeds.shape)
    counts = np.zeros((speeds.shape[1], n_bins))
    np.add.at(counts, (joint[inside], idx[inside]), 1.0)
    return counts


def selected_histogram(counts: np.ndarray, joints: Sequence[int], normalisation: str = "sum") -> np.ndarray:
    """The histogram the Hellinger distance compares: the chosen joints' counts added ("sum"), or divided bin by
    bin by all joints' counts ("per_bin_total", the released script; a bin no joint reaches counts 0)."""
    chosen = counts[list(joints)].sum(axis=0)
    if normalisation == "sum":
        return chosen
    if normalisation != "per_bin_total":
        raise ValueError(f"unknown histogram normalisation {normalisation!r}; choose from {HIST_NORMALISATIONS}")
    total = counts.sum(axis=0)
    return np.divide(chosen, total, out=np.zeros_like(chosen), where=total > 0)


def hellinger(p: np.ndarray, q: np.ndarray) -> float:
    """Hellinger distance sqrt(1 - sum sqrt(p q)) of two histograms after normalising each to sum 1."""
    p, q = np.asarray(p, dtype=np.float64), np.asarray(q, dtype=np.float64)
    if p.shape != q.shape:
        raise ValueError(f"histogram shapes differ: {p.shape} vs {q.shape}")
    if (p < 0).any() or (q < 0).any():
        raise ValueError("histograms must be non-negative")
    if p.sum() <= 0 or q.sum() <= 0:
        return float("nan")  # no speed inside the bins: nothing to compare
    # sqrt(0.5 sum (sqrt p - sqrt q)^2) equals sqrt(1 - BC) for normalised p, q but cannot go negative by
    # rounding, so identical histograms give exactly 0.
    diff = np.sqrt(p / p.sum()) - np.sqrt(q / q.sum())
    return float(np.sqrt(0.5 * np.sum(diff ** 2)))


# --- CCA -----------------------------------------------------------------------------------------

def _non_constant(x: np.ndarray, min_std: float) -> np.ndarray:
    return x[:, x.std(axis=0) > min_std]


def _pearson(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a - a.mean(), b - b.mean()
    denominator = np.linalg.norm(a) * np.linalg.norm(b)
    return float(a @ b / denominator) if denominator > 0 else float("nan")


def _inverse_sqrt(cov: np.ndarray, ridge: float) -> np.ndarray:
    w, v = np.linalg.eigh(cov + ridge * np.eye(cov.shape[0]))
    return (v / np.sqrt(np.maximum(w, ridge))) @ v.T  # rounding can push eigenvalues just below the ridge


def _closed_form_projections(x: np.ndarray, y: np.ndarray, ridge: float) -> tuple[np.ndarray, np.ndarray]:
    """The first canonical pair of z-scored x, y from the SVD of Cxx^-1/2 Cxy Cyy^-1/2 (ridge on both sides)."""
    x = (x - x.mean(0)) / x.std(0)
    y = (y - y.mean(0)) / y.std(0)
    n = x.shape[0] - 1
    wx, wy = _inverse_sqrt(x.T @ x / n, ridge), _inverse_sqrt(y.T @ y / n, ridge)
    u, _, vt = np.linalg.svd(wx @ (x.T @ y / n) @ wy)
    return x @ (wx @ u[:, 0]), y @ (wy @ vt[0])


def cca_score(first: np.ndarray, second: np.ndarray, solver: str = "sklearn", max_iter: int = GENEA_CCA_MAX_ITER,
              min_std: float = CONSTANT_DIM_STD, tol: float = SKLEARN_CCA_TOL) -> float:
    """First canonical correlation of two (F, D) or (F, J, 3) arrays of equal frame count (GENEA's
    calculate_CCA_score): constant coordinates dropped, the CCA fitted, Pearson's r of the projections.

    solver "sklearn" is GENEA's sklearn CCA(n_components=1) (iterative: `max_iter` NIPALS iterations, stopping
    early at `tol`); "closed_form" solves the same problem exactly by an SVD. NaN when a side has no varying
    coordinate.
    """
    x, y = frames_by_dims(first), frames_by_dims(second)
    if x.shape[0] != y.shape[0]:
        raise ValueError(f"frame counts differ: {x.shape[0]} vs {y.shape[0]}")
    if x.shape[0] < 3:
        raise ValueError(f"CCA needs at least 3 frames, got {x.shape[0]}")
    x, y = _non_constant(x, min_std), _non_constant(y, min_std)
    if x.shape[1] == 0 or y.shape[1] == 0:
        return float("nan")
    if solver == "sklearn":
        from sklearn.cross_decomposition import CCA
        from sklearn.exceptions import ConvergenceWarning
        from threadpoolctl import threadpool_limits

        # GENEA takes the last iterate either way; a few dozen columns gain nothing from BLAS threads, which
        # only spin when the cores are busy
        with warnings.catch_warnings(), threadpool_limits(1):
            warnings.simplefilter("ignore", ConvergenceWarning)
            a, b = CCA(n_components=1, max_iter=max_iter, tol=tol).fit(x, y).transform(x, y)
        return _pearson(a[:, 0], b[:, 0])
    if solver == "closed_form":
        return _pearson(*_closed_form_projections(x, y, CCA_RIDGE))
    raise ValueError(f"unknown CCA solver {solver!r}; choose from {CCA_SOLVERS}")


def global_cca(gen: Sequence[np.ndarray], truth: Sequence[np.ndarray], **kw) -> float:
    """CCA over all frames: each pair cut to its common length, all pairs concatenated, one CCA."""
    pairs = list(common_length_pairs(gen, truth))
    return cca_score(np.concatenate([g for g, _ in pairs]), np.concatenate([t for _, t in pairs]), **kw)


def per_sequence_cca(gen: Sequence[np.ndarray], truth: Sequence[np.ndarray], **kw) -> MeanStd:
    """CCA fitted and scored on each pair (cut to common length); mean ± population std, NaN pairs skipped."""
    return over_sequences([cca_score(g, t, **kw) for g, t in common_length_pairs(gen, truth)])


def fgd_pair(seqs: Sequences, truth: Sequences) -> tuple[float, float]:
    """(FGD in the autoencoder's feature space, FGD on its normalised input windows); NaN without 2 windows each."""
    def compute() -> tuple[float, float]:
        out = []
        for mine, theirs in ((seqs.fgd_features, truth.fgd_features), (seqs.fgd_raw, truth.fgd_raw)):
            ok = mine is not None and theirs is not None and len(mine) >= 2 and len(theirs) >= 2
            out.append(sample_frechet_distance(mine, theirs) if ok else float("nan"))
        return out[0], out[1]

    return seqs.cached(("fgd", id(truth)), compute)  # GENEA's and the Repr variant's FGD are the same


# --- the protocol --------------------------------------------------------------------------------

@dataclass(frozen=True)
class GeneaProtocol(ProtocolBase):
    """GENEA's numerical evaluations with every parameter the scripts fix."""

    name: ClassVar[str] = "genea"
    source: ClassVar[str] = "genea-workshop/genea_numerical_evaluations"
    columns: ClassVar[tuple[tuple[str, str, int], ...]] = (
        ("jerk", "Jerk", 2), ("acceleration", "Acceleration", 2), ("global_cca", "Global CCA", 3),
        ("cca", "Per-seq CCA", 3), ("hellinger", "Hellinger", 3), ("fgd", "FGD", 3), ("fgd_raw", "FGD raw", 1))

    fps: float = FPS  # frame rate of the positions (pipeline.contract)
    # What frame differences are multiplied by: the data's own rate here. calc_histogram.py's compute_velocity
    # writes its data's rate into the code (`return vel_norms * 30`), as calk_jerk_or_acceleration.py does.
    derivative_fps: float = FPS
    joints: tuple[str, ...] = POSITION_JOINTS  # joints of jerk, acceleration and CCA: every joint the positions hold
    available: tuple[str, ...] = POSITION_JOINTS  # the joints the positions hold, in order (for_positions)
    # hellinger_distance.py get_histograms: `actual_hist = original_array[:, -1]`, the "Total" column that
    # calc_histogram.py make_histogram appends (`predicted_total = np.sum(predicted_hists, axis=0)`, all joints)
    hist_joints: tuple[str, ...] = POSITION_JOINTS
    hist_bin_width: float = 1.0  # cm/s: calc_histogram.py main, `--width` default=1
    hist_max_speed: float = 49.0  # cm/s: calc_histogram.py make_histogram, `bins = np.arange(0, 49 + width, width)`
    # "Total" is the joints' counts added; hellinger_distance.py `normalize(hist)` divides by its sum
    hist_normalisation: str = "sum"
    cca_solver: str = "sklearn"  # cca.py: `from sklearn.cross_decomposition import CCA`
    cca_max_iter: int = GENEA_CCA_MAX_ITER  # cca.py line 19: CCA(n_components=1, max_iter=1500)
    cca_tol: float = SKLEARN_CCA_TOL  # cca.py passes no tol: sklearn's default 1e-06
    cca_min_std: float = CONSTANT_DIM_STD  # cca.py calculate_CCA_score: std > 1e-8 kept
    # stride of the FGD windows; 0: half the autoencoder's window, FGD/train_AE.py make_tensor
    # (`stride = n_frames // 2 if stride is None else stride`)
    fgd_stride: int = 0

    def _joints(self, sequences: Sequence[np.ndarray], joints: Sequence[str]) -> list[np.ndarray]:
        idx = joint_indices(joints, self.available)
        return [np.asarray(p)[:, idx] for p in sequences]

    def histogram(self, sequences: Sequence[np.ndarray]) -> np.ndarray:
        """The speed histogram of the chosen joints over all sequences, as the Hellinger distance sees it."""
        counts = joint_speed_counts(sequences, self.derivative_fps, bin_edges(self.hist_bin_width, self.hist_max_speed))
        return selected_histogram(counts, joint_indices(self.hist_joints, self.available), self.hist_normalisation)

    def kinematics(self, seqs: Sequences, ref: Reference) -> dict[str, float | MeanStd]:
        """Jerk, acceleration, CCA and the Hellinger distance (the part the Repr variant shares)."""
        pos, gt = self._joints(seqs.positions, self.joints), self._joints(ref.truth.positions, self.joints)
        cca = {"solver": self.cca_solver, "max_iter": self.cca_max_iter, "min_std": self.cca_min_std,
               "tol": self.cca_tol}
        key = ("cca", id(ref.truth), self.joints, *cca.values())  # the same CCA whatever the derivative scale
        both = seqs.cached(key, lambda: (global_cca(pos, gt, **cca), per_sequence_cca(pos, gt, **cca)))
        return {
            "jerk": over_sequences([average_derivative(p, 3, self.derivative_fps) for p in pos]),
            "acceleration": over_sequences([average_derivative(p, 2, self.derivative_fps) for p in pos]),
            "global_cca": both[0],
            "cca": both[1],
            "hellinger": hellinger(self.histogram(seqs.positions), self.histogram(ref.truth.positions)),
        }

    def score(self, seqs: Sequences, ref: Reference) -> dict[str, float | MeanStd]:
        """Every metric of this protocol for one method's sequences against the speaker's reference."""
        fgd, fgd_raw = fgd_pair(seqs, ref.truth)
        return {**self.kinematics(seqs, ref), "fgd": fgd, "fgd_raw": fgd_raw}
