"""Two-view (stereo) triangulation of points seen by a calibrated rig, with their uncertainty.

Conventions: pixels ``(u, v)`` as measured (distorted), points in the **left camera frame** (mm),
the rig's ``right_from_left`` (``p_right = R p_left + T_mm``, :class:`~laserkit.camera.stereo.StereoRig`).

Method (``method="optimal"``, the default): the maximum-likelihood point under Gaussian pixel
noise of standard deviation ``sigma_left_px`` / ``sigma_right_px``: the point that minimises the
weighted reprojection error in *both* images, through the cameras' distortion,

    min_X  |proj_l(X) - u_l|^2 / s_l^2  +  |proj_r(R X + T) - u_r|^2 / s_r^2,

by Gauss-Newton from the linear (DLT) solution, vectorised over N points (3x3 normal equations
per point; it converges in 2-3 steps). Why this and not the alternatives:

* ``cv2.triangulatePoints`` (DLT, ``method="dlt"``: on undistorted pixels, as OpenCV expects)
  minimises an algebraic error, not a geometric one: unbiased only without noise, and it
  weights the two images by their (arbitrary) homogeneous scale.
* The midpoint of the two rays (``method="midpoint"``) minimises 3D distances, which weigh the
  farther camera's pixel error more; it is the worst of the three on noisy data.
* Hartley-Sturm's optimal correction (``cv2.correctMatches``) is the same maximum-likelihood
  estimate for *undistorted* pixels with equal noise in both images; Gauss-Newton in distorted
  pixels also handles lens distortion (the noise is isotropic in the measured image, not in
  the undistorted one) and different noise in the two images, and its last Jacobian gives the
  covariance for free.

Uncertainty: first order, ``Cov(X) = (J^T W J)^-1`` with ``J = d(u_l, v_l, u_r, v_r)/dX`` (4x3)
and ``W = diag(1/s_l^2, 1/s_l^2, 1/s_r^2, 1/s_r^2)``; this is ``J+ Sigma_px J+^T`` for the
weighted pseudo-inverse ``J+`` (pixels -> 3D). For a rectified rig the depth standard deviation
is ``Z^2 / (f b) * sqrt(s_l^2 + s_r^2)`` (``b`` baseline, ``f`` focal length in px).

Consistency: before triangulating, each pair's symmetric distance to the epipolar line
(:func:`~laserkit.camera.stereo.epipolar_distances`, px) is compared with ``max_epipolar_px``:
beyond it the two pixels are not images of the same point ("not the same dot").
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from laserkit.camera.model import CameraModel, project_jacobian_params
from laserkit.camera.stereo import StereoRig
from laserkit.errors import EstimationError, InputError
from laserkit.geometry import as_points, closest_points_between_lines

__all__ = [
    "Triangulation",
    "triangulate",
    "TRIANGULATION_METHODS",
    "DEFAULT_MAX_EPIPOLAR_PX",
]

TRIANGULATION_METHODS = ("optimal", "dlt", "midpoint")
#: Default epipolar gate, px: well above dot centring noise (< 0.3 px) plus the epipolar error
#: of a good stereo calibration (0.1-0.5 px), far below the distance to another spot.
DEFAULT_MAX_EPIPOLAR_PX = 2.0
_GN_ITERS = 10
_P_LEFT = np.hstack([np.eye(3), np.zeros((3, 1))])
_GN_TOL_MM = 1e-5


@dataclass(frozen=True, eq=False)
class Triangulation:
    """Triangulated points and their quality, N points.

    Attributes
    ----------
    points_mm : ndarray, shape (N, 3)
        mm, left camera frame.
    left_px, right_px : ndarray, shape (N, 2)
        The measured pixels (distorted), px.
    left_reprojected_px, right_reprojected_px : ndarray, shape (N, 2)
        Projections of ``points_mm`` into each image (with distortion), px.
    reprojection_error_px : ndarray, shape (N, 2)
        Distance between measured and reprojected pixel in the left and the right image, px.
    epipolar_distance_px : ndarray, shape (N,)
        Symmetric distance of the measured pixels to their epipolar lines, px.
    covariance_mm2 : ndarray, shape (N, 3, 3)
        First-order covariance of each point from the pixel noise, mm^2, left camera frame.
    sigma_px : ndarray, shape (N, 2)
        Pixel noise standard deviation assumed in the left and right image, px.
    consistent : ndarray of bool, shape (N,)
        ``epipolar_distance_px <= max_epipolar_px``.
    method : str
    max_epipolar_px : float
    """

    points_mm: NDArray[np.float64]
    left_px: NDArray[np.float64]
    right_px: NDArray[np.float64]
    left_reprojected_px: NDArray[np.float64]
    right_reprojected_px: NDArray[np.float64]
    reprojection_error_px: NDArray[np.float64]
    epipolar_distance_px: NDArray[np.float64]
    covariance_mm2: NDArray[np.float64]
    sigma_px: NDArray[np.float64]
    consistent: NDArray[np.bool_]
    method: str
    max_epipolar_px: float

    def __len__(self) -> int:
        return int(self.points_mm.shape[0])

    @property
    def std_mm(self) -> NDArray[np.float64]:
        """Standard deviation of x, y, z (left camera frame), shape (N, 3), mm."""
        return np.sqrt(np.einsum("nii->ni", self.covariance_mm2))

    @property
    def depth_std_mm(self) -> NDArray[np.float64]:
        """Standard deviation of z (depth along the left optical axis), shape (N,), mm."""
        return np.sqrt(self.covariance_mm2[:, 2, 2])

    @property
    def position_std_mm(self) -> NDArray[np.float64]:
        """``sqrt(trace(Cov))``: the RMS 3D error to expect, shape (N,), mm."""
        return np.sqrt(np.einsum("nii->n", self.covariance_mm2))

    @property
    def rms_reprojection_error_px(self) -> NDArray[np.float64]:
        """RMS of the two images' reprojection distances, shape (N,), px."""
        return np.sqrt(np.mean(self.reprojection_error_px**2, axis=1))

    def to_dict(self, index: int = 0) -> dict[str, Any]:
        """One point as a JSON-ready mapping (units in the key names; left camera frame)."""
        if not 0 <= index < len(self):
            raise InputError(f"Triangulation.to_dict: index {index} out of range for {len(self)} point(s)")
        i = index
        return {
            "point_mm": [float(v) for v in self.points_mm[i]],
            "left_px": [float(v) for v in self.left_px[i]],
            "right_px": [float(v) for v in self.right_px[i]],
            "reprojection_error_px": float(self.rms_reprojection_error_px[i]),
            "reprojection_error_left_px": float(self.reprojection_error_px[i, 0]),
            "reprojection_error_right_px": float(self.reprojection_error_px[i, 1]),
            "epipolar_distance_px": float(self.epipolar_distance_px[i]),
            "std_mm": [float(v) for v in self.std_mm[i]],
            "position_std_mm": float(self.position_std_mm[i]),
            "covariance_mm2": [[float(v) for v in row] for row in self.covariance_mm2[i]],
            "sigma_px": [float(v) for v in self.sigma_px[i]],
            "range_mm": float(np.linalg.norm(self.points_mm[i])),
            "method": self.method,
        }


