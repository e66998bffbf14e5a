"""Scene descriptions for the renderer, in code or YAML.

A scene lives in a ``world`` frame (mm). YAML layout (every key optional unless said)::

    seed: 0
    cameras:                          # at least one
      - name: cam1
        preset: inspect-2592          # or camera: FILE.yaml, or intrinsics: {width, height, fx, fy, cx, cy, dist}
        pose: {position_mm: [0, 0, 0], look_at_mm: [0, 0, 1000], up: [0, -1, 0]}
    surfaces:
      - {type: plane, name: wall, pose: {position_mm: [0, 0, 2000], euler_deg: {seq: xyz, angles: [180, 0, 0]}},
         size_mm: [4000, 3000], albedo: [0.6, 0.6, 0.6], texture: {type: noise, amplitude: 0.1, scale_mm: 30}}
      - {type: box, pose: {...}, size_mm: [60, 30, 10], albedo: 0.5}
      - {type: chessboard, pose: {...}, inner_corners: [9, 6], square_mm: 25, margin_mm: 20}
      - {type: heightfield, pose: {...}, x_mm: [-50, 50], y_mm: [-50, 50], heights_mm: [[...], ...]}
    lasers:
      - {type: beam, name: r1, color: red, origin_mm: [50, -50, 0], direction: [0, 0, 1],
         power_mw: 1, waist_radius_mm: 0.8, divergence_mrad: 0.4}
      - {type: sheet, origin_mm: [...], direction: [...], fan_axis: [...], fan_angle_deg: 60, color: red,
         power_mw: 5, thickness_mm: 0.3, divergence_mrad: 0.5, waist_distance_mm: 300}
    lighting: {ambient_mw_mm2: 0.005, ambient_rgb: [1, 1, 1],
               points: [{position_mm: [...], intensity_mw_sr: 50, rgb: [1, 1, 1], shadows: true}]}
    sensor: {saturation_mw_mm2: 0.02, full_well_e: 10000, read_noise_e: 8, blur_sigma_px: 0.7,
             mono: false, bayer: false, samples_per_pixel: 1, laser_samples: 4}

Poses (``pose:``) take one of: ``matrix: 4x4``; ``position_mm`` with ``look_at_mm`` (and
``up``, default -y so image rows go down); ``position_mm`` with ``rotvec_deg`` or
``euler_deg: {seq, angles}`` (scipy conventions). Surface frames: a plane patch lies in its
local z = 0; a chessboard's frame is OpenCV's board frame (origin at the first inner corner).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from laserkit._fileio import load_yaml_mapping
from laserkit.camera import CameraModel, camera_from_dict, camera_preset, load_camera
from laserkit.errors import InputError
from laserkit.geometry import Pose, matrix_from_euler, matrix_from_rotvec, normalize
from laserkit.sim.lasers import Beam, Laser, Sheet
from laserkit.sim.sensor import Sensor
from laserkit.sim.surfaces import Box, HeightField, PlanePatch, Surface, chessboard_surface
from laserkit.sim.textures import Checker, Constant, Noise, Texture

__all__ = ["SceneCamera", "PointLight", "Lighting", "Scene", "load_scene", "scene_from_dict", "look_at",
           "pose_from_spec"]

WORLD = "world"


@dataclass(frozen=True)
class SceneCamera:
    """A camera placed in the scene: intrinsics and ``world_from_cam``."""

    name: str
    model: CameraModel
    world_from_cam: Pose

    def __post_init__(self) -> None:
        if self.world_from_cam.dst != WORLD:
            raise InputError(f"camera {self.name}: pose must map to 'world', got {self.world_from_cam.name}")

    @property
    def cam_from_world(self) -> Pose:
        return self.world_from_cam.inverse()

    @property
    def center_mm(self) -> NDArray[np.float64]:
        return self.world_from_cam.t_mm


@dataclass(frozen=True)
class PointLight:
    """An isotropic point light (a lamp), for glare and uneven illumination.

    ``intensity_mw_sr``: radiant intensity; irradiance at distance r is I cos(theta) / r^2.
    ``specular`` and ``shininess``: a Phong highlight on every surface (glare on a white board).
    """

    position_mm: NDArray[np.float64]
    intensity_mw_sr: float = 10.0
    rgb: NDArray[np.float32] = field(default_factory=lambda: np.ones(3, np.float32))
    shadows: bool = True
    specular: float = 0.0
    shininess: float = 50.0


@dataclass(frozen=True)
class Lighting:
    """Uniform ambient light plus optional point lights."""

    ambient_mw_mm2: float = 0.005
    ambient_rgb: NDArray[np.float32] = field(default_factory=lambda: np.ones(3, np.float32))
    points: tuple[PointLight, ...] = ()

    def __post_init__(self) -> None:
        if self.ambient_mw_mm2 < 0:
            raise InputError(f"lighting ambient_mw_mm2 must be >= 0, got {self.ambient_mw_mm2}")


@dataclass(frozen=True)
class Scene:
    """Everything the renderer needs."""

    cameras: tuple[SceneCamera, ...]
    surfaces: tuple[Surface, ...] = ()
    lasers: tuple[Laser, ...] = ()
    lighting: Lighting = field(default_factory=Lighting)
    sensor: Sensor = field(default_factory=Sensor)
    seed: int = 0

    def __post_init__(self) -> None:
        if not self.cameras:
            raise InputError("scene: at least one camera is needed")
        names = [c.name for c in self.cameras]
        if len(set(names)) != len(names):
            raise InputError(f"scene: camera names must be unique, got {names}")

    def camera(self, name: str | None = None) -> SceneCamera:
        """The camera called ``name`` (the first one if None)."""
        if name is None:
            return self.cameras[0]
        for c in self.cameras:
            if c.name == name:
                return c
        raise InputError(f"scene has no camera {name!r}; it has {[c.name for c in self.cameras]}")

    def replace(self, **changes: Any) -> Scene:
        """A copy with some fields replaced (lasers moved, seed changed, ...)."""
        kw = {k: getattr(self, k) for k in ("cameras", "surfaces", "lasers", "lighting", "sensor", "seed")}
        kw.update(changes)
        for k in ("cameras", "surfaces", "lasers"):
            kw[k] = tuple(kw[k])
        return Scene(**kw)


def look_at(position_mm: Any, target_mm: Any, up: Any = (0.0, -1.0, 0.0), src: str = "cam") -> Pose:
    """``world_from_<src>`` of a camera (OpenCV optical frame) at ``position_mm`` looking at ``target_mm``.

    ``up`` is the world direction that should appear up in the image (image -y).
    """
    p = np.asarray(position_mm, float).reshape(3)
    z = normalize(np.asarray(target_mm, float).reshape(3) - p, "look_at direction")
    upv = np.asarray(up, float).reshape(3)
    x = np.cross(-upv, z)  # image y = down = -up, x = y cross z (right)
    if np.linalg.norm(x) < 1e-9:
        raise InputError("look_at: 'up' is parallel to the viewing direction")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return Pose.from_rt(np.column_stack([x, y, z]), p, WORLD, src)


# ---------------------------------------------------------------------------------- YAML parsing
def _vec(d: dict[str, Any], key: str, n: int, where: str, default: Any = None) -> NDArray[np.float64]:
    if key not in d:
        if default is None:
            raise InputError(f"{where}: missing key '{key}'")
        return np.asarray(default, float)
    try:
        a = np.asarray(d[key], dtype=float).reshape(-1)
    except (TypeError, ValueError):
        raise InputError(f"{where}: key '{key}' must be a list of {n} numbers, got {d[key]!r}") from None
    if a.shape != (n,) or not np.all(np.isfinite(a)):
        raise InputError(f"{where}: key '{key}' must be {n} finite numbers, got {d[key]!r}")
    return a


def _num(d: dict[str, Any], key: str, where: str, default: float | None = None) -> float:
    if key not in d:
        if default is None:
            raise InputError(f"{where}: missing key '{key}'")
        return float(default)
    v = d[key]
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
        raise InputError(f"{where}: key '{key}' must be a finite number, got {v!r}")
    return float(v)


def pose_from_spec(spec: Any, src: str, where: str) -> Pose:
    """``world_from_<src>`` from a pose mapping (see the module docstring)."""
    if not isinstance(spec, dict):
        raise InputError(f"{where}: 'pose' must be a mapping, got {type(spec).__name__}")
    if "matrix" in spec:
        return Pose.from_list(spec["matrix"], WORLD, src, name=f"{where}: pose.matrix")
    pos = _vec(spec, "position_mm", 3, f"{where}: pose", default=[0, 0, 0])
    if "look_at_mm" in spec:
        target = _vec(spec, "look_at_mm", 3, f"{where}: pose")
        up = _vec(spec, "up", 3, f"{where}: pose", default=[0, -1, 0])
        return look_at(pos, target, up, src)
    if "rotvec_deg" in spec:
        R = matrix_from_rotvec(np.radians(_vec(spec, "rotvec_deg", 3, f"{where}: pose")))
    elif "euler_deg" in spec:
        e = spec["euler_deg"]
        if not isinstance(e, dict) or "seq" not in e or "angles" not in e:
            raise InputError(f"{where}: pose.euler_deg must be {{seq: 'xyz', angles: [a, b, c]}}")
        R = matrix_from_euler(str(e["seq"]), np.radians(np.asarray(e["angles"], float)))
    else:
        R = np.eye(3)
    return Pose.from_rt(R, pos, WORLD, src)


def _texture(spec: dict[str, Any], where: str, seed: int) -> Texture:
    albedo = spec.get("albedo", 0.7)
    tex = spec.get("texture")
    if tex is None:
        return Constant(np.asarray(albedo, np.float32))
    if not isinstance(tex, dict) or "type" not in tex:
        raise InputError(f"{where}: 'texture' must be a mapping with a 'type'")
    kind = tex["type"]
    if kind == "noise":
        return Noise(np.asarray(albedo, np.float32), _num(tex, "amplitude", where, 0.1),
                     _num(tex, "scale_mm", where, 20.0), int(tex.get("octaves", 3)), int(tex.get("seed", seed)))
    if kind == "checker":
        sq = tex.get("squares", [8, 8])
        return Checker((int(sq[0]), int(sq[1])), _num(tex, "square_mm", where, 25.0))
    raise InputError(f"{where}: unknown texture type {kind!r} (noise, checker)")


def _surface(spec: dict[str, Any], i: int, seed: int) -> Surface:
    where = f"surfaces[{i}]"
    if not isinstance(spec, dict) or "type" not in spec:
        raise InputError(f"{where}: must be a mapping with a 'type' (plane, box, chessboard, heightfield)")
    kind = spec["type"]
    name = str(spec.get("name", f"{kind}{i}"))
    where = f"surfaces[{i}] ({name})"
    pose = pose_from_spec(spec.get("pose", {}), name, where)
    if kind == "plane":
        size = spec.get("size_mm")
        size_t = None if size is None else tuple(_vec(spec, "size_mm", 2, where))
        return PlanePatch(pose, size_t, _texture(spec, where, seed + i), name)
    if kind == "box":
        return Box(pose, tuple(_vec(spec, "size_mm", 3, where)), _texture(spec, where, seed + i), name)
    if kind == "chessboard":
        ic = spec.get("inner_corners")
        if not (isinstance(ic, list) and len(ic) == 2):
            raise InputError(f"{where}: 'inner_corners' must be [columns, rows]")
        return chessboard_surface(pose, (int(ic[0]), int(ic[1])), _num(spec, "square_mm", where),
                                  _num(spec, "margin_mm", where, 20.0), name)
    if kind == "heightfield":
        h = spec.get("heights_mm")
        if h is None:
            raise InputError(f"{where}: missing key 'heights_mm'")
        if isinstance(h, str):
            try:
                h = np.load(h)
            except OSError as exc:
                raise InputError(f"{where}: cannot load heights_mm file {h!r}: {exc}") from None
        return HeightField(pose, tuple(_vec(spec, "x_mm", 2, where)), tuple(_vec(spec, "y_mm", 2, where)),
                           np.asarray(h, float), _texture(spec, where, seed + i), name)
    raise InputError(f"{where}: unknown surface type {kind!r} (plane, box, chessboard, heightfield)")


def _wavelength(spec: dict[str, Any]) -> float | str:
    if "wavelength_nm" in spec:
        return float(spec["wavelength_nm"])
    return str(spec.get("color", "red"))


def _laser(spec: dict[str, Any], i: int) -> Laser:
    where = f"lasers[{i}]"
    if not isinstance(spec, dict) or "type" not in spec:
        raise InputError(f"{where}: must be a mapping with a 'type' (beam, sheet)")
    kind = spec["type"]
    name = str(spec.get("name", f"{kind}{i}"))
    where = f"lasers[{i}] ({name})"
    if kind == "beam":
        return Beam(_vec(spec, "origin_mm", 3, where), _vec(spec, "direction", 3, where), _wavelength(spec),
                    _num(spec, "power_mw", where, 1.0), _num(spec, "waist_radius_mm", where, 1.0),
                    _num(spec, "divergence_mrad", where, 0.5), _num(spec, "waist_distance_mm", where, 0.0), name)
    if kind == "sheet":
        return Sheet(_vec(spec, "origin_mm", 3, where), _vec(spec, "direction", 3, where),
                     _vec(spec, "fan_axis", 3, where), _num(spec, "fan_angle_deg", where, 60.0), _wavelength(spec),
                     _num(spec, "power_mw", where, 5.0), _num(spec, "thickness_mm", where, 0.3),
                     _num(spec, "divergence_mrad", where, 0.5), _num(spec, "waist_distance_mm", where, 300.0), name)
    raise InputError(f"{where}: unknown laser type {kind!r} (beam, sheet)")


def _camera(spec: dict[str, Any], i: int, base: Path) -> SceneCamera:
    where = f"cameras[{i}]"
    if not isinstance(spec, dict):
        raise InputError(f"{where}: must be a mapping")
    name = str(spec.get("name", f"cam{i + 1}"))
    if "preset" in spec:
        model = camera_preset(str(spec["preset"])).with_(name=name)
    elif "camera" in spec:
        path = Path(spec["camera"])
        model = load_camera(path if path.is_absolute() else base / path)
    elif "intrinsics" in spec:
        d = spec["intrinsics"]
        if not isinstance(d, dict):
            raise InputError(f"{where}: 'intrinsics' must be a mapping")
        try:
            model = CameraModel(int(d["width"]), int(d["height"]), float(d["fx"]), float(d["fy"]),
                                float(d["cx"]), float(d["cy"]), np.asarray(d.get("dist", [0] * 5), float), name)
        except KeyError as exc:
            raise InputError(f"{where}: intrinsics: missing key {exc}") from None
    elif "camera_info" in spec:
        model = camera_from_dict(spec["camera_info"], where)
    else:
        raise InputError(f"{where}: give one of 'preset', 'camera' (file), 'intrinsics'")
    return SceneCamera(name, model, pose_from_spec(spec.get("pose", {}), name, where))


def _lighting(spec: Any) -> Lighting:
    if spec is None:
        return Lighting()
    if not isinstance(spec, dict):
        raise InputError("lighting: must be a mapping")
    pts = []
    for j, p in enumerate(spec.get("points", []) or []):
        where = f"lighting.points[{j}]"
        pts.append(PointLight(_vec(p, "position_mm", 3, where), _num(p, "intensity_mw_sr", where, 10.0),
                              _vec(p, "rgb", 3, where, [1, 1, 1]).astype(np.float32), bool(p.get("shadows", True)),
                              _num(p, "specular", where, 0.0), _num(p, "shininess", where, 50.0)))
    return Lighting(_num(spec, "ambient_mw_mm2", "lighting", 0.005),
                    _vec(spec, "ambient_rgb", 3, "lighting", [1, 1, 1]).astype(np.float32), tuple(pts))


def _sensor(spec: Any) -> Sensor:
    if spec is None:
        return Sensor()
    if not isinstance(spec, dict):
        raise InputError("sensor: must be a mapping")
    known = set(Sensor.__dataclass_fields__)
    unknown = set(spec) - known
    if unknown:
        raise InputError(f"sensor: unknown key(s) {sorted(unknown)}; known: {sorted(known)}")
    return Sensor(**spec)


def scene_from_dict(data: dict[str, Any], source: str = "scene", base_dir: str | Path = ".") -> Scene:
    """Build a :class:`Scene` from a mapping (the YAML layout of the module docstring)."""
    try:
        seed = int(data.get("seed", 0))
        cams = data.get("cameras")
        if not isinstance(cams, list) or not cams:
            raise InputError("missing key 'cameras' (a non-empty list)")
        base = Path(base_dir)
        cameras = tuple(_camera(c, i, base) for i, c in enumerate(cams))
        surfaces = tuple(_surface(s, i, seed) for i, s in enumerate(data.get("surfaces", []) or []))
        lasers = tuple(_laser(s, i) for i, s in enumerate(data.get("lasers", []) or []))
        return Scene(cameras, surfaces, lasers, _lighting(data.get("lighting")), _sensor(data.get("sensor")), seed)
    except InputError as exc:
        raise InputError(f"{source}: {exc}") from None
    except TypeError as exc:
        raise InputError(f"{source}: {exc}") from None


def load_scene(path: str | os.PathLike[str]) -> Scene:
    """Load a scene YAML file (relative camera files are resolved next to it)."""
    p = Path(path)
    return scene_from_dict(load_yaml_mapping(p, "scene file"), str(p), p.parent)
