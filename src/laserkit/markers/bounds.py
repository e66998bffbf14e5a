"""Cramer-Rao bounds of the markers' estimates from the rig geometry, the camera model and the
spot noise: the smallest covariance any unbiased estimator can reach, ``(J^T J)^-1`` with J the
Jacobian of the spot pixels (divided by their noise) with respect to the parameters, evaluated
at the true geometry. The ``ml`` estimators reach it when the noise is small."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from laserkit.camera import CameraModel
from laserkit.errors import EstimationError, InputError
from laserkit.geometry import Plane, Pose
from laserkit.markers._batch import STEPS, BatchModel
from laserkit.markers.model import predict_pixels_jacobian, spot_points
from laserkit.markers.objective_model import small_rotation_std_rad
from laserkit.markers.rig import BeamRig
from laserkit.markers.subject import _calibration_sigma_px, axis_distance_mm
from laserkit.markers.wall import params_from_plane, plane_from_params

__all__ = ["SubjectBound", "ObjectiveBound", "subject_crb", "objective_crb", "visible_spots"]


def _check_sigma(sigma_px: float) -> float:
    s = float(sigma_px)
    if not s > 0:
        raise InputError(f"sigma_px must be > 0, got {sigma_px}")
    return s


@dataclass(frozen=True)
class SubjectBound:
    """Cramer-Rao bound of the subject view.

    Attributes
    ----------
    covariance : ndarray, shape (3, 3)
        Of (theta_x rad, theta_y rad, plane distance mm).
    distance_std_mm : float
        Of the distance along the optical axis.
    theta_x_std_rad, theta_y_std_rad : float
    """

    covariance: NDArray[np.float64]
    distance_std_mm: float
    theta_x_std_rad: float
    theta_y_std_rad: float

    def to_dict(self) -> dict[str, Any]:
        return {"distance_std_mm": self.distance_std_mm, "theta_x_std_deg": float(np.degrees(self.theta_x_std_rad)),
                "theta_y_std_deg": float(np.degrees(self.theta_y_std_rad))}


def subject_crb(camera: CameraModel, rig: BeamRig, plane: Plane, sigma_px: float = 0.05) -> SubjectBound:
    """The bound of the wall plane measured from ``rig``'s spots seen by ``camera``.

    With a calibrated rig (beams with ``direction_std_rad`` / ``origin_std_mm``) the beams'
    calibration spread is added to the spot noise, as the estimator does: the bound then
    includes what the calibration leaves.

    Raises
    ------
    EstimationError
        A beam misses the wall, or the rig cannot fix the plane (collinear spots).
    """
    s = _check_sigma(sigma_px)
    p = params_from_plane(plane)
    _, J = predict_pixels_jacobian(camera, rig.origins, rig.directions, p)
    # A calibrated rig's uncertainty spreads each spot as the estimator assumes (subject.py).
    sig = np.sqrt(s**2 + _calibration_sigma_px(camera, rig, p) ** 2)
    J = (J / sig[:, None, None]).reshape(-1, 3)
    try:
        cov = np.linalg.inv(J.T @ J)
    except np.linalg.LinAlgError:
        raise EstimationError("degenerate rig: its spots cannot fix the wall plane") from None
    h = np.array([1e-7, 1e-7, 1e-4])
    g = np.empty(3)
    z0 = axis_distance_mm(plane)
    for k in range(3):
        q = p.copy()
        q[k] += h[k]
        g[k] = (axis_distance_mm(plane_from_params(q)) - z0) / h[k]
    return SubjectBound(cov, float(np.sqrt(g @ cov @ g)), float(np.sqrt(cov[0, 0])), float(np.sqrt(cov[1, 1])))


@dataclass(frozen=True)
class ObjectiveBound:
    """Cramer-Rao bound of the objective view.

    Attributes
    ----------
    covariance : ndarray, shape (9, 9)
        Of (theta_x, theta_y, distance_mm, rotvec (3), t_mm (3)).
    position_std_mm : ndarray, shape (3,)
        Of camera 2's centre in camera 1's frame.
    rotation_std_rad : ndarray, shape (3,)
        Of small rotations of camera 2 about camera 1's axes.
    fused : bool
    spots_cam1, spots_cam2 : int
        Spots that entered the bound (visible in each image).
    """

    covariance: NDArray[np.float64]
    position_std_mm: NDArray[np.float64]
    rotation_std_rad: NDArray[np.float64]
    fused: bool
    spots_cam1: int
    spots_cam2: int

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready; an unobservable component (infinite standard deviation) is None."""
        fin = lambda v: float(v) if np.isfinite(v) else None  # noqa: E731
        return {"position_std_mm": [fin(v) for v in self.position_std_mm],
                "rotation_std_deg": [fin(np.degrees(v)) for v in self.rotation_std_rad],
                "fused": self.fused, "spots_cam1": self.spots_cam1, "spots_cam2": self.spots_cam2}


def _bounded_inverse(info: NDArray) -> NDArray:
    """Inverse of a Fisher information matrix; parameters that touch a direction without
    information (a first-order degeneracy, e.g. camera 2 exactly parallel to the wall seen by
    camera 1 alone) get infinite variance instead of an error."""
    scale = np.sqrt(np.maximum(np.diag(info), 1e-300))
    w, V = np.linalg.eigh(info / np.outer(scale, scale))
    null = w <= 1e-13 * max(float(w[-1]), 1e-300)
    good = ~null
    cov = (V[:, good] / w[good]) @ V[:, good].T
    cov = cov / np.outer(scale, scale)
    if null.any():
        touched = np.any(np.abs(V[:, null]) > 1e-6, axis=1)
        cov[touched, :] = np.inf
        cov[:, touched] = np.inf
    return cov