def _sigmas(value: ArrayLike, n: int, name: str) -> NDArray[np.float64]:
    a = np.asarray(value, dtype=np.float64)
    if a.ndim == 0:
        a = np.full(n, float(a))
    elif a.shape != (n,):
        raise InputError(f"{name}: expected a scalar or shape ({n},), got {a.shape}")
    if not np.all(np.isfinite(a)) or np.any(a <= 0):
        raise InputError(f"{name}: pixel noise must be finite and > 0, got {a}")
    return a


def _params(*cams: CameraModel) -> NDArray[np.float64]:
    """(fx, fy, cx, cy, k1, k2, p1, p2, k3) of cameras, shape (len(cams), 9)."""
    return np.array([[c.fx, c.fy, c.cx, c.cy, *c.dist] for c in cams])


@dataclass(frozen=True, eq=False)
class _RigConstants:
    prm: NDArray[np.float64]  # (2, 9): left, right
    K: tuple[NDArray[np.float64], NDArray[np.float64]]
    dist: tuple[NDArray[np.float64], NDArray[np.float64]]
    R: NDArray[np.float64]
    T: NDArray[np.float64]
    E: NDArray[np.float64]
    f: tuple[float, float, float, float]  # fx_l, fy_l, fx_r, fy_r


@lru_cache(maxsize=16)
def _constants(rig: StereoRig) -> _RigConstants:
    """What every call needs of a rig, computed once per rig (a frozen value object, hashed by
    identity): one dot per frame makes the per-call cost of building K, E, ... matter."""
    return _RigConstants(_params(rig.left, rig.right), (rig.left.K, rig.right.K), (rig.left.dist, rig.right.dist),
                         np.array(rig.R), np.array(rig.T_mm), rig.essential,
                         (rig.left.fx, rig.left.fy, rig.right.fx, rig.right.fy))


