"""Plane fitting: total least squares (SVD) and RANSAC."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from laserkit.errors import EstimationError, InputError
from laserkit.geometry._validate import as_points
from laserkit.geometry.planes import Plane

__all__ = ["PlaneFit", "fit_plane", "fit_plane_ransac"]


@dataclass(frozen=True)
class PlaneFit:
    """Result of a plane fit.

    Attributes
    ----------
    plane : Plane
    rms_mm : float
        RMS orthogonal residual of the inliers, mm.
    residuals_mm : ndarray, shape (N,)
        Signed residual of every input point, mm.
    inliers : ndarray of bool, shape (N,)
        Points used in the final fit (all of them for :func:`fit_plane`).
    covariance : ndarray, shape (3, 3)
        Covariance of (rotation of n about e1 [rad], about e2 [rad], d [mm]) from the residual
        scatter, where (e1, e2) is :meth:`Plane.basis`; a first-order estimate.
    """

    plane: Plane
    rms_mm: float
    residuals_mm: NDArray[np.float64]
    inliers: NDArray[np.bool_]
    covariance: NDArray[np.float64]

    @property
    def normal_std_rad(self) -> float:
        """Standard deviation of the normal direction (radians, both tilt axes combined)."""
        return float(np.sqrt(self.covariance[0, 0] + self.covariance[1, 1]))

    @property
    def distance_std_mm(self) -> float:
        """Standard deviation of the plane offset, mm."""
        return float(np.sqrt(self.covariance[2, 2]))


def _svd_plane(p: NDArray[np.float64], frame: str) -> tuple[Plane, NDArray[np.float64]]:
    c = p.mean(axis=0)
    _, s, vt = np.linalg.svd(p - c, full_matrices=False)
    if s.shape[0] < 2 or s[1] <= 1e-9 * max(s[0], 1e-300):
        raise EstimationError("plane fit: the points are collinear (or all equal)")
    n = vt[2]
    return Plane(n, float(n @ c), frame), c


def _covariance(p: NDArray[np.float64], plane: Plane, sigma: float) -> NDArray[np.float64]:
    # Linearise residual r_i = n.x_i - d for n -> n + a e1 + b e2: dr/da = e1.x_i, dr/db = e2.x_i,
    # dr/dd = -1; covariance = sigma^2 (J^T J)^-1.
    e1, e2 = plane.basis()
    J = np.column_stack([p @ e1, p @ e2, -np.ones(p.shape[0])])
    JtJ = J.T @ J
    try:
        return sigma**2 * np.linalg.inv(JtJ)
    except np.linalg.LinAlgError:
        return np.full((3, 3), np.inf)


def fit_plane(points: ArrayLike, frame: str = "") -> PlaneFit:
    """Total-least-squares plane through points.

    Parameters
    ----------
    points : array_like, shape (N, 3)
        mm, N >= 3.
    frame : str
        Frame name carried by the plane.

    Raises
    ------
    EstimationError
        Fewer than 3 points, or collinear points.
    """
    p = as_points(points, "points")
    if p.shape[0] < 3:
        raise EstimationError(f"plane fit needs at least 3 points, got {p.shape[0]}")
    plane, _ = _svd_plane(p, frame)
    r = plane.signed_distance(p)
    dof = max(p.shape[0] - 3, 1)
    sigma = float(np.sqrt(np.sum(r**2) / dof))
    rms = float(np.sqrt(np.mean(r**2)))
    return PlaneFit(plane, rms, r, np.ones(p.shape[0], bool), _covariance(p, plane, sigma))


def fit_plane_ransac(
    points: ArrayLike,
    threshold_mm: float,
    *,
    seed: int | np.random.Generator | None = 0,
    max_iterations: int = 1000,
    confidence: float = 0.999,
    frame: str = "",
) -> PlaneFit:
    """Robust plane fit: RANSAC on 3-point samples, then SVD refit on the inliers.

    Parameters
    ----------
    points : array_like, shape (N, 3)
        mm.
    threshold_mm : float
        Inlier distance, mm.
    seed : int or Generator
        Makes the result reproducible.
    max_iterations : int
        Upper bound; the loop stops earlier once ``confidence`` is reached.
    confidence : float
        Probability of having drawn at least one all-inlier sample.

    Raises
    ------
    EstimationError
        Fewer than 3 points, or no plane with at least 3 inliers.
    """
    p = as_points(points, "points")
    if threshold_mm <= 0:
        raise InputError(f"threshold_mm must be > 0, got {threshold_mm}")
    n_pts = p.shape[0]
    if n_pts < 3:
        raise EstimationError(f"RANSAC plane fit needs at least 3 points, got {n_pts}")
    rng = seed if isinstance(seed, np.random.Generator) else np.random.default_rng(seed)
    best_inliers = np.zeros(n_pts, bool)
    best_count = 0
    needed = max_iterations
    it = 0
    while it < min(needed, max_iterations):
        it += 1
        idx = rng.choice(n_pts, 3, replace=False)
        a, b, c = p[idx]
        n = np.cross(b - a, c - a)
        nn = np.linalg.norm(n)
        if nn < 1e-12:
            continue
        n /= nn
        inl = np.abs(p @ n - n @ a) < threshold_mm
        cnt = int(inl.sum())
        if cnt > best_count:
            best_count, best_inliers = cnt, inl
            w = cnt / n_pts
            denom = np.log(max(1.0 - w**3, 1e-300))
            needed = int(np.ceil(np.log(1.0 - confidence) / denom)) if denom < 0 else 1
    if best_count < 3:
        raise EstimationError("RANSAC plane fit: no plane with at least 3 inliers")
    # Refit and re-select inliers twice: the refit plane may gain or lose borderline points.
    inl = best_inliers
    for _ in range(2):
        plane, _ = _svd_plane(p[inl], frame)
        new = np.abs(plane.signed_distance(p)) < threshold_mm
        if new.sum() < 3 or np.array_equal(new, inl):
            break
        inl = new
    plane, _ = _svd_plane(p[inl], frame)
    r = plane.signed_distance(p)
    ri = r[inl]
    dof = max(int(inl.sum()) - 3, 1)
    sigma = float(np.sqrt(np.sum(ri**2) / dof))
    return PlaneFit(plane, float(np.sqrt(np.mean(ri**2))), r, inl, _covariance(p[inl], plane, sigma))
