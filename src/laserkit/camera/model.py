"""Pinhole camera with OpenCV's Brown-Conrady (plumb_bob) distortion.

Pixel convention (DESIGN.md): ``(u, v)`` = (column, row), the centre of the top-left pixel is
(0, 0). Camera frame: OpenCV optical frame (x right, y down, z forward), mm.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from laserkit.errors import InputError
from laserkit.geometry import as_points, as_vector

__all__ = ["CameraModel", "project_jacobian_params"]

_NEWTON_ITERS = 20
_NEWTON_TOL = 1e-14


def project_jacobian_params(prm: ArrayLike, P: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Pixels (M, 2) and d(u, v)/d(X, Y, Z) (M, 2, 3) of camera-frame points (M, 3), z > 0
    (unchecked), for camera parameters ``prm`` = (fx, fy, cx, cy, k1, k2, p1, p2, k3), shared
    (9,) or per point (M, 9).

    The model of :meth:`CameraModel.project_jacobian`, written out per column so that the
    distortion and its derivative share their terms: solvers pass a few points at a time,
    where the cost is the number of numpy calls, not the arithmetic (an einsum of the
    (M, 2, 2) and (M, 2, 3) factors costs more than all of it). Per-point parameters let a
    stereo pair be evaluated in one pass.
    """
    fx, fy, cx, cy, k1, k2, p1, p2, k3 = np.asarray(prm, dtype=np.float64).T
    iz = 1.0 / P[:, 2]
    x, y = P[:, 0] * iz, P[:, 1] * iz
    xx, yy, xy = x * x, y * y, x * y
    r2 = xx + yy
    rad = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
    drad = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d rad / d r2
    uv = np.empty((P.shape[0], 2))
    uv[:, 0] = fx * (x * rad + 2.0 * p1 * xy + p2 * (r2 + 2.0 * xx)) + cx
    uv[:, 1] = fy * (y * rad + p1 * (r2 + 2.0 * yy) + 2.0 * p2 * xy) + cy
    a = rad + 2.0 * xx * drad + 2.0 * p1 * y + 6.0 * p2 * x  # d xd / dx
    b = 2.0 * xy * drad + 2.0 * p1 * x + 2.0 * p2 * y         # d xd / dy = d yd / dx
    c = rad + 2.0 * yy * drad + 6.0 * p1 * y + 2.0 * p2 * x   # d yd / dy
    fxi, fyi = fx * iz, fy * iz
    J = np.empty((P.shape[0], 2, 3))
    J[:, 0, 0] = fxi * a
    J[:, 0, 1] = fxi * b
    J[:, 0, 2] = -fxi * (a * x + b * y)
    J[:, 1, 0] = fyi * b
    J[:, 1, 1] = fyi * c
    J[:, 1, 2] = -fyi * (b * x + c * y)
    return uv, J


