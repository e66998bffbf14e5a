"""Planes ``n . X = d`` and ray-plane intersection.

Sign convention (DESIGN.md): ``n`` is a unit vector and ``d >= 0`` in the frame the plane is
given in, i.e. ``n`` points from the frame's origin (the camera centre) toward the plane. A
plane through the origin keeps the normal it was given.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from laserkit.errors import EstimationError, InputError
from laserkit.geometry._validate import as_points, as_vector
from laserkit.geometry.pose import Pose

__all__ = ["Plane", "intersect_rays_plane"]


@dataclass(frozen=True)
class Plane:
    """The plane ``normal . X = distance_mm``.

    Parameters
    ----------
    normal : ndarray, shape (3,)
        Normalised on construction; flipped together with ``distance_mm`` so that
        ``distance_mm >= 0``.
    distance_mm : float
        Distance of the plane from the frame origin, mm.
    frame : str
        Name of the frame the plane is expressed in (informational, checked by
        :meth:`transformed`).
    """

    normal: NDArray[np.float64]
    distance_mm: float
    frame: str = ""

    def __post_init__(self) -> None:
        n = as_vector(self.normal, 3, "plane normal")
        norm = float(np.linalg.norm(n))
        if norm < 1e-12:
            raise InputError("plane normal: zero vector")
        d = float(self.distance_mm)
        if not np.isfinite(d):
            raise InputError(f"plane distance_mm: not finite ({d})")
        n = n / norm
        d = d / norm
        if d < 0:
            n, d = -n, -d
        n.setflags(write=False)
        object.__setattr__(self, "normal", n)
        object.__setattr__(self, "distance_mm", d)

    @classmethod
    def from_point_normal(cls, point: ArrayLike, normal: ArrayLike, frame: str = "") -> Plane:
        """The plane through ``point`` (mm) with normal ``normal``."""
        p = as_vector(point, 3, "point")
        n = as_vector(normal, 3, "normal")
        n = n / np.linalg.norm(n)
        return cls(n, float(n @ p), frame)

    @classmethod
    def from_points(cls, points: ArrayLike, frame: str = "") -> Plane:
        """The plane through three points, shape (3, 3) mm.

        Raises
        ------
        EstimationError
            If the points are collinear.
        """
        p = as_points(points, "points")
        if p.shape[0] != 3:
            raise InputError(f"Plane.from_points: expected shape (3, 3), got {p.shape}")
        n = np.cross(p[1] - p[0], p[2] - p[0])
        scale = max(np.linalg.norm(p[1] - p[0]) * np.linalg.norm(p[2] - p[0]), 1e-300)
        if np.linalg.norm(n) < 1e-12 * scale:
            raise EstimationError("Plane.from_points: the three points are collinear")
        return cls.from_point_normal(p[0], n, frame)

    def signed_distance(self, points: ArrayLike) -> NDArray[np.float64]:
        """Signed distances (mm) of points (N, 3) from the plane, positive beyond it (along n)."""
        p = as_points(points, "points")
        return p @ self.normal - self.distance_mm

    def project(self, points: ArrayLike) -> NDArray[np.float64]:
        """Orthogonal projection of points (N, 3) onto the plane, shape (N, 3)."""
        p = as_points(points, "points")
        return p - np.outer(self.signed_distance(p), self.normal)

    @property
    def point(self) -> NDArray[np.float64]:
        """The plane's point closest to the origin, shape (3,)."""
        return self.normal * self.distance_mm

    def transformed(self, pose: Pose) -> Plane:
        """The same plane expressed in ``pose.dst``, given the plane in ``pose.src``."""
        if self.frame and self.frame != pose.src:
            raise InputError(f"plane is in frame '{self.frame}', pose maps from '{pose.src}'")
        n = pose.R @ self.normal
        p = pose.apply(self.point)[0]
        return Plane(n, float(n @ p), pose.dst)

    def basis(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Two unit vectors spanning the plane, (e1, e2), with ``e1 x e2 = n``."""
        n = self.normal
        helper = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
        e1 = np.cross(helper, n)
        e1 /= np.linalg.norm(e1)
        e2 = np.cross(n, e1)
        return e1, e2

    def angle_to(self, other: Plane) -> float:
        """Angle (radians) between the two normals (unsigned, in [0, pi/2])."""
        c = abs(float(self.normal @ other.normal))
        return float(np.arccos(min(c, 1.0)))

    def to_dict(self) -> dict[str, object]:
        """``{"normal": [..], "distance_mm": d}`` for JSON and YAML."""
        return {"normal": [float(v) for v in self.normal], "distance_mm": float(self.distance_mm)}


def intersect_rays_plane(
    origins: ArrayLike,
    directions: ArrayLike,
    plane: Plane,
    *,
    min_cos: float = 1e-9,
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """Batch intersection of rays with a plane.

    Parameters
    ----------
    origins : array_like, shape (N, 3) or (3,)
        Ray origins, mm (a single origin is shared by all rays).
    directions : array_like, shape (N, 3)
        Ray directions (need not be unit).
    plane : Plane
        In the same frame as the rays.
    min_cos : float
        Rays with ``|cos|`` between direction and normal below this are parallel.

    Returns
    -------
    points : ndarray, shape (N, 3)
        Intersection points, mm; NaN where ``valid`` is False.
    t : ndarray, shape (N,)
        Ray parameters in units of the direction's length; NaN where not valid.
    valid : ndarray of bool, shape (N,)
        The ray meets the plane in front of its origin (t > 0) and is not parallel to it.
    """
    o = as_points(origins, "origins")
    d = as_points(directions, "directions")
    o, d = np.broadcast_arrays(o, d)
    denom = d @ plane.normal
    dnorm = np.linalg.norm(d, axis=1)
    ok = np.abs(denom) > min_cos * np.maximum(dnorm, 1e-300)
    with np.errstate(divide="ignore", invalid="ignore"):
        t = np.where(ok, (plane.distance_mm - o @ plane.normal) / np.where(ok, denom, 1.0), np.nan)
    valid = ok & (t > 0)
    t = np.where(valid, t, np.nan)
    return o + t[:, None] * d, t, valid
