"""Fréchet gesture distance: the Fréchet distance between Gaussians fitted to two sets of motion windows.

GENEA's FGD (genea_numerical_evaluations/FGD, after Yoon et al. 2020): windows of n frames are cut from each
sequence with a stride of n // 2 (pipeline/motion/windows.py), normalised by the training data's per-dimension
mean and std, and embedded by the autoencoder's encoder; FGD is the Fréchet distance of the generated and the
real features (feature space), or of the normalised windows themselves, flattened (raw space):

    d^2 = |mu_1 - mu_2|^2 + Tr(S_1 + S_2 - 2 (S_1 S_2)^(1/2))

with sample means and unbiased covariances (numpy's cov). `frechet_distance` is the reference formula with
scipy.linalg.sqrtm. `sample_frechet_distance` gives the same number from the samples; when there are fewer
samples than dimensions (raw windows have thousands) it uses Tr (S_1 S_2)^(1/2) = ||A^T B||_* / sqrt((n-1)(m-1))
for the centred samples A (d x n), B (d x m): the non-zero eigenvalues of A A^T B B^T are the squared
singular values of A^T B, so no d x d matrix is formed.
"""
from __future__ import annotations

import numpy as np

# GENEA's fallback when the product of covariances is singular: this much added to both diagonals.
SINGULAR_EPS = 1e-6
# Imaginary parts of sqrtm above this are an error (GENEA's check), below it rounding noise.
IMAGINARY_ATOL = 1e-3
# A distance this small relative to the traces is rounding: identical sets can come out at +-1e-14.
ROUNDING = 1e-9


def frechet_distance(mu1: np.ndarray, sigma1: np.ndarray, mu2: np.ndarray, sigma2: np.ndarray,
                     eps: float = SINGULAR_EPS) -> float:
    """Fréchet distance of N(mu1, sigma1) and N(mu2, sigma2) by the matrix square root (scipy.linalg.sqrtm)."""
    from scipy import linalg

    mu1, mu2 = np.atleast_1d(np.asarray(mu1, np.float64)), np.atleast_1d(np.asarray(mu2, np.float64))
    s1, s2 = np.atleast_2d(np.asarray(sigma1, np.float64)), np.atleast_2d(np.asarray(sigma2, np.float64))
    if mu1.shape != mu2.shape or s1.shape != s2.shape or s1.shape != (mu1.size, mu1.size):
        raise ValueError(f"means {mu1.shape}/{mu2.shape} and covariances {s1.shape}/{s2.shape} do not match")
    diff = mu1 - mu2
    covmean = linalg.sqrtm(s1 @ s2)
    if not np.isfinite(covmean).all():  # a singular product: GENEA retries with eps on both diagonals
        offset = np.eye(s1.shape[0]) * eps
        covmean = linalg.sqrtm((s1 + offset) @ (s2 + offset))
    if np.iscomplexobj(covmean):
        if not np.allclose(np.diagonal(covmean).imag, 0, atol=IMAGINARY_ATOL):
            raise ValueError(f"sqrtm has an imaginary component {np.max(np.abs(covmean.imag)):.3g}")
        covmean = covmean.real
    return _clamped(diff @ diff + np.trace(s1) + np.trace(s2), 2.0 * np.trace(covmean))


def _samples(x: np.ndarray, what: str) -> np.ndarray:
    a = np.asarray(x, dtype=np.float64)
    if a.ndim != 2 or a.shape[0] < 2:
        raise ValueError(f"{what} must be (N >= 2, D) samples, got shape {a.shape}")
    return a


def sample_frechet_distance(x: np.ndarray, y: np.ndarray) -> float:
    """Fréchet distance of Gaussians fitted (mean, unbiased covariance) to the rows of x (N, D) and y (M, D)."""
    x, y = _samples(x, "first sample set"), _samples(y, "second sample set")
    if x.shape[1] != y.shape[1]:
        raise ValueError(f"sample dimensions differ: {x.shape[1]} vs {y.shape[1]}")
    n, m, d = x.shape[0], y.shape[0], x.shape[1]
    if n * m >= d * d:  # few dimensions: the reference route costs less
        return frechet_distance(x.mean(0), np.cov(x, rowvar=False), y.mean(0), np.cov(y, rowvar=False))
    a, b = x - x.mean(0), y - y.mean(0)
    diff = x.mean(0) - y.mean(0)
    trace_x, trace_y = np.sum(a * a) / (n - 1), np.sum(b * b) / (m - 1)
    # Tr (S_x S_y)^(1/2): the singular values of A^T B are the square roots of S_x S_y's eigenvalues, scaled.
    nuclear = np.linalg.svd(a @ b.T, compute_uv=False).sum()
    return _clamped(diff @ diff + trace_x + trace_y, 2.0 * nuclear / np.sqrt((n - 1) * (m - 1)))


def _clamped(total: float, cross: float) -> float:
    """total - cross, with a difference within rounding of zero reported as 0 (identical sets)."""
    d = float(total - cross)
    return 0.0 if abs(d) < ROUNDING * max(abs(total), 1.0) else d
