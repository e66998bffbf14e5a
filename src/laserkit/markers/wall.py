"""Wall planes in a camera frame, parametrised by the published wall angles.

From the unit normal ``n`` of the wall (pointing from the camera to the wall, ``n_z > 0``):
``theta_y = asin(n_x)``, ``theta_x = asin(-n_y / cos(theta_y))``; conversely
``n = (sin theta_y, -sin theta_x cos theta_y, cos theta_x cos theta_y)``.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from laserkit.errors import EstimationError
from laserkit.geometry import Plane

__all__ = ["wall_angles", "normal_from_angles", "plane_from_params", "params_from_plane", "normal_jacobian",
           "beam_hits_plane", "axis_distance_mm"]


def wall_angles(normal: NDArray[np.float64]) -> tuple[float, float]:
    """(theta_x, theta_y) in radians of a wall's unit normal (camera frame)."""
    n = np.asarray(normal, float)
    if n[2] < 0:
        n = -n
    ty = float(np.arcsin(np.clip(n[0], -1.0, 1.0)))
    cy = np.cos(ty)
    tx = float(np.arcsin(np.clip(-n[1] / cy, -1.0, 1.0))) if cy > 1e-12 else 0.0
    return tx, ty


def normal_from_angles(theta_x: float, theta_y: float) -> NDArray[np.float64]:
    """Unit normal of the wall with the given angles (radians)."""
    return np.array([np.sin(theta_y), -np.sin(theta_x) * np.cos(theta_y), np.cos(theta_x) * np.cos(theta_y)])


def normal_jacobian(theta_x: float, theta_y: float) -> NDArray[np.float64]:
    """d n / d (theta_x, theta_y), shape (3, 2)."""
    sx, cx, sy, cy = np.sin(theta_x), np.cos(theta_x), np.sin(theta_y), np.cos(theta_y)
    return np.array([[0.0, cy], [-cx * cy, sx * sy], [-sx * cy, -cx * sy]])


def plane_from_params(p: NDArray[np.float64], frame: str = "") -> Plane:
    """Plane from (theta_x, theta_y, distance_mm)."""
    return Plane(normal_from_angles(p[0], p[1]), float(p[2]), frame)


def params_from_plane(plane: Plane) -> NDArray[np.float64]:
    """(theta_x, theta_y, distance_mm) of a plane whose normal has n_z > 0."""
    if plane.normal[2] <= 0:
        raise EstimationError("the wall is not in front of the camera (its normal has n_z <= 0)")
    tx, ty = wall_angles(plane.normal)
    return np.array([tx, ty, plane.distance_mm])


def axis_distance_mm(plane: Plane) -> float:
    """Distance along the optical axis (z) from the camera centre to the wall."""
    if plane.normal[2] <= 1e-9:
        raise EstimationError("the optical axis does not meet the wall (parallel or behind)")
    return float(plane.distance_mm / plane.normal[2])


def beam_hits_plane(
    origins: NDArray[np.float64], directions: NDArray[np.float64], normal: NDArray[np.float64], distance_mm: float,
    *, names: list[str] | None = None,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Where beams meet a plane.

    Parameters
    ----------
    origins, directions : ndarray, shape (M, 3)
        Beams in the plane's frame.
    normal : ndarray, shape (3,)
    distance_mm : float

    Returns
    -------
    points : ndarray, shape (M, 3)
    t : ndarray, shape (M,)
        Beam parameters (mm along each unit direction).

    Raises
    ------
    EstimationError
        A beam is parallel to the plane or meets it behind its origin (says which).
    """
    nd = directions @ normal
    t = (distance_mm - origins @ normal) / np.where(np.abs(nd) < 1e-12, np.nan, nd)
    bad = ~np.isfinite(t) | (t <= 0)
    if bad.any():
        k = int(np.flatnonzero(bad)[0])
        name = names[k] if names else str(k)
        why = "is parallel to the wall" if abs(nd[k]) < 1e-12 else "meets the wall behind its origin"
        raise EstimationError(f"beam {name} {why}")
    return origins + t[:, None] * directions, t
