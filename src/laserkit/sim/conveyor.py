"""A conveyor scene for the pickcell profiler: a mono camera, a line laser, a belt and cork slabs.

Geometry (the "ordinary" profiler layout of most line-laser sensors): the laser sheet is
vertical, the plane ``y = 0`` of the belt frame, and crosses the belt at right angles to the
travel; the camera looks at the laser line from upstream, tilted by the triangulation angle
``triangulation_deg`` from the vertical, at ``working_distance_mm`` along its optical axis. The
world frame of the scene is the belt frame at the first frame (x across the belt, y the
direction of travel, z up, origin on the belt surface under the laser line); at frame k the
belt -- its texture and the pieces on it -- has moved by ``travel_k`` along +y. The camera and
the laser stay where they are.

Occlusion: the camera does not see the belt just downstream of a piece's leading face, over
``h tan(triangulation)`` (15 mm for a 40 mm slab at 20 deg), nor the top of a lower piece lying
there; the laser, being vertical, lights every top face. A smaller angle shortens the shadow and
costs height resolution: one pixel of stripe shift is ``footprint / sin(angle)`` of height (0.75
mm at 20 deg for 0.26 mm pixels; the stripe centre is good to ~0.02 px, i.e. 0.015 mm).

Rendering is :func:`laserkit.sim.render` restricted to the band of rows where the laser can
appear for heights up to the tallest piece (a camera model cropped to those rows is the same
camera, see :meth:`ConveyorRig.band_camera`), pasted into a full frame of the empty belt rendered
once: about 6 times faster than whole frames, with identical pixels inside the band.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray

from laserkit.camera import CameraModel, mono_camera, pixel_footprint_mm, working_distance_mm
from laserkit.errors import InputError
from laserkit.geometry import Plane, Pose, rot_z
from laserkit.sim.lasers import Sheet
from laserkit.sim.renderer import render
from laserkit.sim.scene import Lighting, Scene, SceneCamera, look_at
from laserkit.sim.sensor import Sensor
from laserkit.sim.surfaces import Box, PlanePatch
from laserkit.sim.textures import Noise

__all__ = ["ConveyorRig", "PieceSpec", "conveyor_scene", "render_scan_frames", "random_pieces",
           "rectangles_overlap", "CORK_RGB"]

#: Mean albedo of cork (a light brown).
CORK_RGB = (0.62, 0.45, 0.30)


@dataclass(frozen=True)
class PieceSpec:
    """A cork slab on the belt (a box), at the first frame.

    Attributes
    ----------
    center_xy_mm : (float, float)
        Footprint centre, belt frame at frame 0, mm.
    angle_rad : float
        Direction of the ``length`` edge from belt x, counter-clockwise about z.
    length_mm, width_mm, height_mm : float
        Edges along the box's local x, y, z (length >= width is not required here).
    texture_seed : int
    name : str
    """

    center_xy_mm: tuple[float, float]
    angle_rad: float
    length_mm: float
    width_mm: float
    height_mm: float
    texture_seed: int = 0
    name: str = "piece"

    def __post_init__(self) -> None:
        if min(self.length_mm, self.width_mm, self.height_mm) <= 0:
            raise InputError(f"piece {self.name}: sizes must be > 0, got {self.length_mm}, {self.width_mm}, "
                             f"{self.height_mm}")
        object.__setattr__(self, "center_xy_mm", (float(self.center_xy_mm[0]), float(self.center_xy_mm[1])))

    def corners_xy(self) -> NDArray[np.float64]:
        """Footprint corners, shape (4, 2), mm, belt frame at frame 0 (counter-clockwise)."""
        c, s = np.cos(self.angle_rad), np.sin(self.angle_rad)
        hx, hy = self.length_mm / 2, self.width_mm / 2
        local = np.array([[-hx, -hy], [hx, -hy], [hx, hy], [-hx, hy]])
        return local @ np.array([[c, s], [-s, c]]) + np.asarray(self.center_xy_mm)

    def truth(self) -> dict[str, Any]:
        """Ground truth in the form of the scan output: long axis from belt x in (-90, 90] deg,
        length >= width, centre z = half the height."""
        L, W, a = self.length_mm, self.width_mm, self.angle_rad
        if W > L:
            L, W, a = W, L, a + np.pi / 2
        deg = float(np.degrees(a))
        deg = (deg + 90.0) % 180.0 - 90.0
        if deg <= -90.0:
            deg += 180.0
        return {"name": self.name, "center_mm": [self.center_xy_mm[0], self.center_xy_mm[1], self.height_mm / 2],
                "orientation_deg": deg, "length_mm": L, "width_mm": W, "height_mm": self.height_mm,
                "area_mm2": L * W, "volume_mm3": L * W * self.height_mm}


@dataclass(frozen=True)
class ConveyorRig:
    """The profiler's optics and light on a belt.

    Attributes
    ----------
    camera : CameraModel
        The 640x480 mono camera with the 4 mm lens by default (:func:`mono_camera`).
    working_distance_mm : float
        From the camera centre along the optical axis to the laser line on the belt.
    triangulation_deg : float
        Tilt of the optical axis from the vertical (the angle between camera and sheet).
    laser_height_mm : float
        Height of the line laser above the belt (it points straight down).
    fan_angle_deg, power_mw, thickness_mm : float
        The line laser (see :class:`laserkit.sim.lasers.Sheet`).
    belt_albedo : float
    ambient_mw_mm2 : float
    sensor : Sensor
    """

    camera: CameraModel = field(default_factory=lambda: mono_camera("profiler"))
    working_distance_mm: float = 182.6
    triangulation_deg: float = 20.0
    laser_height_mm: float = 300.0
    fan_angle_deg: float = 40.0
    power_mw: float = 7.0
    thickness_mm: float = 0.2
    belt_albedo: float = 0.30
    ambient_mw_mm2: float = 0.004
    sensor: Sensor = field(default_factory=lambda: Sensor(mono=True, saturation_mw_mm2=0.06))

    def __post_init__(self) -> None:
        if not 0 < self.triangulation_deg < 80:
            raise InputError(f"triangulation_deg must be in (0, 80), got {self.triangulation_deg}")
        if self.working_distance_mm <= 0 or self.laser_height_mm <= 0:
            raise InputError("working_distance_mm and laser_height_mm must be > 0")
        if not self.sensor.mono:
            raise InputError("the profiler's sensor is mono (Sensor(mono=True))")

    @classmethod
    def design(cls, largest_piece_mm: float = 120.0, *, camera: CameraModel | None = None,
               focal_length_mm: float = 4.0, **kw: Any) -> ConveyorRig:
        """A rig whose working distance follows the published rule for the largest piece:
        ``working_distance_mm(FL, (L, L), sensor)`` (the piece fills the sensor's short side).
        The sensor size is the image size times the pixel pitch ``FL / f_px`` (5.6 um for the
        4 mm lens of :func:`mono_camera`; a camera scaled to half the pixels has twice the
        pitch, so the working distance and the field of view stay the same)."""
        cam = camera or mono_camera("profiler")
        sensor_mm = (cam.width * focal_length_mm / cam.fx, cam.height * focal_length_mm / cam.fy)
        wd = working_distance_mm(focal_length_mm, (largest_piece_mm, largest_piece_mm), sensor_mm)
        return cls(camera=cam, working_distance_mm=wd, **kw)

    @property
    def world_from_cam(self) -> Pose:
        a = np.radians(self.triangulation_deg)
        pos = [0.0, -self.working_distance_mm * np.sin(a), self.working_distance_mm * np.cos(a)]
        return look_at(pos, [0.0, 0.0, 0.0], up=[0.0, 1.0, 0.0], src="cam")

    @property
    def camera_from_belt(self) -> Pose:
        """``cam_from_belt`` (the belt frame at frame 0 is the scene's world frame)."""
        return self.world_from_cam.inverse().renamed(dst="cam", src="belt")

    @property
    def sheet_world(self) -> Sheet:
        return Sheet([0.0, 0.0, self.laser_height_mm], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0], self.fan_angle_deg,
                     "red", self.power_mw, self.thickness_mm, 0.5, self.laser_height_mm, "line")

    @property
    def sheet_plane_cam(self) -> Plane:
        """The true sheet ``n . X = d`` in the camera frame."""
        sh = self.sheet_world
        world = Plane(sh.normal, float(sh.normal @ sh.origin_mm), "world")
        return world.transformed(self.world_from_cam.inverse())

    def footprint_mm(self) -> float:
        """Pixel footprint at the image centre on a plane at the working distance, mm."""
        return pixel_footprint_mm(self.camera, self.working_distance_mm)[0]

    def band_rows(self, max_height_mm: float, margin_px: int = 8) -> tuple[int, int]:
        """Rows where the laser line can appear for heights in [-2, max_height + 2] mm."""
        from laserkit.scan.profiles import row_band

        return row_band(self.camera, self.sheet_plane_cam, self.camera_from_belt,
                        (-2.0, max_height_mm + 2.0), margin_px=margin_px)

    def band_camera(self, rows: tuple[int, int]) -> CameraModel:
        """The camera cropped to rows ``[v0, v1)``: the same rays, ``cy`` shifted by ``v0``."""
        v0, v1 = rows
        return self.camera.with_(height=v1 - v0, cy=self.camera.cy - v0)


@lru_cache(maxsize=256)
def _texture(base: tuple[float, float, float], amplitude: float, scale_mm: float, seed: int) -> Noise:
    """One Noise texture per parameters: its tile is made once and reused by every frame."""
    return Noise(np.asarray(base, np.float32), amplitude, scale_mm, seed=seed)


def _belt(rig: ConveyorRig, travel_mm: float) -> PlanePatch:
    tex = _texture((rig.belt_albedo,) * 3, 0.10, 5.0, 7)
    return PlanePatch(Pose.identity("world", "belt"), None, tex, "belt", texture_origin_mm=(0.0, -travel_mm))


def _box(p: PieceSpec, travel_mm: float) -> Box:
    R = rot_z(p.angle_rad)
    pose = Pose.from_rt(R, [p.center_xy_mm[0], p.center_xy_mm[1] + travel_mm, p.height_mm / 2], "world", p.name)
    tex = _texture(CORK_RGB, 0.15, 3.0, p.texture_seed)
    return Box(pose, (p.length_mm, p.width_mm, p.height_mm), tex, p.name)


def conveyor_scene(rig: ConveyorRig, pieces: Sequence[PieceSpec], travel_mm: float = 0.0, *,
                   camera: CameraModel | None = None, seed: int = 0, y_window_mm: tuple[float, float] | None = None
                   ) -> Scene:
    """The scene at one belt position.

    Parameters
    ----------
    rig : ConveyorRig
    pieces : sequence of PieceSpec
        At frame 0; they are moved by ``travel_mm`` along +y.
    travel_mm : float
        Belt travel since frame 0.
    camera : CameraModel, optional
        Another model of the same camera (e.g. :meth:`ConveyorRig.band_camera`).
    y_window_mm : (float, float), optional
        Keep only pieces whose footprint, moved, overlaps this y range (world frame); the others
        cannot be seen by the rays of a band of rows.
    """
    boxes = []
    for p in pieces:
        if y_window_mm is not None:
            ys = p.corners_xy()[:, 1] + travel_mm
            if ys.max() < y_window_mm[0] or ys.min() > y_window_mm[1]:
                continue
        boxes.append(_box(p, travel_mm))
    cam = SceneCamera("profiler", camera or rig.camera, rig.world_from_cam)
    return Scene((cam,), (_belt(rig, travel_mm), *boxes), (rig.sheet_world,), Lighting(rig.ambient_mw_mm2),
                 rig.sensor, seed)


def _band_y_window(rig: ConveyorRig, cam: CameraModel, max_height_mm: float) -> tuple[float, float]:
    """y range (world) that the band's rays cross between the belt and the tallest piece."""
    uv = np.array([[u, v] for u in (0.0, cam.width / 2, cam.width - 1.0) for v in (0.0, cam.height - 1.0)])
    rays = cam.unproject(uv) @ rig.world_from_cam.R.T
    c = rig.world_from_cam.t_mm
    ys = []
    for z in (0.0, max_height_mm + 2.0):
        t = (z - c[2]) / rays[:, 2]
        ys.extend((c[1] + t * rays[:, 1]).tolist())
    return min(ys) - 2.0, max(ys) + 2.0


def render_scan_frames(rig: ConveyorRig, pieces: Sequence[PieceSpec], travel_mm: Sequence[float], *,
                       seed: int = 0, band: bool = True, on_frame: Any = None) -> NDArray[np.uint8]:
    """Render the frames of a scan.

    Parameters
    ----------
    rig : ConveyorRig
    pieces : sequence of PieceSpec
    travel_mm : sequence of float, shape (F,)
        Belt travel of each frame since frame 0, mm.
    seed : int
        Noise seed; frame k uses ``seed * 100003 + k``.
    band : bool
        Render only the rows where the laser can appear (see the module docstring).
    on_frame : callable(done, total), optional

    Returns
    -------
    ndarray, shape (F, H, W), uint8
    """
    t = np.asarray(travel_mm, np.float64).ravel()
    H, W = rig.camera.height, rig.camera.width
    out = np.empty((t.size, H, W), np.uint8)
    hmax = max([p.height_mm for p in pieces], default=0.0)
    if band:
        rows = rig.band_rows(hmax)
        bcam = rig.band_camera(rows)
        ywin = _band_y_window(rig, bcam, hmax)
        # The empty belt, once: outside the band there is no laser light to see.
        background = render(conveyor_scene(rig, [], 0.0, seed=seed)).image
    for k, tk in enumerate(t):
        fseed = int(seed) * 100003 + k
        if band:
            img = background.copy()
            sc = conveyor_scene(rig, pieces, float(tk), camera=bcam, seed=fseed, y_window_mm=ywin)
            img[rows[0]:rows[1]] = render(sc).image
        else:
            img = render(conveyor_scene(rig, pieces, float(tk), seed=fseed)).image
        out[k] = img
        if on_frame is not None:
            on_frame(k + 1, t.size)
    return out


# ---------------------------------------------------------------------------------- random pieces
def rectangles_overlap(a: NDArray[np.float64], b: NDArray[np.float64], gap_mm: float = 0.0) -> bool:
    """Whether two convex polygons (4, 2) come closer than ``gap_mm`` (separating-axis test)."""
    for poly in (a, b):
        edges = np.roll(poly, -1, axis=0) - poly
        normals = np.column_stack([-edges[:, 1], edges[:, 0]])
        normals /= np.linalg.norm(normals, axis=1, keepdims=True)
        pa, pb = a @ normals.T, b @ normals.T
        if np.any((pa.max(axis=0) + gap_mm <= pb.min(axis=0)) | (pb.max(axis=0) + gap_mm <= pa.min(axis=0))):
            return False
    return True


def _touching(rng: np.random.Generator, other: PieceSpec, new: PieceSpec) -> PieceSpec:
    """``new`` moved along a random direction from ``other``'s centre until it just touches it."""
    ang = rng.uniform(0, 2 * np.pi)
    d = np.array([np.cos(ang), np.sin(ang)])
    c0 = np.asarray(other.center_xy_mm)

    def at(s: float) -> PieceSpec:
        return PieceSpec(tuple(c0 + s * d), new.angle_rad, new.length_mm, new.width_mm, new.height_mm,
                         new.texture_seed, new.name)

    lo, hi = 0.0, 200.0
    for _ in range(40):
        mid = 0.5 * (lo + hi)
        if rectangles_overlap(other.corners_xy(), at(mid).corners_xy()):
            lo = mid
        else:
            hi = mid
    return at(hi)


def random_pieces(
    rng: np.random.Generator | int,
    n: int,
    *,
    x_range_mm: tuple[float, float] = (-70.0, 70.0),
    y_range_mm: tuple[float, float] = (-240.0, -20.0),
    size_range_mm: tuple[float, float] = (20.0, 120.0),
    height_range_mm: tuple[float, float] = (5.0, 40.0),
    min_aspect: float = 1.25,
    touching: int = 1,
    gap_mm: float = 4.0,
    max_tries: int = 2000,
) -> list[PieceSpec]:
    """Random cork slabs: positions, orientations, sizes and heights drawn uniformly.

    The footprints lie inside ``x_range_mm`` x ``y_range_mm`` (belt frame at frame 0), keep
    ``gap_mm`` from each other except ``touching`` of them, which are placed against an earlier
    piece (in contact). Length and width are drawn in ``size_range_mm`` with length >= width *
    ``min_aspect`` (a square's long axis is undefined).

    Raises
    ------
    InputError
        The pieces do not fit (after ``max_tries`` draws).
    """
    g = rng if isinstance(rng, np.random.Generator) else np.random.default_rng(rng)
    lo_s, hi_s = size_range_mm
    out: list[PieceSpec] = []
    n_touch = 0
    tries = 0
    while len(out) < n:
        tries += 1
        if tries > max_tries:
            raise InputError(f"random_pieces: could not place {n} pieces in x {x_range_mm}, y {y_range_mm} "
                             f"after {max_tries} draws")
        L = g.uniform(lo_s * min_aspect, hi_s)
        W = g.uniform(lo_s, L / min_aspect)
        H = g.uniform(*height_range_mm)
        ang = g.uniform(-np.pi / 2, np.pi / 2)
        k = len(out)
        cand = PieceSpec((g.uniform(*x_range_mm), g.uniform(*y_range_mm)), ang, L, W, H, 1000 + k, f"piece{k}")
        if out and n_touch < touching:
            cand = _touching(g, out[int(g.integers(len(out)))], cand)
        corners = cand.corners_xy()
        if (corners[:, 0].min() < x_range_mm[0] or corners[:, 0].max() > x_range_mm[1]
                or corners[:, 1].min() < y_range_mm[0] or corners[:, 1].max() > y_range_mm[1]):
            continue
        is_touch = bool(out) and n_touch < touching
        # No interpenetration (a touching piece may touch within 0.05 mm), the gap kept from the
        # others; a touching piece is near exactly one other piece.
        if any(rectangles_overlap(o.corners_xy(), corners, -0.05 if is_touch else gap_mm) for o in out):
            continue
        if is_touch and sum(rectangles_overlap(o.corners_xy(), corners, gap_mm) for o in out) != 1:
            continue
        out.append(cand)
        if is_touch:
            n_touch += 1
    return out
