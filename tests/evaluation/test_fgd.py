"""Fréchet distances against closed forms, the low-rank route against an eigenvalue route."""
from __future__ import annotations

import numpy as np
import pytest

from pipeline.evaluation.fgd import frechet_distance, sample_frechet_distance


def test_one_dimensional_gaussians():
    # d^2 = (mu1 - mu2)^2 + (sigma1 - sigma2)^2 for N(1, 4) and N(4, 1): 9 + 1
    assert frechet_distance(np.array([1.0]), np.array([[4.0]]), np.array([4.0]), np.array([[1.0]])) == pytest.approx(10.0)


def test_commuting_covariances_add_per_axis():
    # Same eigenvectors (a rotation R), eigenvalues (4, 9) and (1, 16): Tr(S1 + S2 - 2 sqrt(S1 S2)) = (2-1)^2 + (3-4)^2.
    c, s = np.cos(0.7), np.sin(0.7)
    r = np.array([[c, -s], [s, c]])
    s1, s2 = r @ np.diag([4.0, 9.0]) @ r.T, r @ np.diag([1.0, 16.0]) @ r.T
    assert frechet_distance(np.zeros(2), s1, np.array([1.0, 2.0]), s2) == pytest.approx(1 + 4 + 1 + 1)
    assert frechet_distance(np.zeros(2), s1, np.zeros(2), s1) == pytest.approx(0.0, abs=1e-9)


def _eigen_route(x: np.ndarray, y: np.ndarray) -> float:
    """Tr sqrt(S1 S2) = Tr sqrt(S1^1/2 S2 S1^1/2), a symmetric PSD matrix: eigh twice, no sqrtm."""
    s1, s2 = np.cov(x, rowvar=False), np.cov(y, rowvar=False)
    w, v = np.linalg.eigh(s1)
    half = (v * np.sqrt(np.clip(w, 0, None))) @ v.T
    inner = np.linalg.eigvalsh(half @ s2 @ half)
    diff = x.mean(0) - y.mean(0)
    return float(diff @ diff + np.trace(s1) + np.trace(s2) - 2 * np.sqrt(np.clip(inner, 0, None)).sum())


def test_sample_distance_in_both_regimes():
    rng = np.random.default_rng(0)
    few_dims = rng.normal(size=(200, 3)), rng.normal(1.0, 2.0, size=(150, 3))  # sqrtm route
    many_dims = rng.normal(size=(20, 60)), rng.normal(0.5, 1.5, size=(25, 60))  # fewer samples than dimensions
    for x, y in (few_dims, many_dims):
        assert sample_frechet_distance(x, y) == pytest.approx(_eigen_route(x, y), rel=1e-6)
    x = many_dims[0]
    assert sample_frechet_distance(x, x.copy()) == 0.0  # rounding below zero reads as identical
    with pytest.raises(ValueError, match="N >= 2"):
        sample_frechet_distance(x[:1], x)
    with pytest.raises(ValueError, match="dimensions differ"):
        sample_frechet_distance(x, x[:, :5])


def test_gaussian_samples_approach_the_closed_form():
    rng = np.random.default_rng(1)
    x = rng.normal(0.0, 1.0, size=(40000, 2))
    y = rng.normal([3.0, 0.0], [2.0, 1.0], size=(40000, 2))
    assert sample_frechet_distance(x, y) == pytest.approx(9.0 + 1.0, abs=0.1)  # 3^2 + (2 - 1)^2
