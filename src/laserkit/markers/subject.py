"""Subject view: the wall's plane in a camera's frame from that camera's own laser spots.

Two estimators:

``paper``
    The published closed form: each spot gives a 3D point on its beam assumed parallel to the
    optical axis through its nominal origin, with the pinhole model without lens distortion;
    the plane goes through the 3 points (least squares through more), and the angles follow
    from its normal. It has no model of beam installation error or distortion, which were the
    published system's largest errors.
``ml``
    Maximum likelihood: the plane's three parameters (theta_x, theta_y, distance) minimise
    the noise-weighted reprojection error of the predicted spot centres, with the calibrated
    beams (any directions) and the full lens model; Gauss-Newton with analytic derivatives.
    Its covariance is the inverse Fisher information, which is the Cramer-Rao bound at the
    solution.
"""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from laserkit.camera import CameraModel
from laserkit.errors import EstimationError, InputError
from laserkit.geometry import Plane, fit_plane
from laserkit.laser.spots import Spot
from laserkit.markers._solve import levenberg_marquardt
from laserkit.markers.model import predict_pixels_jacobian, ray_beam_points
from laserkit.markers.rig import BeamRig
from laserkit.markers.wall import axis_distance_mm, params_from_plane, plane_from_params

__all__ = ["AssignedSpot", "SubjectView", "solve_subject_ml", "solve_subject_paper", "estimate_subject",
           "subject_alternatives", "ambiguity_error", "assign_spots_to_own_beams", "METHODS"]

METHODS = ("ml", "paper")


@dataclass(frozen=True)
class AssignedSpot:
    """A spot attributed to a beam: pixel (u, v), its standard deviation, the camera that saw it."""

    beam: str
    color: str
    u: float
    v: float
    sigma_px: float
    camera: str = "cam1"

    def to_dict(self) -> dict[str, Any]:
        return {"beam": self.beam, "u": self.u, "v": self.v, "color": self.color, "sigma_px": self.sigma_px,
                "camera": self.camera}


@dataclass(frozen=True)
class SubjectView:
    """The wall in the camera's frame.

    Attributes
    ----------
    plane : Plane
        ``n . X = d`` in the camera frame (mm).
    params : ndarray, shape (3,)
        (theta_x rad, theta_y rad, distance_mm of the plane from the camera centre).
    covariance : ndarray, shape (3, 3)
        Of ``params``, from the spot noise (ml: inverse Fisher information; paper: linear
        propagation of the same noise through the closed form).
    spots : tuple of AssignedSpot
    method : str
    chi2 : float
        Sum of squared normalised reprojection residuals.
    dof : int
        Residuals minus parameters.
    residuals_px : ndarray, shape (M, 2)
    """

    plane: Plane
    params: NDArray[np.float64]
    covariance: NDArray[np.float64]
    spots: tuple[AssignedSpot, ...]
    method: str
    chi2: float
    dof: int
    residuals_px: NDArray[np.float64] = field(repr=False)

    @property
    def theta_x(self) -> float:
        return float(self.params[0])

    @property
    def theta_y(self) -> float:
        return float(self.params[1])

    @property
    def distance_mm(self) -> float:
        """Distance along the optical axis to where it meets the wall."""
        return axis_distance_mm(self.plane)

    def distance_std_mm(self) -> float:
        """Standard deviation of :attr:`distance_mm` (first-order propagation)."""
        p = self.params
        h = np.array([1e-7, 1e-7, 1e-4])
        g = np.empty(3)
        for k in range(3):
            q = p.copy()
            q[k] += h[k]
            g[k] = (axis_distance_mm(plane_from_params(q)) - self.distance_mm) / h[k]
        return float(np.sqrt(g @ self.covariance @ g))

    def to_dict(self) -> dict[str, Any]:
        std = np.sqrt(np.diag(self.covariance))
        return {
            "plane": self.plane.to_dict(),
            "distance_mm": self.distance_mm,
            "theta_x_deg": float(np.degrees(self.theta_x)),
            "theta_y_deg": float(np.degrees(self.theta_y)),
            "std": {"distance_mm": self.distance_std_mm(), "theta_x_deg": float(np.degrees(std[0])),
                    "theta_y_deg": float(np.degrees(std[1]))},
            "spots": [s.to_dict() for s in self.spots],
            "method": self.method,
            "chi2": self.chi2,
            "dof": self.dof,
        }


