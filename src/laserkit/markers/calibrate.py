"""Beam calibration: each beam's origin and direction in its camera's frame, from images of a
flat surface at several poses whose pose is known (a chessboard on it).

Every spot's pixel ray meets the surface's plane in a 3D point on the beam; a line fitted to a
beam's points over all poses (total least squares) is the beam. Installation error — beams not
exactly parallel to the axis — was the published system's largest error; this removes it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from laserkit.camera import CameraModel
from laserkit.errors import CalibrationError, InputError
from laserkit.geometry import Plane
from laserkit.laser.spots import Spot
from laserkit.markers.rig import Beam, BeamRig

__all__ = ["BeamFit", "BeamCalibration", "fit_beam_line", "calibrate_beams"]


@dataclass(frozen=True)
class BeamFit:
    """One beam's fitted line and its quality.

    Attributes
    ----------
    beam : Beam
        Origin where the line crosses the nominal origin's z plane, unit direction (+z).
    rms_mm : float
        RMS distance of the points from the line.
    points : int
    direction_std_rad : float
    origin_std_mm : float
    residuals_mm : ndarray, shape (points,)
    """

    beam: Beam
    rms_mm: float
    points: int
    direction_std_rad: float
    origin_std_mm: float
    residuals_mm: NDArray[np.float64] = field(repr=False)

    def to_dict(self) -> dict[str, Any]:
        return {"beam": self.beam.name, "rms_mm": self.rms_mm, "points": self.points,
                "direction_std_deg": float(np.degrees(self.direction_std_rad)), "origin_std_mm": self.origin_std_mm}


@dataclass(frozen=True)
class BeamCalibration:
    """The calibrated rig and per-beam statistics; ``skipped`` lists (image, beam, reason)."""

    rig: BeamRig
    fits: tuple[BeamFit, ...]
    images_used: int
    skipped: tuple[tuple[str, str, str], ...]

    def to_dict(self) -> dict[str, Any]:
        return {"beams": [f.to_dict() for f in self.fits], "images_used": self.images_used,
                "skipped": [{"image": i, "beam": b, "reason": r} for i, b, r in self.skipped]}


def fit_beam_line(points: NDArray, origin_z_mm: float = 0.0) -> tuple[NDArray, NDArray, NDArray, float, float]:
    """Total-least-squares line through 3D points (N, 3) (camera frame).

    Returns
    -------
    origin : ndarray, shape (3,)
        Where the line crosses z = ``origin_z_mm``.
    direction : ndarray, shape (3,)
        Unit, pointing to +z.
    residuals : ndarray, shape (N,)
        Distances of the points from the line, mm.
    direction_std_rad, origin_std_mm : float
        From the residual scatter (first order).
    """
    P = np.asarray(points, float)
    if P.ndim != 2 or P.shape[1] != 3:
        raise InputError(f"points: expected shape (N, 3), got {P.shape}")
    if P.shape[0] < 2:
        raise CalibrationError(f"a beam needs spots at 2 or more distances, got {P.shape[0]}")
    c = P.mean(axis=0)
    _, s, vt = np.linalg.svd(P - c, full_matrices=False)
    v = vt[0] if vt[0, 2] > 0 else -vt[0]
    t = (P - c) @ v
    spread = float(np.sum((t - t.mean()) ** 2))
    if spread < 1e-6 or abs(v[2]) < 1e-9:
        raise CalibrationError("the surface poses do not span a range of distances along the beam")
    perp = (P - c) - np.outer(t, v)
    res = np.linalg.norm(perp, axis=1)
    dof = max(P.shape[0] - 2, 1)
    sigma = float(np.sqrt(np.sum(res**2) / (2 * dof)))  # per axis across the line
    t0 = (origin_z_mm - c[2]) / v[2]
    origin = c + t0 * v
    dir_std = sigma / np.sqrt(spread)
    org_std = sigma * np.sqrt(1.0 / P.shape[0] + (t0 - t.mean()) ** 2 / spread)
    return origin, v, res, float(dir_std), float(org_std)


def _ray_plane(camera: CameraModel, uv: NDArray, plane: Plane) -> NDArray | None:
    r = camera.unproject(uv)[0]
    nd = float(r @ plane.normal)
    if nd <= 1e-9:
        return None
    return r * (plane.distance_mm / nd)


def calibrate_beams(
    camera: CameraModel,
    nominal: BeamRig,
    views: Sequence[tuple[str, Plane, Sequence[Spot]]],
    *,
    gate_px: float = 60.0,
    min_points: int = 3,
) -> BeamCalibration:
    """Calibrate every beam of ``nominal`` from views of a flat surface.

    Parameters
    ----------
    camera : CameraModel
    nominal : BeamRig
        The design geometry; it only picks which spot belongs to which beam (the nearest spot
        of the beam's colour to where the nominal beam would hit, within ``gate_px``).
    views : sequence of (name, plane, spots)
        The surface's plane in the camera frame (from its chessboard) and the spots detected.
    min_points : int
        Fewest views in which a beam must be seen.

    Raises
    ------
    CalibrationError
        A beam seen in fewer than ``min_points`` views, or views that do not span distances.
    """
    pts: dict[str, list[NDArray]] = {b.name: [] for b in nominal.beams}
    skipped: list[tuple[str, str, str]] = []
    used = 0
    for name, plane, spots in views:
        got = False
        for b in nominal.beams:
            nd = float(b.direction @ plane.normal)
            t = (plane.distance_mm - float(b.origin_mm @ plane.normal)) / nd if abs(nd) > 1e-9 else -1.0
            if t <= 0:
                skipped.append((name, b.name, "the nominal beam does not meet the surface"))
                continue
            X = b.origin_mm + t * b.direction
            if X[2] <= 0:
                skipped.append((name, b.name, "the nominal spot is behind the camera"))
                continue
            pred = camera.project(X)[0]
            cands = [s for s in spots if s.color == b.color and np.hypot(s.u - pred[0], s.v - pred[1]) < gate_px]
            if not cands:
                skipped.append((name, b.name, f"no {b.color} spot within {gate_px:g} px of the nominal beam"))
                continue
            if len(cands) > 1:
                skipped.append((name, b.name, f"{len(cands)} {b.color} spots near the nominal beam: ambiguous"))
                continue
            P = _ray_plane(camera, np.array([[cands[0].u, cands[0].v]]), plane)
            if P is None:
                skipped.append((name, b.name, "the spot's ray does not meet the surface"))
                continue
            pts[b.name].append(P)
            got = True
        used += int(got)
    fits = []
    for b in nominal.beams:
        if len(pts[b.name]) < min_points:
            raise CalibrationError(f"beam {b.name} was found in {len(pts[b.name])} view(s), need {min_points}")
        o, v, res, ds, os_ = fit_beam_line(np.array(pts[b.name]), float(b.origin_mm[2]))
        fits.append(BeamFit(Beam(b.name, b.color, o, v, ds, os_), float(np.sqrt(np.mean(res**2))), len(res), ds, os_,
                            res))
    return BeamCalibration(BeamRig(tuple(f.beam for f in fits), nominal.frame), tuple(fits), used, tuple(skipped))
