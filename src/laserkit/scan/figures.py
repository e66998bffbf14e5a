"""Figures of a scan (matplotlib, imported lazily with the Agg backend)."""

from __future__ import annotations

import io
import os
from pathlib import Path
from typing import Any

import numpy as np

from laserkit.scan.pipeline import ScanResult

__all__ = ["heightmap_figure_png", "cloud_figure_png", "save_figure"]


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _png(fig: Any) -> bytes:
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=110, bbox_inches="tight")
    _plt().close(fig)
    return buf.getvalue()


def heightmap_figure_png(result: ScanResult, *, truth: list[dict[str, Any]] | None = None, title: str | None = None
                         ) -> bytes:
    """The height map (holes white) with each piece's fitted outline, centre and axes (long axis
    red, short axis blue); ``truth`` pieces (``center_mm``, ``orientation_deg``, ``length_mm``,
    ``width_mm``) are drawn dashed."""
    plt = _plt()
    hm = result.heightmap
    x0, x1, y0, y1 = hm.extent_mm
    fig, ax = plt.subplots(figsize=(6.5, 6.5 * (y1 - y0) / max(x1 - x0, 1e-9) * 0.9 + 1.0))
    z = np.ma.masked_invalid(hm.z_mm)
    im = ax.imshow(z, origin="lower", extent=hm.extent_mm, cmap="viridis", interpolation="nearest")
    fig.colorbar(im, ax=ax, label="height above the belt (mm)", shrink=0.8)
    for i, p in enumerate(result.pieces):
        c = np.vstack([p.corners_mm, p.corners_mm[:1]])
        ax.plot(c[:, 0], c[:, 1], "w-", lw=1.2)
        cx, cy = p.center_mm[:2]
        u = np.array([np.cos(p.orientation_rad), np.sin(p.orientation_rad)])
        v = np.array([-u[1], u[0]])
        ax.plot([cx - u[0] * p.length_mm / 2, cx + u[0] * p.length_mm / 2],
                [cy - u[1] * p.length_mm / 2, cy + u[1] * p.length_mm / 2], "r-", lw=1)
        ax.plot([cx - v[0] * p.width_mm / 2, cx + v[0] * p.width_mm / 2],
                [cy - v[1] * p.width_mm / 2, cy + v[1] * p.width_mm / 2], "b-", lw=1)
        ax.plot(cx, cy, "w+", ms=8)
        ax.annotate(f"{i}: {p.length_mm:.1f}x{p.width_mm:.1f}x{p.height_mm:.1f}\n{p.orientation_deg:+.1f} deg",
                    (cx, cy), xytext=(4, 4), textcoords="offset points", color="w", fontsize=7)
    for t in truth or []:
        a = np.radians(t["orientation_deg"])
        u = np.array([np.cos(a), np.sin(a)])
        v = np.array([-u[1], u[0]])
        ctr = np.asarray(t["center_mm"][:2])
        L, W = t["length_mm"] / 2, t["width_mm"] / 2
        c = np.array([ctr - L * u - W * v, ctr + L * u - W * v, ctr + L * u + W * v, ctr - L * u + W * v,
                      ctr - L * u - W * v])
        ax.plot(c[:, 0], c[:, 1], "k--", lw=0.8)
    ax.set_xlabel("belt x (mm)")
    ax.set_ylabel("belt y, frame 0 (mm)")
    ax.set_title(title or f"{len(result.pieces)} piece(s), {result.method} method, cell {hm.cell_mm:.3f} mm")
    return _png(fig)


def cloud_figure_png(result: ScanResult, *, max_points: int = 40000, title: str | None = None) -> bytes:
    """A 3D view of the point cloud (subsampled), coloured by height."""
    plt = _plt()
    p = result.cloud.points_mm
    if p.shape[0] > max_points:
        p = p[np.random.default_rng(0).choice(p.shape[0], max_points, replace=False)]
    fig = plt.figure(figsize=(7, 5))
    ax = fig.add_subplot(projection="3d")
    ax.scatter(p[:, 0], p[:, 1], p[:, 2], c=p[:, 2], s=0.3, cmap="viridis")
    ax.set_xlabel("x (mm)")
    ax.set_ylabel("y (mm)")
    ax.set_zlabel("z (mm)")
    span = np.ptp(p, axis=0) if p.size else np.ones(3)
    ax.set_box_aspect((max(span[0], 1), max(span[1], 1), max(span[2] * 2, 1)))
    ax.view_init(elev=35, azim=-60)
    ax.set_title(title or f"point cloud: {len(result.cloud)} points (belt frame at frame 0)")
    return _png(fig)


def save_figure(png: bytes, path: str | os.PathLike[str]) -> Path:
    """Write PNG bytes atomically."""
    from laserkit._fileio import atomic_write_bytes

    return atomic_write_bytes(path, png)