@dataclass(frozen=True, eq=True)
class CameraModel:
    """Intrinsics of a camera.

    Parameters
    ----------
    width, height : int
        Image size, px.
    fx, fy : float
        Focal lengths, px (> 0).
    cx, cy : float
        Principal point, px.
    dist : ndarray, shape (5,)
        ``[k1, k2, p1, p2, k3]`` (OpenCV order).
    name : str
        Camera name (ROS ``camera_name``).
    """

    width: int
    height: int
    fx: float
    fy: float
    cx: float
    cy: float
    dist: NDArray[np.float64] = field(default_factory=lambda: np.zeros(5))
    name: str = "camera"

    def __post_init__(self) -> None:
        for key in ("width", "height"):
            v = getattr(self, key)
            if not isinstance(v, (int, np.integer)) or isinstance(v, bool) or v <= 0:
                raise InputError(f"camera {key}: expected a positive integer, got {v!r}")
            object.__setattr__(self, key, int(v))
        for key in ("fx", "fy", "cx", "cy"):
            v = getattr(self, key)
            try:
                fv = float(v)
            except (TypeError, ValueError):
                raise InputError(f"camera {key}: expected a number, got {v!r}") from None
            if not np.isfinite(fv):
                raise InputError(f"camera {key}: not finite ({fv})")
            object.__setattr__(self, key, fv)
        if self.fx <= 0 or self.fy <= 0:
            raise InputError(f"camera focal length must be > 0, got fx={self.fx}, fy={self.fy}")
        d = np.asarray(self.dist, dtype=np.float64).ravel()
        if d.shape[0] in (4, 5, 8, 12, 14) and d.shape[0] != 5:
            if np.any(d[5:] != 0):
                raise InputError(f"camera dist: only plumb_bob (5 coefficients) is supported, got {d.shape[0]}")
            d = np.concatenate([d, np.zeros(1)])[:5] if d.shape[0] == 4 else d[:5]
        d = as_vector(d, 5, "camera dist [k1, k2, p1, p2, k3]")
        d = d.copy()
        d.setflags(write=False)
        object.__setattr__(self, "dist", d)

    def __hash__(self) -> int:
        return hash((self.width, self.height, self.fx, self.fy, self.cx, self.cy, self.dist.tobytes()))

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, CameraModel):
            return NotImplemented
        return (
            (self.width, self.height, self.fx, self.fy, self.cx, self.cy, self.name)
            == (other.width, other.height, other.fx, other.fy, other.cx, other.cy, other.name)
            and np.array_equal(self.dist, other.dist)
        )

    # ------------------------------------------------------------------ basic properties
    @property
    def K(self) -> NDArray[np.float64]:
        """3x3 camera matrix."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def size(self) -> tuple[int, int]:
        """(width, height), px."""
        return self.width, self.height

    @property
    def has_distortion(self) -> bool:
        return bool(np.any(self.dist != 0))

    @property
    def fov_deg(self) -> tuple[float, float]:
        """Horizontal and vertical field of view of the pinhole model (distortion ignored), degrees."""
        h = 2 * np.degrees(np.arctan2(self.width / 2, self.fx))
        v = 2 * np.degrees(np.arctan2(self.height / 2, self.fy))
        return float(h), float(v)

    def with_(self, **changes: Any) -> CameraModel:
        """A copy with some parameters changed."""
        kw = {k: getattr(self, k) for k in ("width", "height", "fx", "fy", "cx", "cy", "dist", "name")}
        kw.update(changes)
        return CameraModel(**kw)

    def scaled(self, factor: float) -> CameraModel:
        """The same camera at another resolution (image size times ``factor``)."""
        # Pixel centres at integer coordinates: u' = (u + 0.5) * s - 0.5.
        return self.with_(
            width=int(round(self.width * factor)),
            height=int(round(self.height * factor)),
            fx=self.fx * factor,
            fy=self.fy * factor,
            cx=(self.cx + 0.5) * factor - 0.5,
            cy=(self.cy + 0.5) * factor - 0.5,
        )

    # ------------------------------------------------------------------ distortion
    def distort_normalized(self, xy: NDArray[np.float64]) -> NDArray[np.float64]:
        """Apply the distortion to normalised coordinates ``(X/Z, Y/Z)``, shape (N, 2)."""
        k1, k2, p1, p2, k3 = self.dist
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        return np.stack([xd, yd], axis=1)

    def _distortion_jacobian(self, xy: NDArray[np.float64]) -> NDArray[np.float64]:
        """d(xd, yd)/d(x, y), shape (N, 2, 2)."""
        k1, k2, p1, p2, k3 = self.dist
        x, y = xy[:, 0], xy[:, 1]
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        dradial = k1 + r2 * (2.0 * k2 + 3.0 * k3 * r2)  # d radial / d r2
        J = np.empty((xy.shape[0], 2, 2))
        J[:, 0, 0] = radial + 2.0 * x * x * dradial + 2.0 * p1 * y + 6.0 * p2 * x
        J[:, 0, 1] = 2.0 * x * y * dradial + 2.0 * p1 * x + 2.0 * p2 * y
        J[:, 1, 0] = J[:, 0, 1]
        J[:, 1, 1] = radial + 2.0 * y * y * dradial + 6.0 * p1 * y + 2.0 * p2 * x
        return J

    def undistort_normalized(self, xyd: NDArray[np.float64]) -> NDArray[np.float64]:
        """Invert the distortion: distorted normalised coordinates to ideal ones, shape (N, 2).

        Newton's method on the 2x2 system. OpenCV's ``undistortPoints`` uses a fixed-point
        iteration with 5 steps by default, which stops short of convergence near the corners of
        strongly distorted images; Newton converges quadratically and is vectorised here.
        """
        xy = xyd.copy()
        if not self.has_distortion:
            return xy
        for _ in range(_NEWTON_ITERS):
            res = self.distort_normalized(xy) - xyd
            J = self._distortion_jacobian(xy)
            det = J[:, 0, 0] * J[:, 1, 1] - J[:, 0, 1] * J[:, 1, 0]
            det = np.where(np.abs(det) < 1e-12, 1e-12, det)
            dx = (J[:, 1, 1] * res[:, 0] - J[:, 0, 1] * res[:, 1]) / det
            dy = (-J[:, 1, 0] * res[:, 0] + J[:, 0, 0] * res[:, 1]) / det
            xy[:, 0] -= dx
            xy[:, 1] -= dy
            if np.max(np.abs(dx) + np.abs(dy), initial=0.0) < _NEWTON_TOL:
                break
        return xy

    # ------------------------------------------------------------------ projection
    def project(self, points_cam: ArrayLike, *, allow_behind: bool = False) -> NDArray[np.float64]:
        """Project 3D points to pixels (with distortion).

        Parameters
        ----------
        points_cam : array_like, shape (N, 3) or (3,)
            mm, camera frame.
        allow_behind : bool
            If True, points with z <= 0 give NaN pixels instead of an error.

        Returns
        -------
        ndarray, shape (N, 2)
            ``(u, v)`` px.

        Raises
        ------
        InputError
            A point lies at or behind the camera plane (z <= 0) and ``allow_behind`` is False.
        """
        p = as_points(points_cam, "points_cam")
        z = p[:, 2]
        front = z > 0
        if not allow_behind and not np.all(front):
            raise InputError(f"project: {int(np.count_nonzero(~front))} point(s) at or behind the camera (z <= 0)")
        with np.errstate(divide="ignore", invalid="ignore"):
            xy = p[:, :2] / np.where(front, z, np.nan)[:, None]
        d = self.distort_normalized(xy)
        return np.column_stack([self.fx * d[:, 0] + self.cx, self.fy * d[:, 1] + self.cy])

    def project_raw(self, points_cam: NDArray[np.float64]) -> NDArray[np.float64]:
        """:meth:`project` without validation, for inner loops of solvers.

        ``points_cam`` must be a float (N, 3) array with z > 0; nothing is checked.
        """
        z = points_cam[:, 2]
        x = points_cam[:, 0] / z
        y = points_cam[:, 1] / z
        k1, k2, p1, p2, k3 = self.dist
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        xd = x * radial + 2.0 * p1 * x * y + p2 * (r2 + 2.0 * x * x)
        yd = y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * x * y
        out = np.empty((points_cam.shape[0], 2))
        out[:, 0] = self.fx * xd + self.cx
        out[:, 1] = self.fy * yd + self.cy
        return out

    def project_jacobian(self, points_cam: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Pixels and their derivative with respect to the 3D point.

        Parameters
        ----------
        points_cam : array_like, shape (N, 3)
            mm, camera frame, z > 0.

        Returns
        -------
        uv : ndarray, shape (N, 2)
            px.
        J : ndarray, shape (N, 2, 3)
            ``d(u, v) / d(X, Y, Z)``, px per mm.
        """
        p = as_points(points_cam, "points_cam")
        if np.any(p[:, 2] <= 0):
            raise InputError("project_jacobian: point(s) at or behind the camera (z <= 0)")
        return self.project_jacobian_raw(p)

    def project_jacobian_raw(self, points_cam: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """:meth:`project_jacobian` without validation, for inner loops of solvers.

        ``points_cam`` must be a float (N, 3) array with z > 0; nothing is checked.
        """
        k1, k2, p1, p2, k3 = self.dist
        return project_jacobian_params((self.fx, self.fy, self.cx, self.cy, k1, k2, p1, p2, k3), points_cam)

    def normalized_from_pixels(self, pixels: ArrayLike) -> NDArray[np.float64]:
        """Undistorted normalised coordinates ``(X/Z, Y/Z)`` of pixels, shape (N, 2)."""
        uv = as_points(pixels, "pixels", dim=2)
        xyd = np.column_stack([(uv[:, 0] - self.cx) / self.fx, (uv[:, 1] - self.cy) / self.fy])
        return self.undistort_normalized(xyd)

    def unproject(self, pixels: ArrayLike) -> NDArray[np.float64]:
        """Unit rays through pixels (undistorting).

        Parameters
        ----------
        pixels : array_like, shape (N, 2) or (2,)
            ``(u, v)`` px.

        Returns
        -------
        ndarray, shape (N, 3)
            Unit directions in the camera frame, z > 0.
        """
        xy = self.normalized_from_pixels(pixels)
        rays = np.column_stack([xy, np.ones(xy.shape[0])])
        return rays / np.linalg.norm(rays, axis=1, keepdims=True)

    def in_image(self, pixels: ArrayLike, margin_px: float = 0.0) -> NDArray[np.bool_]:
        """Which pixels (N, 2) fall inside the image (pixel centres 0..W-1, with a margin)."""
        uv = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        lo = -0.5 + margin_px
        return (
            np.isfinite(uv).all(axis=1)
            & (uv[:, 0] >= lo)
            & (uv[:, 0] <= self.width - 0.5 - margin_px)
            & (uv[:, 1] >= lo)
            & (uv[:, 1] <= self.height - 0.5 - margin_px)
        )

    def pixel_grid(self, samples_per_pixel: int = 1) -> NDArray[np.float64]:
        """Pixel coordinates of the image's sample points, shape (H*s, W*s, 2).

        With ``s = samples_per_pixel > 1`` each pixel holds an s x s grid of samples centred in it.
        """
        s = int(samples_per_pixel)
        offs = (np.arange(s) + 0.5) / s - 0.5
        u = (np.arange(self.width)[:, None] + offs[None, :]).ravel()
        v = (np.arange(self.height)[:, None] + offs[None, :]).ravel()
        uu, vv = np.meshgrid(u, v)
        return np.stack([uu, vv], axis=-1)

    def ray_map(self, samples_per_pixel: int = 1) -> NDArray[np.float32]:
        """Unit rays for every sample point of the image, shape (H*s, W*s, 3), float32, cached.

        The map depends only on the intrinsics, so it is computed once per camera and sample
        count and reused (the renderer calls this for every frame).
        """
        key = (hash(self), int(samples_per_pixel))
        cached = _RAY_MAP_CACHE.get(key)
        if cached is not None and cached[0] == self:
            return cached[1]
        grid = self.pixel_grid(samples_per_pixel)
        rays = self.unproject(grid.reshape(-1, 2)).astype(np.float32).reshape(grid.shape[0], grid.shape[1], 3)
        rays.setflags(write=False)
        if len(_RAY_MAP_CACHE) >= 8:
            _RAY_MAP_CACHE.pop(next(iter(_RAY_MAP_CACHE)))
        _RAY_MAP_CACHE[key] = (self, rays)
        return rays

    def to_dict(self) -> dict[str, Any]:
        """Plain parameters (for JSON ground truth); the camera file format is in camera_file."""
        return {
            "name": self.name,
            "width": self.width,
            "height": self.height,
            "fx": self.fx,
            "fy": self.fy,
            "cx": self.cx,
            "cy": self.cy,
            "dist": [float(v) for v in self.dist],
        }


_RAY_MAP_CACHE: dict[tuple[int, int], tuple[CameraModel, NDArray[np.float32]]] = {}
