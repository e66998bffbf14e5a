"""Scene surfaces with vectorised ray intersection.

Every surface lives in the scene's world frame (mm) and offers

* ``intersect(origin, dirs) -> t``: ray parameter of the first hit in front of the origin,
  ``inf`` where the ray misses, shape (N,); ``origin`` shape (3,) or (N, 3), ``dirs`` (N, 3) unit;
* ``normals(points)``: unit normals (N, 3) at hit points on this surface;
* ``albedo(points, dP_du, dP_dv)``: RGB albedo (N, 3); with the motion of the point per pixel
  step (mm/px, optional) a sharp texture is averaged over the pixel's footprint.

Normals are returned facing either way; the renderer flips them toward the viewer.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from laserkit.errors import InputError
from laserkit.geometry import Pose
from laserkit.sim.textures import Checker, Constant, Texture

__all__ = ["Surface", "PlanePatch", "Box", "HeightField", "chessboard_surface"]

_EPS_T = 1e-6


class Surface:
    """Base class of scene surfaces."""

    name: str

    def intersect(self, origin: NDArray, dirs: NDArray) -> NDArray:  # pragma: no cover - abstract
        raise NotImplementedError

    texture: Texture

    def normals(self, points: NDArray) -> NDArray:  # pragma: no cover - abstract
        raise NotImplementedError

    def albedo(self, points: NDArray, dP_du: NDArray | None = None, dP_dv: NDArray | None = None
               ) -> NDArray:  # pragma: no cover - abstract
        raise NotImplementedError

    def shade(self, points: NDArray) -> tuple[NDArray, NDArray]:
        """(normals, albedo) at points, unfiltered."""
        return self.normals(points), self.albedo(points)


def _footprint(dP_du: NDArray | None, dP_dv: NDArray | None, axes: NDArray) -> NDArray | None:
    """Extent (N, 2) along two in-surface axes (3, 2) of the parallelogram a pixel covers."""
    if dP_du is None or dP_dv is None:
        return None
    ax = axes.astype(dP_du.dtype)
    return np.abs(dP_du @ ax) + np.abs(dP_dv @ ax)


def _local(pose: Pose, origin: NDArray, dirs: NDArray) -> tuple[NDArray, NDArray]:
    """Rays expressed in a surface's local frame (``pose`` is world_from_local)."""
    R = pose.R.astype(dirs.dtype)
    o = (np.atleast_2d(origin) - pose.t_mm) @ pose.R
    return o.astype(dirs.dtype), dirs @ R


@dataclass(frozen=True)
class PlanePatch(Surface):
    """A plane, infinite or a rectangle, with a texture in its own 2D coordinates.

    Parameters
    ----------
    world_from_local : Pose
        Local frame: the patch lies in its z = 0 plane, centred on its origin; texture
        coordinates ``(a, b)`` are local (x, y) in mm.
    size_mm : (float, float) or None
        Extent along local x and y; None for an infinite plane.
    texture : Texture
    name : str
    """

    world_from_local: Pose
    size_mm: tuple[float, float] | None = None
    texture: Texture = field(default_factory=Constant)
    name: str = "plane"
    texture_origin_mm: tuple[float, float] = (0.0, 0.0)

    def __post_init__(self) -> None:
        if self.size_mm is not None and (len(self.size_mm) != 2 or min(self.size_mm) <= 0):
            raise InputError(f"surface {self.name}: size_mm must be two positive numbers, got {self.size_mm}")

    @property
    def normal(self) -> NDArray[np.float64]:
        return self.world_from_local.R[:, 2]

    def intersect(self, origin: NDArray, dirs: NDArray) -> NDArray:
        n = self.normal.astype(dirs.dtype)
        c = self.world_from_local.t_mm
        denom = dirs @ n
        num = (c - np.atleast_2d(origin)) @ self.normal
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (num.astype(dirs.dtype) / denom).astype(dirs.dtype)
        t = np.where((t > _EPS_T) & np.isfinite(t), t, np.inf)
        if self.size_mm is not None:
            p = np.atleast_2d(origin).astype(dirs.dtype) + np.where(np.isfinite(t), t, 0)[:, None] * dirs
            q = (p - c.astype(dirs.dtype)) @ self.world_from_local.R[:, :2].astype(dirs.dtype)
            inside = (np.abs(q[:, 0]) <= self.size_mm[0] / 2) & (np.abs(q[:, 1]) <= self.size_mm[1] / 2)
            t = np.where(inside, t, np.inf)
        return t

    def local_ab(self, points: NDArray) -> NDArray:
        """Texture coordinates (a, b) in mm of world points, shape (N, 2)."""
        c = self.world_from_local.t_mm
        ab = (points - c.astype(points.dtype)) @ self.world_from_local.R[:, :2].astype(points.dtype)
        return ab + np.asarray(self.texture_origin_mm, dtype=points.dtype)

    def normals(self, points: NDArray) -> NDArray:
        return np.broadcast_to(self.normal.astype(points.dtype), points.shape)

    def albedo(self, points: NDArray, dP_du: NDArray | None = None, dP_dv: NDArray | None = None) -> NDArray:
        fp = _footprint(dP_du, dP_dv, self.world_from_local.R[:, :2]) if self.texture.sharp else None
        return self.texture.albedo(self.local_ab(points), fp)