def _check_pixels(rig: BeamRig, pixels: NDArray, sigma_px: NDArray | float) -> tuple[NDArray, NDArray]:
    uv = np.asarray(pixels, float)
    if uv.shape != (len(rig), 2):
        raise InputError(f"expected spot pixels of shape ({len(rig)}, 2) for the rig's beams, got {uv.shape}")
    if not np.all(np.isfinite(uv)):
        raise InputError("spot pixels hold NaN or infinite values")
    sig = np.broadcast_to(np.asarray(sigma_px, float), (len(rig),)).copy()
    if np.any(sig <= 0):
        raise InputError("spot sigma_px must be > 0")
    return uv, sig


def solve_subject_paper(camera: CameraModel, rig: BeamRig, pixels: NDArray) -> NDArray[np.float64]:
    """The published closed form; returns (theta_x, theta_y, distance_mm).

    Each beam is taken as parallel to the optical axis through its origin (x_i, y_i); the pixel's
    pinhole ray ``(x_n, y_n, 1)`` (no distortion correction) meets it at depth
    ``z = (x_i x_n + y_i y_n) / (x_n^2 + y_n^2)``.
    """
    uv = np.asarray(pixels, float)
    if uv.shape[0] < 3:
        raise EstimationError(f"the subject view needs at least 3 spots, got {uv.shape[0]}")
    xn = (uv[:, 0] - camera.cx) / camera.fx
    yn = (uv[:, 1] - camera.cy) / camera.fy
    o = rig.origins
    r2 = xn * xn + yn * yn
    if np.any(r2 < 1e-12):
        raise EstimationError("a spot lies on the principal point: the closed form has no depth for it")
    z = (o[:, 0] * xn + o[:, 1] * yn) / r2
    if np.any(z <= 0):
        raise EstimationError("a spot is on the wrong side of the principal point for its beam (wrong assignment?)")
    pts = np.column_stack([o[:, 0], o[:, 1], z])
    plane = fit_plane(pts).plane if pts.shape[0] > 3 else Plane.from_points(pts)
    return params_from_plane(plane)


def _initial_params(camera: CameraModel, rig: BeamRig, uv: NDArray) -> NDArray[np.float64]:
    pts, _ = ray_beam_points(camera, rig.origins, rig.directions, uv)
    if np.any(pts[:, 2] <= 0):
        raise EstimationError("a spot's ray meets its beam behind the camera (wrong assignment?)")
    plane = fit_plane(pts).plane if pts.shape[0] > 3 else Plane.from_points(pts)
    return params_from_plane(plane)


def solve_subject_ml(
    camera: CameraModel, rig: BeamRig, pixels: NDArray, sigma_px: NDArray | float = 0.05,
    p0: NDArray | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64], float]:
    """Maximum-likelihood plane from the rig's spot pixels (M, 2), ordered as ``rig.beams``.

    Returns
    -------
    params : ndarray, shape (3,)
        (theta_x rad, theta_y rad, distance_mm).
    covariance : ndarray, shape (3, 3)
    residuals_px : ndarray, shape (M, 2)
        Observed minus predicted.
    chi2 : float
    """
    uv, sig = _check_pixels(rig, pixels, sigma_px)
    if len(rig) < 3:
        raise EstimationError(f"the subject view needs at least 3 spots, got {len(rig)}")
    o, b = rig.origins, rig.directions
    x0 = _initial_params(camera, rig, uv) if p0 is None else np.asarray(p0, float)
    w = 1.0 / sig
    # The model gives pixels and Jacobian together; the solver asks for the Jacobian at the
    # point it has just evaluated (an accepted step), so the last one is kept.
    last: dict[str, NDArray] = {}

    def fun(p: NDArray) -> NDArray:
        try:
            pred, J = predict_pixels_jacobian(camera, o, b, p)
        except EstimationError:
            return np.full(2 * len(rig), np.inf)
        last["p"], last["J"] = p.copy(), J
        return ((pred - uv) * w[:, None]).ravel()

    def jac(p: NDArray) -> NDArray:
        J = last["J"] if "p" in last and np.array_equal(p, last["p"]) else predict_pixels_jacobian(camera, o, b, p)[1]
        return (J * w[:, None, None]).reshape(-1, 3)

    res = levenberg_marquardt(fun, x0, jac=jac)
    if not np.isfinite(res.cost):
        raise EstimationError("the subject-view fit failed: a beam misses the wall at every trial plane")
    try:
        cov = np.linalg.inv(res.jacobian.T @ res.jacobian)
    except np.linalg.LinAlgError:
        raise EstimationError("degenerate rig: the spots do not fix the plane (collinear beams?)") from None
    if not np.all(np.isfinite(cov)) or np.linalg.cond(res.jacobian) > 1e12:
        raise EstimationError("degenerate rig: the spots do not fix the plane (collinear beams?)")
    resid = -(res.residuals.reshape(-1, 2) / w[:, None])
    return res.x, cov, resid, res.cost


