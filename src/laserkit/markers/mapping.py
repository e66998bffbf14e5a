"""Wall mapping: where camera 2's photo lies on the wall, coverage over many photos, and
lengths on the wall between two pixels of camera 2's image (a crack's length)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from laserkit.camera import CameraModel
from laserkit.errors import EstimationError, InputError
from laserkit.geometry import Plane, Pose

__all__ = ["WallFrame", "wall_frame", "footprint", "wall_points_of_pixels", "pixel_distance_mm", "CoverageMap",
           "coverage_map", "plot_coverage"]


@dataclass(frozen=True)
class WallFrame:
    """2D coordinates on the wall: origin where camera 1's optical axis meets it, ``e1`` along
    camera 1's x projected on the wall, ``e2 = n x e1`` (so roughly camera 1's y), mm."""

    plane: Plane
    origin_mm: NDArray[np.float64]
    e1: NDArray[np.float64]
    e2: NDArray[np.float64]

    def to_2d(self, points_cam1: NDArray) -> NDArray[np.float64]:
        q = np.asarray(points_cam1, float) - self.origin_mm
        return np.column_stack([q @ self.e1, q @ self.e2])

    def to_3d(self, ab_mm: NDArray) -> NDArray[np.float64]:
        ab = np.asarray(ab_mm, float).reshape(-1, 2)
        return self.origin_mm + ab[:, :1] * self.e1 + ab[:, 1:] * self.e2


def wall_frame(plane: Plane) -> WallFrame:
    """The wall frame of a plane in camera 1's frame."""
    n = plane.normal
    if n[2] <= 1e-9:
        raise EstimationError("camera 1's optical axis does not meet the wall")
    origin = np.array([0.0, 0.0, plane.distance_mm / n[2]])
    e1 = np.array([1.0, 0.0, 0.0]) - n[0] * n
    if np.linalg.norm(e1) < 1e-9:
        raise EstimationError("camera 1's x axis is perpendicular to the wall")
    e1 /= np.linalg.norm(e1)
    return WallFrame(plane, origin, e1, np.cross(n, e1))


def wall_points_of_pixels(cam2: CameraModel, cam1_from_cam2: Pose, plane: Plane, pixels: NDArray) -> NDArray:
    """3D wall points (N, 3) in camera 1's frame seen at camera 2's pixels (N, 2).

    Raises
    ------
    EstimationError
        A pixel's ray does not meet the wall in front of camera 2.
    """
    rays = cam1_from_cam2.rotate(cam2.unproject(pixels))
    c = cam1_from_cam2.t_mm
    nd = rays @ plane.normal
    t = (plane.distance_mm - c @ plane.normal) / np.where(np.abs(nd) < 1e-12, np.nan, nd)
    if not np.all(np.isfinite(t) & (t > 0)):
        raise EstimationError("part of camera 2's view does not meet the wall (it looks past or away from it)")
    return c + t[:, None] * rays


def footprint(cam2: CameraModel, cam1_from_cam2: Pose, plane: Plane, per_edge: int = 16) -> NDArray[np.float64]:
    """Polygon (M, 2), wall mm, of camera 2's image on the wall (edges sampled, so lens
    distortion bends them as it does)."""
    w, h = cam2.width - 0.5, cam2.height - 0.5
    s = np.linspace(0.0, 1.0, per_edge, endpoint=False)
    top = np.column_stack([-0.5 + s * (w + 0.5), np.full_like(s, -0.5)])
    right = np.column_stack([np.full_like(s, w), -0.5 + s * (h + 0.5)])
    bottom = np.column_stack([w - s * (w + 0.5), np.full_like(s, h)])
    left = np.column_stack([np.full_like(s, -0.5), h - s * (h + 0.5)])
    px = np.vstack([top, right, bottom, left])
    return wall_frame(plane).to_2d(wall_points_of_pixels(cam2, cam1_from_cam2, plane, px))


def pixel_distance_mm(cam2: CameraModel, cam1_from_cam2: Pose, plane: Plane, px_a: NDArray, px_b: NDArray
                      ) -> float:
    """Length on the wall between two pixels of camera 2's image, mm."""
    pts = wall_points_of_pixels(cam2, cam1_from_cam2, plane, np.vstack([np.ravel(px_a), np.ravel(px_b)]))
    return float(np.linalg.norm(pts[0] - pts[1]))


@dataclass(frozen=True)
class CoverageMap:
    """How many photos covered each cell of a grid on the wall.

    Attributes
    ----------
    counts : ndarray of int, shape (rows, cols)
    origin_mm : (float, float)
        Wall coordinates of the corner of cell (0, 0).
    cell_mm : float
    polygons : list of ndarray (M, 2)
    """

    counts: NDArray[np.int32]
    origin_mm: tuple[float, float]
    cell_mm: float
    polygons: list[NDArray[np.float64]]

    @property
    def covered_area_mm2(self) -> float:
        return float(np.count_nonzero(self.counts) * self.cell_mm**2)


def coverage_map(polygons: Sequence[NDArray], cell_mm: float = 5.0, margin_mm: float = 50.0) -> CoverageMap:
    """Rasterise footprints (each (M, 2) wall mm) into a count per cell."""
    import cv2

    if cell_mm <= 0:
        raise InputError(f"cell_mm must be > 0, got {cell_mm}")
    if not polygons:
        raise InputError("coverage_map needs at least one footprint")
    allp = np.vstack(polygons)
    lo = allp.min(axis=0) - margin_mm
    hi = allp.max(axis=0) + margin_mm
    cols, rows = (np.ceil((hi - lo) / cell_mm)).astype(int) + 1
    counts = np.zeros((rows, cols), np.int32)
    for poly in polygons:
        mask = np.zeros((rows, cols), np.uint8)
        pts = np.round((np.asarray(poly) - lo) / cell_mm).astype(np.int32)
        cv2.fillPoly(mask, [pts.reshape(-1, 1, 2)], 1)
        counts += mask
    return CoverageMap(counts, (float(lo[0]), float(lo[1])), float(cell_mm), [np.asarray(p) for p in polygons])


def plot_coverage(cov: CoverageMap, path: str, title: str = "Coverage of camera 2's photos on the wall") -> str:
    """Draw the coverage map and the footprints to a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows, cols = cov.counts.shape
    x0, y0 = cov.origin_mm
    extent = (x0, x0 + cols * cov.cell_mm, y0 + rows * cov.cell_mm, y0)
    fig, ax = plt.subplots(figsize=(7, 5.5))
    im = ax.imshow(cov.counts, extent=extent, cmap="viridis", interpolation="nearest")
    for k, p in enumerate(cov.polygons):
        q = np.vstack([p, p[:1]])
        ax.plot(q[:, 0], q[:, 1], lw=0.8, color="w")
        c = p.mean(axis=0)
        ax.text(c[0], c[1], str(k + 1), color="w", ha="center", va="center", fontsize=7)
    ax.set_xlabel("wall e1 (mm)")
    ax.set_ylabel("wall e2 (mm)")
    ax.set_title(title + f"\ncovered {cov.covered_area_mm2 / 1e6:.3f} m^2")
    fig.colorbar(im, ax=ax, label="photos")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path