def _with_calibration(model: BatchModel, x: NDArray, cam1: CameraModel, rig1: BeamRig, rig2: BeamRig,
                      cam2: CameraModel | None, i1: NDArray, i2: NDArray, n_c2: int, loc: dict) -> BatchModel:
    """The model's weights with the beams' calibration spread added (as the estimator does)."""
    from laserkit.markers.objective import Observations, _inflate

    def grp(w: NDArray | None, uv: NDArray | None, idx: NDArray) -> tuple | None:
        if w is None or uv is None:
            return None
        return idx, uv, 1.0 / w

    base = Observations(grp(model.w_own, model.uv_own, i1), grp(model.w_oth, model.uv_oth, i2))  # type: ignore[arg-type]
    if cam2 is not None:
        base = Observations(base.c1_own, base.c1_other, grp(model.w_c2own, model.uv_c2own, loc["j2"]),
                            grp(model.w_c2oth, model.uv_c2oth, loc["j1"]))
    inf = _inflate(base, base, x, cam1, rig1, rig2, cam2)
    model.w_own, model.w_oth = 1.0 / inf.c1_own[2], 1.0 / inf.c1_other[2]
    if cam2 is not None:
        model.w_c2own = 1.0 / inf.c2_own[2] if inf.c2_own is not None else model.w_c2own
        model.w_c2oth = 1.0 / inf.c2_other[2] if inf.c2_other is not None else model.w_c2oth
    del n_c2
    return model


def visible_spots(camera: CameraModel, points_cam: NDArray, margin_px: float = 5.0) -> NDArray[np.bool_]:
    """Which 3D points (N, 3) in a camera's frame fall inside its image (with a margin)."""
    front = points_cam[:, 2] > 0
    px = camera.project(points_cam, allow_behind=True)
    return front & camera.in_image(px, margin_px)


def objective_crb(
    cam1: CameraModel,
    rig1: BeamRig,
    rig2: BeamRig,
    plane: Plane,
    cam1_from_cam2: Pose,
    sigma_px: float = 0.05,
    cam2: CameraModel | None = None,
) -> ObjectiveBound:
    """The bound of camera 2's pose (and the wall) from the spots camera 1 sees, and with
    ``cam2`` also those camera 2 sees (fusion). Spots outside an image are left out."""
    s = _check_sigma(sigma_px)
    R, T = cam1_from_cam2.R, cam1_from_cam2.t_mm
    X1 = spot_points(rig1, plane)
    rig2_in_1 = type(rig1)(tuple(type(b)(b.name, b.color, R @ b.origin_mm + T, R @ b.direction)
                                 for b in rig2.beams), "cam1")
    X2 = spot_points(rig2_in_1, plane)
    v1, v2 = visible_spots(cam1, X1), visible_spots(cam1, X2)
    if v1.sum() < 3:
        raise EstimationError("fewer than 3 of camera 1's own spots are in its image")
    i1, i2 = np.flatnonzero(v1), np.flatnonzero(v2)
    uv1, uv2 = cam1.project(X1[i1]), cam1.project(X2[i2])
    model = BatchModel(cam1, rig1.origins[i1], rig1.directions[i1], uv1, np.full(len(i1), 1.0 / s),
                       rig2.origins[i2], rig2.directions[i2], uv2, np.full(len(i2), 1.0 / s))
    n_c2 = 0
    if cam2 is not None:
        X2c = (X2 - T) @ R
        X1c = (X1 - T) @ R
        w2, w1 = visible_spots(cam2, X2c), visible_spots(cam2, X1c)
        j2, j1 = np.flatnonzero(w2), np.flatnonzero(w1)
        model.cam2 = cam2
        model.o_c2own, model.b_c2own = rig2.origins[j2], rig2.directions[j2]
        model.uv_c2own, model.w_c2own = cam2.project(X2c[j2]) if len(j2) else np.zeros((0, 2)), np.full(len(j2), 1 / s)
        model.o_c2oth, model.b_c2oth = rig1.origins[j1], rig1.directions[j1]
        model.uv_c2oth, model.w_c2oth = cam2.project(X1c[j1]) if len(j1) else np.zeros((0, 2)), np.full(len(j1), 1 / s)
        n_c2 = len(j1) + len(j2)
    x = np.concatenate([params_from_plane(plane), Rotation.from_matrix(R).as_rotvec(), T])
    model = _with_calibration(model, x, cam1, rig1, rig2, cam2, i1, i2, n_c2, locals())
    # Central differences at the truth (residuals are zero there).
    J = np.empty((model.n_residuals(), 9))
    for k in range(9):
        xp, xm = x.copy(), x.copy()
        xp[k] += STEPS[k] * 10
        xm[k] -= STEPS[k] * 10
        rp, rm = model.residuals(xp[None])[0], model.residuals(xm[None])[0]
        if not (np.all(np.isfinite(rp)) and np.all(np.isfinite(rm))):
            raise EstimationError("a beam grazes the wall at this pose: the bound is undefined")
        J[:, k] = (rp - rm) / (20 * STEPS[k])
    if rig2.max_divergence_rad() < 1e-6:
        raise EstimationError("degenerate rig: all camera-2 beams are parallel, so camera 2's distance along "
                              "them cannot be observed")
    cov = _bounded_inverse(J.T @ J)
    sd = np.sqrt(np.diag(cov))
    return ObjectiveBound(cov, sd[6:9], small_rotation_std_rad(cov, x[3:6]), cam2 is not None, len(i1) + len(i2),
                          n_c2)