def _paper_covariance(camera: CameraModel, rig: BeamRig, uv: NDArray, sig: NDArray) -> NDArray:
    p = solve_subject_paper(camera, rig, uv)
    J = np.empty((3, uv.size))
    h = 1e-4
    for k in range(uv.size):
        q = uv.copy().ravel()
        q[k] += h
        J[:, k] = (solve_subject_paper(camera, rig, q.reshape(-1, 2)) - p) / h
    S = np.diag(np.repeat(sig**2, 2))
    return J @ S @ J.T


def _calibration_sigma_px(camera: CameraModel, rig: BeamRig, params: NDArray) -> NDArray[np.float64]:
    """Per-spot image spread (px) from the beams' calibration uncertainty at the plane ``params``."""
    if not any(b.direction_std_rad or b.origin_std_mm for b in rig.beams):
        return np.zeros(len(rig))
    plane = plane_from_params(params)
    nb = rig.directions @ plane.normal
    t = (plane.distance_mm - rig.origins @ plane.normal) / np.where(np.abs(nb) < 1e-12, np.nan, nb)
    X = rig.origins + t[:, None] * rig.directions
    px_per_mm = camera.fx / np.maximum(X[:, 2], 1e-9)
    return rig.lateral_std_mm(t) * px_per_mm


def assign_spots_to_own_beams(
    camera: CameraModel, rig: BeamRig, spots: Sequence[Spot], *, gate_px: float = 4.0, min_beams: int = 3,
) -> list[dict[str, int]]:
    """Candidate assignments of detected spots to a camera's own beams.

    A spot can belong to a beam only if it has the beam's colour and lies on the beam's image
    (within ``max(gate_px, 5 sigma)`` of it). Every combination of such candidates that gives a
    spot to at least ``min_beams`` beams, no spot twice, is returned (largest first).
    """
    options: list[list[int | None]] = []
    if spots:
        uv = np.array([[s.u, s.v] for s in spots])
        sig = np.array([s.sigma_px for s in spots])
        rays = camera.unproject(uv)
    for beam in rig.beams:
        cand: list[int | None] = []
        ks = [k for k, s in enumerate(spots) if s.color == beam.color]
        if ks:
            # Distance of each spot from the beam's image: project the beam point closest to
            # the spot's ray.
            o, b = beam.origin_mm, beam.direction
            r = rays[ks]
            rb = r @ b
            den = 1.0 - rb * rb
            with np.errstate(divide="ignore", invalid="ignore"):
                tb = (rb * (r @ o) - (o @ b)) / den  # beam parameter of the closest point
            pts = o + tb[:, None] * b
            front = (den > 1e-12) & (pts[:, 2] > 0)
            off = np.full(len(ks), np.inf)
            if front.any():
                off[front] = np.linalg.norm(camera.project(pts[front]) - uv[ks][front], axis=1)
            for j, k in enumerate(ks):
                if off[j] <= max(gate_px, 5.0 * sig[k]):
                    cand.append(k)
        options.append(cand + [None])
    out = []
    for combo in itertools.product(*options):
        used = [k for k in combo if k is not None]
        if len(used) < min_beams or len(set(used)) != len(used):
            continue
        out.append({rig.beams[i].name: k for i, k in enumerate(combo) if k is not None})
    out.sort(key=lambda a: -len(a))
    return out


def _tie(chi2_best: float, chi2_other: float) -> bool:
    """Two solutions fit about equally well (the same rule for every correspondence choice)."""
    return bool(np.isfinite(chi2_other) and chi2_other <= max(3.0 * chi2_best, chi2_best + 16.0))