def _project_jac(prm: NDArray[np.float64], P: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Pixels (M, 2) and d(u, v)/d(X, Y, Z) (M, 2, 3) of camera-frame points (M, 3), z > 0, with
    per-point camera parameters ``prm`` (M, 9) or (9,) (:func:`_params`).

    :func:`~laserkit.camera.model.project_jacobian_params` (both cameras in one pass: for one
    dot per frame the cost is the number of numpy calls, not the arithmetic), with plain
    Python floats for one or two points.
    """
    if P.shape[0] <= 2:
        return _project_jac_few(prm, P)
    return project_jacobian_params(prm, P)


def _proj1(prm: list[float], X: float, Y: float, Z: float) -> tuple[float, float, tuple[float, ...]]:
    """One point through one camera in plain floats: (u, v, (du/dX, du/dY, du/dZ, dv/dX, dv/dY, dv/dZ))."""
    fx, fy, cx, cy, k1, k2, p1, p2, k3 = prm
    iz = 1.0 / Z
    x, y = X * iz, Y * iz
    xx, yy, xy = x * x, y * y, x * y
    r2 = xx + yy
    rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    drad = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)
    u = fx * (x * rad + 2.0 * p1 * xy + p2 * (r2 + 2.0 * xx)) + cx
    v = fy * (y * rad + p1 * (r2 + 2.0 * yy) + 2.0 * p2 * xy) + cy
    a = rad + 2.0 * xx * drad + 2.0 * p1 * y + 6.0 * p2 * x
    b = 2.0 * xy * drad + 2.0 * p1 * x + 2.0 * p2 * y
    c = rad + 2.0 * yy * drad + 6.0 * p1 * y + 2.0 * p2 * x
    fxi, fyi = fx * iz, fy * iz
    return u, v, (fxi * a, fxi * b, -fxi * (a * x + b * y), fyi * b, fyi * c, -fyi * (b * x + c * y))


def _project_jac_few(prm: NDArray[np.float64], P: NDArray[np.float64]
                     ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """:func:`_project_jac` for one or two points in plain Python floats: the same formulas,
    about 20x faster than the array version when numpy's per-call cost is all there is (one dot
    seen by two cameras)."""
    m = P.shape[0]
    prm2 = np.broadcast_to(prm, (m, 9)).tolist()
    uv = np.empty((m, 2))
    J = np.empty((m, 2, 3))
    for i, ((X, Y, Z), row) in enumerate(zip(P.tolist(), prm2, strict=True)):
        u, v, j = _proj1(row, X, Y, Z)
        uv[i] = u, v
        J[i] = (j[:3], j[3:])
    return uv, J


def _gn_one(c: _RigConstants, X0: NDArray[np.float64], ul: NDArray[np.float64], ur: NDArray[np.float64],
            sl: float, sr: float) -> tuple[NDArray[np.float64], NDArray[np.float64], list[float], list[float]]:
    """The optimal method's Gauss-Newton for one point in plain floats (the vectorised loop's
    ~100 numpy calls cost 0.5 ms for one point; this is the same iteration, tested equal).

    Returns the point, its covariance (3, 3) and the two reprojected pixels.
    """
    pl_, pr_ = c.prm.tolist()
    (r00, r01, r02), (r10, r11, r12), (r20, r21, r22) = c.R.tolist()
    t0, t1, t2 = c.T.tolist()
    mu = (float(ul[0]), float(ul[1]), float(ur[0]), float(ur[1]))
    wl, wr = 1.0 / sl, 1.0 / sr
    X, Y, Z = (float(v) for v in X0)

    def normal(X: float, Y: float, Z: float) -> tuple[NDArray, NDArray, list[float], list[float]]:
        u1, v1, jl = _proj1(pl_, X, Y, Z)
        Xr, Yr, Zr = (r00 * X + r01 * Y + r02 * Z + t0, r10 * X + r11 * Y + r12 * Z + t1,
                      r20 * X + r21 * Y + r22 * Z + t2)
        u2, v2, jr = _proj1(pr_, Xr, Yr, Zr)
        # d(u_r)/dX_left = J_r R
        jr2 = [jr[0] * r00 + jr[1] * r10 + jr[2] * r20, jr[0] * r01 + jr[1] * r11 + jr[2] * r21,
               jr[0] * r02 + jr[1] * r12 + jr[2] * r22, jr[3] * r00 + jr[4] * r10 + jr[5] * r20,
               jr[3] * r01 + jr[4] * r11 + jr[5] * r21, jr[3] * r02 + jr[4] * r12 + jr[5] * r22]
        J = np.array([[wl * jl[0], wl * jl[1], wl * jl[2]], [wl * jl[3], wl * jl[4], wl * jl[5]],
                      [wr * jr2[0], wr * jr2[1], wr * jr2[2]], [wr * jr2[3], wr * jr2[4], wr * jr2[5]]])
        r = np.array([wl * (u1 - mu[0]), wl * (v1 - mu[1]), wr * (u2 - mu[2]), wr * (v2 - mu[3])])
        return J.T @ J, J.T @ r, [u1, v1], [u2, v2]

    A, g, pl, pr = normal(X, Y, Z)
    for _ in range(_GN_ITERS):
        try:
            d = np.linalg.solve(A, -g)
        except np.linalg.LinAlgError:
            break
        if max(abs(d[0]), abs(d[1]), abs(d[2])) < _GN_TOL_MM:
            break
        Xn, Yn, Zn = X + float(d[0]), Y + float(d[1]), Z + float(d[2])
        if not (Zn > 0 and r20 * Xn + r21 * Yn + r22 * Zn + t2 > 0):
            break
        X, Y, Z = Xn, Yn, Zn
        A, g, pl, pr = normal(X, Y, Z)
    return np.array([[X, Y, Z]]), A[None], pl, pr


def _project_both(c: _RigConstants, prm: NDArray[np.float64], X: NDArray[np.float64]
                  ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Pixels and Jacobians (N, 2, 3) of left-frame points in both cameras (z > 0 checked by caller);
    ``prm`` is :func:`_params` of (left, right) repeated N times each, shape (2N, 9)."""
    n = X.shape[0]
    uv, J = _project_jac(prm, np.concatenate([X, X @ c.R.T + c.T]))
    return uv[:n], J[:n], uv[n:], J[n:] @ c.R  # d(u_r)/dX_left = J_r R