@dataclass(frozen=True)
class Box(Surface):
    """An oriented box.

    Parameters
    ----------
    world_from_local : Pose
        The box frame: centred on the box, axes along its edges.
    size_mm : (float, float, float)
        Edge lengths along local x, y, z.
    texture : Texture
        Sampled with each face's two in-face coordinates.
    """

    world_from_local: Pose
    size_mm: tuple[float, float, float]
    texture: Texture = field(default_factory=Constant)
    name: str = "box"

    def __post_init__(self) -> None:
        if len(self.size_mm) != 3 or min(self.size_mm) <= 0:
            raise InputError(f"surface {self.name}: size_mm must be three positive numbers, got {self.size_mm}")

    def intersect(self, origin: NDArray, dirs: NDArray) -> NDArray:
        o, d = _local(self.world_from_local, origin, dirs)
        h = np.asarray(self.size_mm, dtype=dirs.dtype) / 2
        with np.errstate(divide="ignore", invalid="ignore"):
            inv = 1.0 / d
            t1 = (-h - o) * inv
            t2 = (h - o) * inv
        # A zero direction component gives inf/-inf or NaN (0 * inf) when the origin lies on a
        # slab face; treat NaN as "no constraint" on that axis.
        tlo = np.nan_to_num(np.minimum(t1, t2), nan=-np.inf)
        thi = np.nan_to_num(np.maximum(t1, t2), nan=np.inf)
        tmin = tlo.max(axis=1)
        tmax = thi.min(axis=1)
        hit = (tmax >= tmin) & (tmax > _EPS_T)
        t = np.where(tmin > _EPS_T, tmin, tmax)
        return np.where(hit, t, np.inf).astype(dirs.dtype)

    def _faces(self, points: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        pose = self.world_from_local
        q = (points - pose.t_mm.astype(points.dtype)) @ pose.R.astype(points.dtype)
        h = np.asarray(self.size_mm, dtype=points.dtype) / 2
        axis = np.argmax(np.abs(q) / h, axis=1)
        return q, axis, np.arange(q.shape[0])

    def normals(self, points: NDArray) -> NDArray:
        q, axis, rows = self._faces(points)
        n_local = np.zeros_like(q)
        n_local[rows, axis] = np.sign(q[rows, axis])
        return n_local @ self.world_from_local.R.T.astype(points.dtype)

    def albedo(self, points: NDArray, dP_du: NDArray | None = None, dP_dv: NDArray | None = None) -> NDArray:
        q, axis, rows = self._faces(points)
        # In-face coordinates: the two local axes other than the face normal.
        other = np.array([[1, 2], [0, 2], [0, 1]])[axis]
        ab = np.stack([q[rows, other[:, 0]], q[rows, other[:, 1]]], axis=1)
        fp = None
        if self.texture.sharp and dP_du is not None and dP_dv is not None:
            R = self.world_from_local.R.astype(points.dtype)
            du, dv = dP_du @ R, dP_dv @ R  # local frame
            fp = np.stack([np.abs(du[rows, other[:, k]]) + np.abs(dv[rows, other[:, k]]) for k in (0, 1)], axis=1)
        return self.texture.albedo(ab, fp)


@dataclass(frozen=True)
class HeightField(Surface):
    """A surface ``z = h(x, y)`` over a rectangle of a local frame, bilinear between samples.

    Parameters
    ----------
    world_from_local : Pose
        Local frame of the grid.
    x_mm, y_mm : (float, float)
        Extent of the grid along local x and y.
    heights_mm : ndarray, shape (ny, nx)
        Heights at the grid nodes (row j is y, column i is x), mm.
    texture : Texture
        Sampled with local (x, y).
    """

    world_from_local: Pose
    x_mm: tuple[float, float]
    y_mm: tuple[float, float]
    heights_mm: NDArray[np.float64]
    texture: Texture = field(default_factory=Constant)
    name: str = "heightfield"

    def __post_init__(self) -> None:
        h = np.asarray(self.heights_mm, dtype=np.float64)
        if h.ndim != 2 or min(h.shape) < 2 or not np.all(np.isfinite(h)):
            raise InputError(f"surface {self.name}: heights_mm must be a finite (ny, nx) grid with nx, ny >= 2, "
                             f"got shape {h.shape}")
        if not (self.x_mm[1] > self.x_mm[0] and self.y_mm[1] > self.y_mm[0]):
            raise InputError(f"surface {self.name}: x_mm and y_mm must be increasing ranges")
        object.__setattr__(self, "heights_mm", h)

    @property
    def _cell(self) -> tuple[float, float]:
        ny, nx = self.heights_mm.shape
        return (self.x_mm[1] - self.x_mm[0]) / (nx - 1), (self.y_mm[1] - self.y_mm[0]) / (ny - 1)

    def height_at(self, xy: NDArray) -> tuple[NDArray, NDArray]:
        """Bilinear height (N,) and gradient (N, 2) at local (x, y), shape (N, 2)."""
        h = self.heights_mm
        ny, nx = h.shape
        cx, cy = self._cell
        fx = np.clip((xy[:, 0] - self.x_mm[0]) / cx, 0, nx - 1 - 1e-9)
        fy = np.clip((xy[:, 1] - self.y_mm[0]) / cy, 0, ny - 1 - 1e-9)
        i = np.floor(fx).astype(np.int64)
        j = np.floor(fy).astype(np.int64)
        ax = fx - i
        ay = fy - j
        h00, h10, h01, h11 = h[j, i], h[j, i + 1], h[j + 1, i], h[j + 1, i + 1]
        z = (h00 * (1 - ax) + h10 * ax) * (1 - ay) + (h01 * (1 - ax) + h11 * ax) * ay
        dzdx = ((h10 - h00) * (1 - ay) + (h11 - h01) * ay) / cx
        dzdy = ((h01 - h00) * (1 - ax) + (h11 - h10) * ax) / cy
        return z, np.stack([dzdx, dzdy], axis=1)

    def intersect(self, origin: NDArray, dirs: NDArray) -> NDArray:
        o, d = _local(self.world_from_local, origin, dirs)
        o = np.broadcast_to(o, d.shape).astype(np.float64)
        d = d.astype(np.float64)
        zmin, zmax = float(self.heights_mm.min()), float(self.heights_mm.max())
        lo = np.array([self.x_mm[0], self.y_mm[0], zmin - 1e-6])
        hi = np.array([self.x_mm[1], self.y_mm[1], zmax + 1e-6])
        with np.errstate(divide="ignore", invalid="ignore"):
            t1 = (lo - o) / d
            t2 = (hi - o) / d
        tmin = np.nan_to_num(np.minimum(t1, t2), nan=-np.inf).max(axis=1)
        tmax = np.nan_to_num(np.maximum(t1, t2), nan=np.inf).min(axis=1)
        tmin = np.maximum(tmin, _EPS_T)
        cand = np.flatnonzero(tmax > tmin)
        t_out = np.full(d.shape[0], np.inf)
        if cand.size == 0:
            return t_out.astype(dirs.dtype)
        oc, dc, t0, t1c = o[cand], d[cand], tmin[cand], tmax[cand]
        # March at a quarter cell in xy (or along z for steep rays), then bisect the first crossing.
        step_xy = 0.25 * min(self._cell)
        horiz = np.linalg.norm(dc[:, :2], axis=1)
        length = t1c - t0
        n_steps = np.ceil(length * np.maximum(horiz, 1e-3) / step_xy).astype(np.int64) + 1
        n_max = int(min(n_steps.max(), 4096))
        finished = np.zeros(cand.size, bool)
        t_hit = np.full(cand.size, np.inf)
        prev_t = t0.copy()
        prev_f = self._above(oc, dc, prev_t)
        for k in range(1, n_max + 1):
            idx = np.flatnonzero(~finished)
            if idx.size == 0:
                break
            tk = t0[idx] + (t1c[idx] - t0[idx]) * np.minimum(k / n_steps[idx], 1.0)
            fk = self._above(oc[idx], dc[idx], tk)
            cross = (fk <= 0) & (prev_f[idx] > 0)
            if cross.any():
                ci = idx[cross]
                a, b = prev_t[ci], tk[cross]
                for _ in range(30):
                    m = 0.5 * (a + b)
                    below = self._above(oc[ci], dc[ci], m) <= 0
                    b = np.where(below, m, b)
                    a = np.where(below, a, m)
                t_hit[ci] = 0.5 * (a + b)
            prev_t[idx] = tk
            prev_f[idx] = fk
            finished[idx] = cross | (k >= n_steps[idx])
        t_out[cand] = t_hit
        return t_out.astype(dirs.dtype)

    def _above(self, o: NDArray, d: NDArray, t: NDArray) -> NDArray:
        p = o + t[:, None] * d
        z, _ = self.height_at(p[:, :2])
        inside = (
            (p[:, 0] >= self.x_mm[0])
            & (p[:, 0] <= self.x_mm[1])
            & (p[:, 1] >= self.y_mm[0])
            & (p[:, 1] <= self.y_mm[1])
        )
        return np.where(inside, p[:, 2] - z, 1.0)

    def normals(self, points: NDArray) -> NDArray:
        pose = self.world_from_local
        q = (points.astype(np.float64) - pose.t_mm) @ pose.R
        _, g = self.height_at(q[:, :2])
        n_local = np.column_stack([-g[:, 0], -g[:, 1], np.ones(q.shape[0])])
        n_local /= np.linalg.norm(n_local, axis=1, keepdims=True)
        return (n_local @ pose.R.T).astype(points.dtype)

    def albedo(self, points: NDArray, dP_du: NDArray | None = None, dP_dv: NDArray | None = None) -> NDArray:
        pose = self.world_from_local
        q = (points.astype(np.float64) - pose.t_mm) @ pose.R
        fp = _footprint(dP_du, dP_dv, pose.R[:, :2]) if self.texture.sharp else None
        return self.texture.albedo(q[:, :2], fp)


def chessboard_surface(
    world_from_board: Pose,
    inner_corners: tuple[int, int],
    square_mm: float,
    margin_mm: float = 20.0,
    name: str = "chessboard",
    dark_rgb: float = 0.05,
    light_rgb: float = 0.85,
) -> PlanePatch:
    """A flat chessboard target as a textured rectangle.

    Parameters
    ----------
    world_from_board : Pose
        The board frame of OpenCV's object points: origin at the first inner corner, x along
        the columns, y along the rows, z = x cross y (into the board, away from a camera that
        sees it with x right and y down).
    inner_corners : (int, int)
        Inner corners (columns, rows), as ``--board 9x6``.
    square_mm : float
        Square size, mm.
    margin_mm : float
        White border around the squares, mm.
    """
    cols, rows = inner_corners
    if cols < 2 or rows < 2:
        raise InputError(f"chessboard: inner corners must be at least 2x2, got {cols}x{rows}")
    w = (cols + 1) * square_mm + 2 * margin_mm
    h = (rows + 1) * square_mm + 2 * margin_mm
    # Patch centre in board coordinates: the squares span [-s, cols*s] x [-s, rows*s].
    centre = np.array([(cols - 1) * square_mm / 2, (rows - 1) * square_mm / 2, 0.0])
    board_from_patch = Pose.from_rt(np.eye(3), centre, world_from_board.src, "patch")
    world_from_patch = world_from_board @ board_from_patch
    tex = Checker((cols + 1, rows + 1), square_mm, np.full(3, dark_rgb), np.full(3, light_rgb), np.full(3, light_rgb))
    return PlanePatch(world_from_patch.renamed(src=f"{name}_patch"), (w, h), tex, name,
                      texture_origin_mm=(float(centre[0]), float(centre[1])))
