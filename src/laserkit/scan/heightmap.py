"""Height maps: a scan's points on a regular grid of the belt plane.

Grid: square cells of ``cell_mm``, aligned to multiples of ``cell_mm`` in the belt frame at
frame 0 (x across the belt = columns, y along the travel = rows); cell ``(r, c)`` has its centre
at ``(x0_mm + c * cell_mm, y0_mm + r * cell_mm)``. A cell's height is the mean z of the points
that fall in it.

Resolution (:func:`choose_cell_mm`): the larger of the largest spacing between the points of
neighbouring image columns on the belt (the pixel footprint across the belt, largest at the
image's edges) and the largest belt step between frames. Every cell of the belt then holds at
least about one point; finer cells would leave holes that are an artefact of the grid. Cells
that stay empty between two filled neighbours (left-right or up-down), one cell wide, are such
gridding gaps: :func:`build_heightmap` fills them with the mean of those neighbours and marks
them in ``filled`` (``close_gaps=True``).

Holes: cells without any point where the camera could not see the laser (occlusion behind a
piece, a missing or corrupt frame) are **not valid**: ``valid`` is False and ``z_mm`` holds NaN
there (never 0). :func:`fill_holes` fills them only when asked (inpainting up to a given area),
and marks what it filled.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from laserkit.errors import EstimationError, InputError

__all__ = ["HeightMap", "choose_cell_mm", "build_heightmap", "fill_holes"]


@dataclass(frozen=True, eq=False)
class HeightMap:
    """Heights on a regular grid of the belt plane.

    Attributes
    ----------
    z_mm : ndarray, shape (ny, nx)
        Height above the belt, mm; NaN exactly where ``valid`` is False.
    valid : ndarray of bool, shape (ny, nx)
        The cell holds a height (measured or filled).
    count : ndarray of int32, shape (ny, nx)
        Points that fell in the cell (0 for filled cells).
    filled : ndarray of bool, shape (ny, nx)
        The height was interpolated (gridding gaps, or :func:`fill_holes`).
    x0_mm, y0_mm : float
        Centre of cell (0, 0), belt frame at frame 0, mm.
    cell_mm : float
        Cell side, mm.
    """

    z_mm: NDArray[np.float64]
    valid: NDArray[np.bool_]
    count: NDArray[np.int32]
    filled: NDArray[np.bool_]
    x0_mm: float
    y0_mm: float
    cell_mm: float

    def __post_init__(self) -> None:
        z = np.asarray(self.z_mm, np.float64)
        if z.ndim != 2:
            raise InputError(f"HeightMap.z_mm: expected shape (ny, nx), got {z.shape}")
        for key in ("valid", "count", "filled"):
            if np.shape(getattr(self, key)) != z.shape:
                raise InputError(f"HeightMap.{key}: expected shape {z.shape}, got {np.shape(getattr(self, key))}")
        if not self.cell_mm > 0:
            raise InputError(f"HeightMap.cell_mm must be > 0, got {self.cell_mm}")
        if np.any(np.isfinite(z) != self.valid):
            raise InputError("HeightMap: z_mm must be finite exactly where valid is True")

    @property
    def shape(self) -> tuple[int, int]:
        return int(self.z_mm.shape[0]), int(self.z_mm.shape[1])

    @property
    def x_mm(self) -> NDArray[np.float64]:
        """Cell centres along x (columns), shape (nx,), mm."""
        return self.x0_mm + self.cell_mm * np.arange(self.shape[1])

    @property
    def y_mm(self) -> NDArray[np.float64]:
        """Cell centres along y (rows), shape (ny,), mm."""
        return self.y0_mm + self.cell_mm * np.arange(self.shape[0])

    @property
    def extent_mm(self) -> tuple[float, float, float, float]:
        """(x_min, x_max, y_min, y_max) of the cells' outer edges, mm (for imshow)."""
        h = self.cell_mm / 2
        return (self.x0_mm - h, self.x0_mm + (self.shape[1] - 1) * self.cell_mm + h,
                self.y0_mm - h, self.y0_mm + (self.shape[0] - 1) * self.cell_mm + h)

    def xy_of(self, rows: ArrayLike, cols: ArrayLike) -> NDArray[np.float64]:
        """Belt (x, y) of (fractional) cell coordinates, shape (N, 2), mm."""
        r = np.asarray(rows, np.float64).ravel()
        c = np.asarray(cols, np.float64).ravel()
        return np.column_stack([self.x0_mm + c * self.cell_mm, self.y0_mm + r * self.cell_mm])

    def cell_of(self, xy_mm: ArrayLike) -> NDArray[np.float64]:
        """Fractional (row, col) of belt points (N, 2), shape (N, 2)."""
        p = np.asarray(xy_mm, np.float64).reshape(-1, 2)
        return np.column_stack([(p[:, 1] - self.y0_mm) / self.cell_mm, (p[:, 0] - self.x0_mm) / self.cell_mm])

    def holes(self) -> NDArray[np.bool_]:
        """Cells without a height inside the scanned area (not valid, within the rows and columns
        that have data): occlusion shadows and missing frames, shape (ny, nx)."""
        rows = self.valid.any(axis=1)
        cols = self.valid.any(axis=0)
        return ~self.valid & rows[:, None] & cols[None, :]