def subject_alternatives(
    camera: CameraModel,
    rig: BeamRig,
    spots: Sequence[Spot],
    *,
    gate_px: float = 4.0,
    sigma_floor_px: float = 0.02,
    camera_name: str = "cam1",
) -> list[SubjectView]:
    """Every spot-to-beam correspondence that fits about as well as the best (best first),
    each as an ``ml`` subject view; one element unless the correspondence is ambiguous.

    An ambiguity here (another rig's spot on one of the beams' images) can still be decided
    by a larger model that explains the other spots too (the objective view does).

    Raises
    ------
    EstimationError
        Fewer than 3 spots on the beams, or no assignment gives a valid plane.
    """
    cands = assign_spots_to_own_beams(camera, rig, spots, gate_px=gate_px)
    if not cands:
        n_col = {c: sum(1 for s in spots if s.color == c) for c in set(rig.colors)}
        raise EstimationError(f"too few spots on the camera's own beams: need 3, found spots {n_col} but fewer "
                              "than 3 lie on the beams' images")
    best_n = len(cands[0])
    scored = []
    for a in cands:
        if len(a) < best_n:
            break
        sub = rig.subset(list(a))
        uv = np.array([[spots[k].u, spots[k].v] for k in a.values()])
        sig = np.sqrt(np.array([spots[k].sigma_px for k in a.values()]) ** 2 + sigma_floor_px**2)
        try:
            p0 = _initial_params(camera, sub, uv)
            # The beams' calibration uncertainty spreads the predicted spots: add it to the
            # noise at the ranges of the closed-form plane (the spread changes by far less than
            # itself between that plane and the fitted one).
            sig = np.sqrt(sig**2 + _calibration_sigma_px(camera, sub, p0) ** 2)
            p, cov, resid, chi2 = solve_subject_ml(camera, sub, uv, sig, p0)
        except EstimationError as exc:
            scored.append((np.inf, a, None, str(exc)))
            continue
        scored.append((chi2, a, (sub, uv, sig, p, cov, resid), ""))
    scored.sort(key=lambda s: s[0])
    if not np.isfinite(scored[0][0]):
        raise EstimationError(f"no assignment of spots to beams gives a valid plane: {scored[0][3]}")
    out = []
    for chi2, a, sol, _ in scored:
        if out and not _tie(scored[0][0], chi2):
            break
        sub, uv, sig, p, cov, resid = sol
        assigned = tuple(AssignedSpot(name, spots[k].color, spots[k].u, spots[k].v, float(sig[i]), camera_name)
                         for i, (name, k) in enumerate(a.items()))
        out.append(SubjectView(plane_from_params(p, camera_name), p, cov, assigned, "ml", float(chi2),
                               2 * len(sub) - 3, resid))
    return out


def ambiguity_error(alts: Sequence[SubjectView], spots: Sequence[Spot]) -> EstimationError:
    """The error for two readings of :func:`subject_alternatives` that fit about equally well,
    naming each reading's spot index per beam."""
    names = [{a.beam: next(k for k, s in enumerate(spots) if (s.u, s.v) == (a.u, a.v)) for a in v.spots}
             for v in alts[:2]]
    return EstimationError(f"ambiguous spot-to-beam correspondence: {names[0]} (chi2 {alts[0].chi2:.1f}) and "
                           f"{names[1]} (chi2 {alts[1].chi2:.1f}) fit about equally well")


def estimate_subject(
    camera: CameraModel,
    rig: BeamRig,
    spots: Sequence[Spot],
    *,
    method: str = "ml",
    gate_px: float = 4.0,
    sigma_floor_px: float = 0.02,
    camera_name: str = "cam1",
) -> SubjectView:
    """The wall plane from detected spots: correspondence, then the chosen estimator.

    Parameters
    ----------
    camera : CameraModel
    rig : BeamRig
        The camera's own beams.
    spots : sequence of Spot
        Detected spots (extra spots of other rigs are allowed: they fail the beam gate).
    method : {"ml", "paper"}
    gate_px : float
        A spot farther than this (or 5 of its sigmas) from a beam's image cannot be that beam's.
    sigma_floor_px : float
        Added in quadrature to each spot's sigma (model error: beam calibration, spot shape).

    Raises
    ------
    EstimationError
        Fewer than 3 spots on the beams, an ambiguous correspondence, or degenerate geometry.
    """
    if method not in METHODS:
        raise InputError(f"unknown method {method!r}; choose from {METHODS}")
    alts = subject_alternatives(camera, rig, spots, gate_px=gate_px, sigma_floor_px=sigma_floor_px,
                                camera_name=camera_name)
    best = alts[0]
    if len(alts) > 1:
        raise ambiguity_error(alts, spots)
    if method == "paper":
        sub = rig.subset([a.beam for a in best.spots])
        uv = np.array([[a.u, a.v] for a in best.spots])
        sig = np.array([a.sigma_px for a in best.spots])
        p = solve_subject_paper(camera, sub, uv)
        cov = _paper_covariance(camera, sub, uv, sig)
        pred, _ = predict_pixels_jacobian(camera, sub.origins, sub.directions, p)
        resid = uv - pred
        chi2 = float(np.sum((resid / sig[:, None]) ** 2))
        return SubjectView(plane_from_params(p, camera_name), p, cov, best.spots, method, chi2, best.dof, resid)
    return best