def _normalized(rig: StereoRig, prm: NDArray[np.float64], ul: NDArray[np.float64], ur: NDArray[np.float64]
                ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Undistorted normalised coordinates (N, 2) of the left and right pixels.

    ``cv2.undistortPoints`` with a tight stopping criterion (10 us for one point, against 0.6 ms
    for :meth:`CameraModel.normalized_from_pixels`' vectorised Newton); its fixed-point iteration
    can stop short near the corners of strongly distorted images, so the result is checked by
    distorting it again, and :meth:`CameraModel.normalized_from_pixels` redoes any point off by
    more than 1e-6 px.
    """
    import cv2

    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 40, 1e-15)
    c = _constants(rig)
    out = []
    for K, dist, uv in ((c.K[0], c.dist[0], ul), (c.K[1], c.dist[1], ur)):
        out.append(cv2.undistortPoints(np.ascontiguousarray(uv.reshape(-1, 1, 2)), K, dist, None, None,
                                       criteria=crit).reshape(-1, 2).astype(np.float64))
    xy = np.concatenate(out)
    back, _ = _project_jac(prm, np.column_stack([xy, np.ones(len(xy))]))
    off = ~(np.abs(back - np.concatenate([ul, ur])).max(axis=1) <= 1e-6)
    if off.any():
        n = ul.shape[0]
        for k in np.flatnonzero(off):
            cam, uv = (rig.left, ul[k]) if k < n else (rig.right, ur[k - n])
            xy[k] = cam.normalized_from_pixels(uv)[0]
    return xy[: ul.shape[0]], xy[ul.shape[0]:]


def _epipolar_px(rig: StereoRig, xl: NDArray[np.float64], xr: NDArray[np.float64]) -> NDArray[np.float64]:
    """:func:`~laserkit.camera.stereo.epipolar_distances` from undistorted normalised coordinates.

    The same symmetric distance to the epipolar lines in ideal pixels, written with the essential
    matrix: with ``F = K_r^-T E K_l^-1`` the algebraic residual ``u_r^T F u_l = x_r^T E x_l`` and
    the line normals are ``(E x_l)_xy / f_r`` and ``(E^T x_r)_xy / f_l`` (no inverses, and the
    pixels are undistorted once for both uses).
    """
    n = xl.shape[0]
    hl = np.column_stack([xl, np.ones(n)])
    hr = np.column_stack([xr, np.ones(n)])
    c = _constants(rig)
    el = hl @ c.E.T  # E x_l: the line in the right image (normalised coordinates)
    er = hr @ c.E    # E^T x_r: the line in the left image
    res = np.abs(np.sum(el * hr, axis=1))
    fxl, fyl, fxr, fyr = c.f
    dr = res / np.hypot(el[:, 0] / fxr, el[:, 1] / fyr)
    dl = res / np.hypot(er[:, 0] / fxl, er[:, 1] / fyl)
    return 0.5 * (dr + dl)


def _in_front(rig: StereoRig, X: NDArray[np.float64]) -> NDArray[np.bool_]:
    c = _constants(rig)
    zr = X @ c.R[2] + c.T[2]
    return np.isfinite(X).all(axis=1) & (X[:, 2] > 0) & (zr > 0)


def _dlt(rig: StereoRig, xl: NDArray[np.float64], xr: NDArray[np.float64]) -> NDArray[np.float64]:
    import cv2

    # cv2.triangulatePoints on undistorted normalised coordinates: P = [I | 0] and [R | T] (the
    # intrinsics only rescale the rows; normalised coordinates keep the two images' rows alike).
    c = _constants(rig)
    Xh = cv2.triangulatePoints(_P_LEFT, np.hstack([c.R, c.T[:, None]]), np.ascontiguousarray(xl.T),
                               np.ascontiguousarray(xr.T))
    with np.errstate(divide="ignore", invalid="ignore"):
        return (Xh[:3] / Xh[3]).T.astype(np.float64)


def _midpoint(rig: StereoRig, xl: NDArray[np.float64], xr: NDArray[np.float64]) -> NDArray[np.float64]:
    n = xl.shape[0]
    dl = np.column_stack([xl, np.ones(n)])
    dr = np.column_stack([xr, np.ones(n)]) @ rig.R  # right rays in the left frame: R^T d
    cr = -rig.R.T @ rig.T_mm  # right camera centre in the left frame
    try:
        q1, q2, _ = closest_points_between_lines(np.zeros(3), dl, cr, dr)
    except InputError:
        raise EstimationError("triangulation: the two rays are parallel (point at infinity)") from None
    return 0.5 * (q1 + q2)


def triangulate(
    rig: StereoRig,
    left_px: ArrayLike,
    right_px: ArrayLike,
    *,
    sigma_left_px: ArrayLike = 0.1,
    sigma_right_px: ArrayLike | None = None,
    method: str = "optimal",
    max_epipolar_px: float | None = DEFAULT_MAX_EPIPOLAR_PX,
    on_inconsistent: str = "raise",
) -> Triangulation:
    """3D points (left camera frame) from corresponding pixels of a stereo rig.

    Parameters
    ----------
    rig : StereoRig
    left_px, right_px : array_like, shape (N, 2) or (2,)
        Measured (distorted) pixels ``(u, v)`` of the same points in the left and right images.
    sigma_left_px, sigma_right_px : float or array_like of shape (N,)
        Standard deviation of each pixel coordinate in each image, px (the detector's
        ``Spot.sigma_px``); the right defaults to the left. They weight the two images in the
        optimal method and set the covariance.
    method : {"optimal", "dlt", "midpoint"}
        See the module docstring.
    max_epipolar_px : float or None
        Epipolar gate, px (None: no check).
    on_inconsistent : {"raise", "flag"}
        A pair beyond the gate raises :class:`EstimationError` ("not the same dot"), or is only
        flagged in ``consistent`` (its point is still computed).

    Returns
    -------
    Triangulation

    Raises
    ------
    InputError
        Bad shapes, non-finite pixels, bad sigma, unknown method.
    EstimationError
        A pair fails the epipolar gate (``on_inconsistent="raise"``), a point triangulates
        behind a camera or at infinity (parallel rays).
    """
    if method not in TRIANGULATION_METHODS:
        raise InputError(f"triangulation method: expected one of {TRIANGULATION_METHODS}, got {method!r}")
    if on_inconsistent not in ("raise", "flag"):
        raise InputError(f"on_inconsistent: expected 'raise' or 'flag', got {on_inconsistent!r}")
    if not isinstance(rig, StereoRig):
        raise InputError(f"triangulate: expected a StereoRig, got {type(rig).__name__}")
    ul = as_points(left_px, "left_px", dim=2)
    ur = as_points(right_px, "right_px", dim=2)
    if ul.shape != ur.shape:
        raise InputError(f"triangulate: left_px {ul.shape} and right_px {ur.shape} differ in shape")
    n = ul.shape[0]
    if n == 0:
        raise InputError("triangulate: no points given (shape (0, 2))")
    sl = _sigmas(sigma_left_px, n, "sigma_left_px")
    sr = sl if sigma_right_px is None else _sigmas(sigma_right_px, n, "sigma_right_px")
    if max_epipolar_px is not None and not (np.isfinite(max_epipolar_px) and max_epipolar_px > 0):
        raise InputError(f"max_epipolar_px must be > 0 or None, got {max_epipolar_px}")

    const = _constants(rig)
    if n == 1 and method == "optimal":
        return _triangulate_one(rig, const, ul, ur, float(sl[0]), float(sr[0]), max_epipolar_px, on_inconsistent)
    prm = const.prm if n == 1 else np.repeat(const.prm, n, axis=0)
    xl, xr = _normalized(rig, prm, ul, ur)
    epi = _epipolar_px(rig, xl, xr)
    consistent = np.ones(n, bool) if max_epipolar_px is None else epi <= max_epipolar_px
    if on_inconsistent == "raise" and not consistent.all():
        bad = np.flatnonzero(~consistent)
        k = int(bad[np.argmax(epi[bad])])
        which = f"point {k}: " if n > 1 else ""
        raise EstimationError(
            f"not the same dot: {which}left {ul[k].round(2).tolist()} px and right {ur[k].round(2).tolist()} px are "
            f"{epi[k]:.2f} px from each other's epipolar lines (max {max_epipolar_px:g} px)"
            + (f"; {bad.size} of {n} pairs fail" if bad.size > 1 else ""))

    X = _midpoint(rig, xl, xr) if method == "midpoint" else _dlt(rig, xl, xr)
    if method == "optimal":
        behind = ~_in_front(rig, X)
        if behind.any():  # DLT sign ambiguity or a near-parallel pair: start from the midpoint instead
            X[behind] = _midpoint(rig, xl[behind], xr[behind])
    front = _in_front(rig, X)
    if not front.all():
        k = int(np.flatnonzero(~front)[0])
        raise EstimationError(
            f"triangulation: point {k} (left {ul[k].round(2).tolist()} px, right {ur[k].round(2).tolist()} px) "
            "lies behind a camera or at infinity: the pixels cannot be the same point (wrong correspondence, "
            "or swapped left and right images)")

    w = np.column_stack([1 / sl, 1 / sl, 1 / sr, 1 / sr])  # (N, 4) weights 1/sigma
    meas = np.hstack([ul, ur])
    pl, Jl, pr, Jr = _project_both(const, prm, X)
    J = np.concatenate([Jl, Jr], axis=1) * w[:, :, None]
    JtJ = np.einsum("nki,nkj->nij", J, J)
    for _ in range(_GN_ITERS if method == "optimal" else 0):
        r = (np.hstack([pl, pr]) - meas) * w
        try:
            step = np.linalg.solve(JtJ, -np.einsum("nki,nk->ni", J, r)[:, :, None])[:, :, 0]
        except np.linalg.LinAlgError:
            break  # singular: parallel rays, reported below
        if np.max(np.abs(step), initial=0.0) < _GN_TOL_MM:
            break  # converged: J and the residuals are those of X
        Xn = X + step
        X = np.where(_in_front(rig, Xn)[:, None], Xn, X)
        pl, Jl, pr, Jr = _project_both(const, prm, X)
        J = np.concatenate([Jl, Jr], axis=1) * w[:, :, None]
        JtJ = np.einsum("nki,nkj->nij", J, J)
    return _result(X, JtJ, pl, pr, ul, ur, epi, sl, sr, consistent, method, max_epipolar_px)


def _triangulate_one(rig: StereoRig, c: _RigConstants, ul: NDArray[np.float64], ur: NDArray[np.float64], sl: float,
                     sr: float, max_epipolar_px: float | None, on_inconsistent: str) -> Triangulation:
    """:func:`triangulate` for one point, method ``optimal``: the same steps in plain floats where
    numpy's per-call cost would dominate (a tracker triangulates one dot per frame; 0.15 ms
    instead of 0.6 ms). Tested equal to the array code."""
    import cv2

    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 40, 1e-15)
    xy = []
    for K, dist, uv, prm in ((c.K[0], c.dist[0], ul, c.prm[0]), (c.K[1], c.dist[1], ur, c.prm[1])):
        x, y = cv2.undistortPoints(np.ascontiguousarray(uv.reshape(1, 1, 2)), K, dist, None, None,
                                   criteria=crit).reshape(2).tolist()
        bu, bv, _ = _proj1(prm.tolist(), x, y, 1.0)
        if not (abs(bu - float(uv[0, 0])) <= 1e-6 and abs(bv - float(uv[0, 1])) <= 1e-6):
            x, y = (float(t) for t in (rig.left if prm is c.prm[0] else rig.right).normalized_from_pixels(uv)[0])
        xy.append((x, y))
    (xl, yl), (xr, yr) = xy
    E = c.E.tolist()
    el = [E[i][0] * xl + E[i][1] * yl + E[i][2] for i in range(3)]  # E x_l
    er = [E[0][i] * xr + E[1][i] * yr + E[2][i] for i in range(3)]  # E^T x_r
    res = abs(el[0] * xr + el[1] * yr + el[2])
    fxl, fyl, fxr, fyr = c.f
    epi = 0.5 * (res / math.hypot(el[0] / fxr, el[1] / fyr) + res / math.hypot(er[0] / fxl, er[1] / fyl))
    ok = max_epipolar_px is None or epi <= max_epipolar_px
    if not ok and on_inconsistent == "raise":
        raise EstimationError(
            f"not the same dot: left {ul[0].round(2).tolist()} px and right {ur[0].round(2).tolist()} px are "
            f"{epi:.2f} px from each other's epipolar lines (max {max_epipolar_px:g} px)")
    xln, xrn = np.array([[xl, yl]]), np.array([[xr, yr]])
    X = _dlt(rig, xln, xrn)
    if not _in_front(rig, X).all():
        X = _midpoint(rig, xln, xrn)
        if not _in_front(rig, X).all():
            raise EstimationError(
                f"triangulation: point 0 (left {ul[0].round(2).tolist()} px, right {ur[0].round(2).tolist()} px) "
                "lies behind a camera or at infinity: the pixels cannot be the same point (wrong correspondence, "
                "or swapped left and right images)")
    Xo, JtJ, pl, pr = _gn_one(c, X[0], ul[0], ur[0], sl, sr)
    return _result(Xo, JtJ, np.array([pl]), np.array([pr]), ul, ur, np.array([epi]), np.array([sl]),
                   np.array([sr]), np.array([ok]), "optimal", max_epipolar_px)


def _result(X: NDArray[np.float64], JtJ: NDArray[np.float64], pl: NDArray[np.float64], pr: NDArray[np.float64],
            ul: NDArray[np.float64], ur: NDArray[np.float64], epi: NDArray[np.float64], sl: NDArray[np.float64],
            sr: NDArray[np.float64], consistent: NDArray[np.bool_], method: str, max_epipolar_px: float | None
            ) -> Triangulation:
    # Parallel rays make JtJ (nearly) singular along the ray: the point is at infinity. Its
    # determinant against the cube of its mean eigenvalue is a cheap condition measure.
    tr = np.einsum("nii->n", JtJ) / 3.0
    singular = ~(np.linalg.det(JtJ) > 1e-15 * tr**3)
    if singular.any():
        k = int(np.flatnonzero(singular)[0])
        raise EstimationError(f"triangulation: point {k} is (nearly) at infinity: the two rays are parallel")
    cov = np.linalg.inv(JtJ)
    err = np.column_stack([np.linalg.norm(pl - ul, axis=1), np.linalg.norm(pr - ur, axis=1)])
    return Triangulation(
        points_mm=X, left_px=ul, right_px=ur, left_reprojected_px=pl, right_reprojected_px=pr,
        reprojection_error_px=err, epipolar_distance_px=epi, covariance_mm2=cov,
        sigma_px=np.column_stack([sl, sr]), consistent=consistent, method=method,
        max_epipolar_px=float("inf") if max_epipolar_px is None else float(max_epipolar_px),
    )