def choose_cell_mm(column_spacing_mm: ArrayLike, travel_mm: ArrayLike) -> float:
    """Cell size: the larger of the largest column spacing on the belt and the largest step.

    Parameters
    ----------
    column_spacing_mm : array_like
        Distances between the belt points of neighbouring columns (NaN ignored), mm.
    travel_mm : array_like, shape (F,)
        Belt travel of each frame, mm.

    Returns
    -------
    float
        mm, rounded up to 0.001 mm.
    """
    s = np.asarray(column_spacing_mm, np.float64)
    s = s[np.isfinite(s)]
    t = np.sort(np.asarray(travel_mm, np.float64).ravel())
    step = float(np.max(np.diff(t))) if t.size > 1 else 0.0
    spacing = float(s.max()) if s.size else 0.0
    c = max(spacing, step)
    if not c > 0:
        raise EstimationError("cannot choose a height-map cell: no column spacing and no belt step")
    return float(np.ceil(c * 1000.0) / 1000.0)


def _close_gaps(z: NDArray[np.float64], valid: NDArray[np.bool_]) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Fill one-cell gaps between two valid neighbours (left-right or up-down)."""
    zz = np.where(valid, z, 0.0)
    acc = np.zeros_like(z)
    n = np.zeros(z.shape, np.int32)
    for axis in (0, 1):
        a = np.roll(valid, 1, axis) & np.roll(valid, -1, axis)
        if axis == 0:
            a[0] = a[-1] = False
        else:
            a[:, 0] = a[:, -1] = False
        a &= ~valid
        s = np.roll(zz, 1, axis) + np.roll(zz, -1, axis)
        acc += np.where(a, s, 0.0)
        n += 2 * a
    fill = n > 0
    z2 = z.copy()
    z2[fill] = acc[fill] / n[fill]
    return z2, fill


def build_heightmap(points_mm: ArrayLike, cell_mm: float, *, bounds_mm: tuple[float, float, float, float] | None
                    = None, close_gaps: bool = True) -> HeightMap:
    """Bin points into a height map (mean z per cell).

    Parameters
    ----------
    points_mm : array_like, shape (N, 3)
        Belt frame at frame 0, mm.
    cell_mm : float
        Cell side (:func:`choose_cell_mm`).
    bounds_mm : (x_min, x_max, y_min, y_max), optional
        Area to grid (default: the points' bounding box); points outside are dropped.
    close_gaps : bool
        Fill one-cell gridding gaps (see the module docstring).

    Raises
    ------
    InputError
        Bad shape or cell size.
    EstimationError
        No points.
    """
    p = np.asarray(points_mm, np.float64)
    if p.ndim != 2 or p.shape[1] != 3:
        raise InputError(f"points_mm: expected shape (N, 3), got {p.shape}")
    if not cell_mm > 0:
        raise InputError(f"cell_mm must be > 0, got {cell_mm}")
    if p.shape[0] == 0:
        raise EstimationError("height map: no points")
    if bounds_mm is None:
        bounds_mm = (float(p[:, 0].min()), float(p[:, 0].max()), float(p[:, 1].min()), float(p[:, 1].max()))
    x_lo, x_hi, y_lo, y_hi = bounds_mm
    c = float(cell_mm)
    # Cells aligned to multiples of the cell size: the same belt point falls in the same cell in
    # every scan.
    i0, i1 = int(np.floor(x_lo / c + 0.5)), int(np.floor(x_hi / c + 0.5))
    j0, j1 = int(np.floor(y_lo / c + 0.5)), int(np.floor(y_hi / c + 0.5))
    nx, ny = i1 - i0 + 1, j1 - j0 + 1
    if nx * ny > 50_000_000:
        raise InputError(f"height map of {nx}x{ny} cells is too large (cell_mm {c:g}): check the cell size")
    col = np.floor(p[:, 0] / c + 0.5).astype(np.int64) - i0
    row = np.floor(p[:, 1] / c + 0.5).astype(np.int64) - j0
    ok = (col >= 0) & (col < nx) & (row >= 0) & (row < ny)
    idx = row[ok] * nx + col[ok]
    count = np.bincount(idx, minlength=nx * ny).reshape(ny, nx)
    zsum = np.bincount(idx, weights=p[ok, 2], minlength=nx * ny).reshape(ny, nx)
    valid = count > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        z = np.where(valid, zsum / np.maximum(count, 1), np.nan)
    filled = np.zeros_like(valid)
    if close_gaps:
        z, filled = _close_gaps(z, valid)
        valid = valid | filled
    return HeightMap(z, valid, count.astype(np.int32), filled, i0 * c, j0 * c, c)


def fill_holes(hm: HeightMap, max_area_mm2: float | None = None) -> HeightMap:
    """Fill holes (:meth:`HeightMap.holes`) by inpainting (OpenCV, Telea, float32), only holes of at most
    ``max_area_mm2`` (all if None); filled cells are marked in ``filled``."""
    import cv2

    holes = hm.holes()
    if max_area_mm2 is not None:
        n, lab, stats, _ = cv2.connectedComponentsWithStats(holes.astype(np.uint8), connectivity=4)
        small = stats[:, cv2.CC_STAT_AREA] * hm.cell_mm**2 <= max_area_mm2
        small[0] = False
        holes = small[lab] & holes
    if not holes.any():
        return hm
    z = np.where(hm.valid, hm.z_mm, 0.0).astype(np.float32)
    out = cv2.inpaint(z, holes.astype(np.uint8), 3, cv2.INPAINT_TELEA).astype(np.float64)
    z2 = np.where(holes, out, hm.z_mm)
    return HeightMap(z2, hm.valid | holes, hm.count, hm.filled | holes, hm.x0_mm, hm.y0_mm, hm.cell_mm)
