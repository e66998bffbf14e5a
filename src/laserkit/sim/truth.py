"""Exact ground truth of a scene: where beams hit, where sheets cross surfaces, where board
corners are, as seen by each camera."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from laserkit.errors import InputError
from laserkit.sim.lasers import Beam, Sheet
from laserkit.sim.renderer import nearest_hit, occluded
from laserkit.sim.scene import Scene
from laserkit.sim.surfaces import PlanePatch

__all__ = ["BeamHit", "beam_hits", "sheet_profile", "board_corners", "scene_truth"]


@dataclass(frozen=True)
class BeamHit:
    """Where a beam's axis meets the scene, and how a camera sees that point.

    Attributes
    ----------
    beam : str
    surface : str or None
        Name of the surface hit (None if the beam hits nothing).
    point_world_mm : ndarray, shape (3,)
    point_cam_mm : ndarray, shape (3,)
        In the camera's optical frame.
    pixel : ndarray, shape (2,)
        Projection (u, v) with the camera's distortion; NaN when behind the camera.
    visible : bool
        In the image, in front of the camera, and not hidden from it by another surface.
    range_mm : float
        Distance from the emitter to the hit along the beam.
    """

    beam: str
    surface: str | None
    point_world_mm: NDArray[np.float64]
    point_cam_mm: NDArray[np.float64]
    pixel: NDArray[np.float64]
    visible: bool
    range_mm: float

    def to_dict(self) -> dict[str, Any]:
        ok = self.surface is not None
        return {
            "beam": self.beam,
            "surface": self.surface,
            "point_world_mm": self.point_world_mm.tolist() if ok else None,
            "point_cam_mm": self.point_cam_mm.tolist() if ok else None,
            "pixel": self.pixel.tolist() if ok and np.all(np.isfinite(self.pixel)) else None,
            "visible": bool(self.visible),
            "range_mm": float(self.range_mm) if ok else None,
        }


def beam_hits(scene: Scene, camera: str | None = None) -> list[BeamHit]:
    """Axis hit point of every beam in the scene, seen from ``camera``."""
    cam = scene.camera(camera)
    cam_from_world = cam.cam_from_world
    out = []
    for laser in scene.lasers:
        if not isinstance(laser, Beam):
            continue
        t, idx = nearest_hit(scene, laser.origin_mm, laser.direction[None, :])
        if not np.isfinite(t[0]):
            nan3 = np.full(3, np.nan)
            out.append(BeamHit(laser.name, None, nan3, nan3, np.full(2, np.nan), False, float("nan")))
            continue
        p_world = laser.origin_mm + float(t[0]) * laser.direction
        p_cam = cam_from_world.apply(p_world)[0]
        if p_cam[2] > 0:
            px = cam.model.project(p_cam)[0]
            vis = bool(cam.model.in_image(px)[0]) and not bool(occluded(scene, cam.center_mm, p_world[None])[0])
        else:
            px, vis = np.full(2, np.nan), False
        out.append(BeamHit(laser.name, scene.surfaces[int(idx[0])].name, p_world, p_cam, px, vis, float(t[0])))
    return out


def sheet_profile(scene: Scene, sheet: str | int = 0, camera: str | None = None, *, refine_iters: int = 40
                  ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Exact image of a laser sheet's intersection with the scene, column by column.

    For every image column u, the rows v where the surface point seen at (u, v) lies on the
    sheet's plane (a sign change of its signed distance down the column, refined by bisection
    on the continuous row coordinate), kept where the sheet actually lights the point (inside
    its fan, not shadowed from the emitter).

    Returns
    -------
    u : ndarray, shape (M,)
        Columns (px).
    v : ndarray, shape (M,)
        Subpixel rows (px); a column may appear more than once (several surfaces).
    points_world_mm : ndarray, shape (M, 3)
        The 3D points on the sheet.
    """
    cam = scene.camera(camera)
    sheets = [las for las in scene.lasers if isinstance(las, Sheet)]
    if isinstance(sheet, int):
        if not 0 <= sheet < len(sheets):
            raise InputError(f"scene has {len(sheets)} sheet(s), no index {sheet}")
        sh = sheets[sheet]
    else:
        found = [s for s in sheets if s.name == sheet]
        if not found:
            raise InputError(f"scene has no sheet {sheet!r}")
        sh = found[0]
    model = cam.model
    R = cam.world_from_cam.R
    c = cam.center_mm
    m, o = sh.normal, sh.origin_mm

    def signed(u: NDArray, v: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        d = model.unproject(np.column_stack([u, v])) @ R.T
        t, idx = nearest_hit(scene, c, d)
        P = c + np.where(np.isfinite(t), t, 0)[:, None] * d
        return (P - o) @ m, P, idx

    H, W = model.height, model.width
    vv, uu = np.mgrid[0:H, 0:W].astype(np.float64)
    f, _, idx = signed(uu.ravel(), vv.ravel())
    f = f.reshape(H, W)
    idx = idx.reshape(H, W)
    valid = idx >= 0
    cross = (np.sign(f[:-1]) != np.sign(f[1:])) & valid[:-1] & valid[1:] & (idx[:-1] == idx[1:])
    rows, cols = np.nonzero(cross)
    if rows.size == 0:
        return np.zeros(0), np.zeros(0), np.zeros((0, 3))
    a = rows.astype(np.float64)
    b = a + 1.0
    fa = f[rows, cols]
    u = cols.astype(np.float64)
    for _ in range(refine_iters):
        mid = 0.5 * (a + b)
        fm, _, _ = signed(u, mid)
        same = np.sign(fm) == np.sign(fa)
        a = np.where(same, mid, a)
        fa = np.where(same, fm, fa)
        b = np.where(same, b, mid)
    v = 0.5 * (a + b)
    _, P, _ = signed(u, v)
    # Lit: inside the fan, in front of the emitter, not shadowed.
    q = P - o
    a_ax = q @ sh.direction
    phi = np.arctan2(q @ sh.fan_axis, a_ax)
    lit = (a_ax > 0) & (np.abs(phi) <= np.radians(sh.fan_angle_deg) / 2) & ~occluded(scene, o, P)
    return u[lit], v[lit], P[lit]


def board_corners(scene: Scene, surface: str, camera: str | None = None
                  ) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """Inner corners of a chessboard surface: board-frame points (N, 3), pixels (N, 2) and
    visibility (N,), in OpenCV's order (row by row)."""
    cam = scene.camera(camera)
    surf = [s for s in scene.surfaces if s.name == surface]
    if not surf or not isinstance(surf[0], PlanePatch) or not hasattr(surf[0].texture, "squares"):
        raise InputError(f"scene has no chessboard surface {surface!r}")
    patch = surf[0]
    cols, rows = patch.texture.squares[0] - 1, patch.texture.squares[1] - 1
    sq = patch.texture.square_mm
    jj, ii = np.mgrid[0:rows, 0:cols]
    obj = np.column_stack([ii.ravel() * sq, jj.ravel() * sq, np.zeros(ii.size)])
    # Board point -> patch local: subtract the texture origin.
    local = obj - np.array([patch.texture_origin_mm[0], patch.texture_origin_mm[1], 0.0])
    world = patch.world_from_local.apply(local)
    p_cam = cam.cam_from_world.apply(world)
    front = p_cam[:, 2] > 0
    px = cam.model.project(p_cam, allow_behind=True)
    vis = front & cam.model.in_image(px) & ~occluded(scene, cam.center_mm, world)
    return obj, px, vis


def scene_truth(scene: Scene, camera: str | None = None) -> dict[str, Any]:
    """Ground truth of one camera's view as a JSON-ready mapping (units in the key names)."""
    cam = scene.camera(camera)
    truth: dict[str, Any] = {
        "camera": cam.name,
        "intrinsics": cam.model.to_dict(),
        "world_from_cam": cam.world_from_cam.to_list(),
        "beams": [h.to_dict() for h in beam_hits(scene, cam.name)],
        "sheets": [],
        "boards": [],
    }
    for k, las in enumerate(l for l in scene.lasers if isinstance(l, Sheet)):
        u, v, P = sheet_profile(scene, k, cam.name)
        truth["sheets"].append({"sheet": las.name, "plane_world": {"normal": las.normal.tolist(),
                                "distance_mm": float(las.normal @ las.origin_mm)},
                                "u_px": u.tolist(), "v_px": v.tolist()})
    for s in scene.surfaces:
        if isinstance(s, PlanePatch) and hasattr(s.texture, "squares"):
            obj, px, vis = board_corners(scene, s.name, cam.name)
            truth["boards"].append({"surface": s.name, "corners_px": np.where(vis[:, None], px, -1).tolist(),
                                    "visible": vis.tolist(), "object_points_mm": obj.tolist()})
    return truth
