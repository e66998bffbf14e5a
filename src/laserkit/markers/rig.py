"""Beam rigs: laser pointers fixed to a camera, in that camera's optical frame.

YAML (DESIGN.md)::

    beams:
      - {name: r1, color: red, origin_mm: [50, -50, 0], direction: [0, 0, 1]}
      - ...

``direction`` is normalised on load. Any number (>= 3) of beams in any geometry. A calibrated
rig may give each beam ``direction_std_deg`` and ``origin_std_mm`` (its calibration
uncertainty, per axis across the beam).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from laserkit._fileio import atomic_write_text, dump_yaml, load_yaml_mapping
from laserkit.errors import InputError
from laserkit.geometry import as_vector

__all__ = ["Beam", "BeamRig", "load_rig", "save_rig", "rig_from_dict", "subject_rig", "objective_rig",
           "RIG_PRESETS", "rig_preset"]

COLORS = ("red", "green")


@dataclass(frozen=True)
class Beam:
    """A laser beam ``X(t) = origin_mm + t * direction`` (t > 0), in its camera's frame.

    ``direction_std_rad`` and ``origin_std_mm`` are the beam's calibration uncertainty (per
    axis across the beam; 0 for a design rig): the estimators add the resulting spread of the
    spot, ``sqrt(origin_std^2 + (t direction_std)^2)`` mm at range t, to the spot noise.
    """

    name: str
    color: str
    origin_mm: NDArray[np.float64]
    direction: NDArray[np.float64]
    direction_std_rad: float = 0.0
    origin_std_mm: float = 0.0

    def __post_init__(self) -> None:
        if not isinstance(self.name, str) or not self.name:
            raise InputError(f"beam name must be a non-empty string, got {self.name!r}")
        if self.color not in COLORS:
            raise InputError(f"beam {self.name}: color must be one of {COLORS}, got {self.color!r}")
        o = as_vector(self.origin_mm, 3, f"beam {self.name} origin_mm").copy()
        d = as_vector(self.direction, 3, f"beam {self.name} direction").copy()
        nd = float(np.linalg.norm(d))
        if nd < 1e-12:
            raise InputError(f"beam {self.name}: direction is a zero vector")
        d /= nd
        o.setflags(write=False)
        d.setflags(write=False)
        object.__setattr__(self, "origin_mm", o)
        object.__setattr__(self, "direction", d)
        for key in ("direction_std_rad", "origin_std_mm"):
            v = float(getattr(self, key))
            if not np.isfinite(v) or v < 0:
                raise InputError(f"beam {self.name}: {key} must be a finite number >= 0, got {v}")
            object.__setattr__(self, key, v)

    def lateral_std_mm(self, t_mm: NDArray | float) -> NDArray | float:
        """Calibration spread of the spot across the beam at range ``t_mm`` (per axis), mm."""
        return np.sqrt(self.origin_std_mm**2 + (np.asarray(t_mm) * self.direction_std_rad) ** 2)

    def to_dict(self) -> dict[str, Any]:
        d: dict[str, Any] = {"name": self.name, "color": self.color, "origin_mm": [float(v) for v in self.origin_mm],
                             "direction": [float(v) for v in self.direction]}
        if self.direction_std_rad or self.origin_std_mm:
            d["direction_std_deg"] = float(np.degrees(self.direction_std_rad))
            d["origin_std_mm"] = self.origin_std_mm
        return d


@dataclass(frozen=True)
class BeamRig:
    """The beams of one camera.

    Attributes
    ----------
    beams : tuple of Beam
        At least 3, unique names.
    frame : str
        The carrying camera's frame name (informational).
    """

    beams: tuple[Beam, ...]
    frame: str = "cam"

    def __post_init__(self) -> None:
        beams = tuple(self.beams)
        if len(beams) < 3:
            raise InputError(f"a beam rig needs at least 3 beams, got {len(beams)}")
        names = [b.name for b in beams]
        if len(set(names)) != len(names):
            raise InputError(f"beam names must be unique, got {names}")
        object.__setattr__(self, "beams", beams)

    def __len__(self) -> int:
        return len(self.beams)

    @property
    def names(self) -> list[str]:
        return [b.name for b in self.beams]

    @property
    def origins(self) -> NDArray[np.float64]:
        """(M, 3) mm."""
        return np.array([b.origin_mm for b in self.beams])

    @property
    def directions(self) -> NDArray[np.float64]:
        """(M, 3) unit."""
        return np.array([b.direction for b in self.beams])

    @property
    def colors(self) -> list[str]:
        return [b.color for b in self.beams]

    def lateral_std_mm(self, t_mm: NDArray) -> NDArray[np.float64]:
        """Calibration spread (M,) mm of each beam's spot at ranges ``t_mm`` (M,)."""
        return np.array([b.lateral_std_mm(t) for b, t in zip(self.beams, np.broadcast_to(t_mm, (len(self),)),
                                                             strict=True)], float)

    def beam(self, name: str) -> Beam:
        for b in self.beams:
            if b.name == name:
                return b
        raise InputError(f"rig has no beam {name!r}; it has {self.names}")

    def subset(self, names: list[str]) -> BeamRig:
        return BeamRig(tuple(self.beam(n) for n in names), self.frame)

    def max_divergence_rad(self) -> float:
        """Largest angle between any two beam directions."""
        d = self.directions
        c = np.clip(d @ d.T, -1.0, 1.0)
        return float(np.arccos(c.min()))

    def to_dict(self) -> dict[str, Any]:
        return {"beams": [b.to_dict() for b in self.beams]}


def rig_from_dict(data: dict[str, Any], source: str = "rig", frame: str = "cam") -> BeamRig:
    """Build a rig from its YAML mapping, naming ``source`` and the key in errors."""
    beams = data.get("beams") if isinstance(data, dict) else None
    if not isinstance(beams, list):
        raise InputError(f"{source}: missing key 'beams' (a list of {{name, color, origin_mm, direction}})")
    out = []
    for i, b in enumerate(beams):
        where = f"{source}: beams[{i}]"
        if not isinstance(b, dict):
            raise InputError(f"{where}: must be a mapping")
        for key in ("name", "color", "origin_mm", "direction"):
            if key not in b:
                raise InputError(f"{where}: missing key '{key}'")
        try:
            ds = b.get("direction_std_deg", 0.0)
            os_ = b.get("origin_std_mm", 0.0)
            if isinstance(ds, bool) or not isinstance(ds, (int, float)) or isinstance(os_, bool) or not isinstance(
                    os_, (int, float)):
                raise InputError("direction_std_deg and origin_std_mm must be numbers")
            out.append(Beam(str(b["name"]), str(b["color"]), b["origin_mm"], b["direction"], float(np.radians(ds)),
                            float(os_)))
        except InputError as exc:
            raise InputError(f"{where}: {exc}") from None
    try:
        return BeamRig(tuple(out), frame)
    except InputError as exc:
        raise InputError(f"{source}: {exc}") from None


def load_rig(path: str | os.PathLike[str], frame: str = "cam") -> BeamRig:
    """Load a beam-rig YAML file."""
    return rig_from_dict(load_yaml_mapping(path, "beam rig file"), str(Path(path)), frame)


def save_rig(rig: BeamRig, path: str | os.PathLike[str], extra: dict[str, Any] | None = None) -> Path:
    """Write a rig as YAML (atomically); ``extra`` keys are appended (calibration statistics)."""
    data = rig.to_dict()
    if extra:
        data.update(extra)
    return atomic_write_text(path, dump_yaml(data))


def _tilt(deg_x: float, deg_y: float) -> NDArray[np.float64]:
    """Unit direction tilted from +z by deg_x toward +x and deg_y toward +y."""
    d = np.array([np.tan(np.radians(deg_x)), np.tan(np.radians(deg_y)), 1.0])
    return d / np.linalg.norm(d)


def subject_rig(spacing_mm: float = 100.0, color: str = "red", frame: str = "cam1") -> BeamRig:
    """Camera 1's published rig: 3 beams parallel to the optical axis in the first, second and
    fourth image quadrants (x right, y down: Q1 = (+x, -y), Q2 = (-x, -y), Q4 = (+x, +y)), at
    the corners of a square of side ``spacing_mm`` centred on the axis."""
    h = spacing_mm / 2.0
    z = np.array([0.0, 0.0, 1.0])
    return BeamRig((Beam("s1", color, [h, -h, 0.0], z), Beam("s2", color, [-h, -h, 0.0], z),
                    Beam("s4", color, [h, h, 0.0], z)), frame)


def objective_rig(spacing_mm: float = 80.0, tilt_deg: tuple[float, float] = (10.0, 20.0),
                  parallel_color: str = "green", tilted_color: str = "red", frame: str = "cam2") -> BeamRig:
    """Camera 2's published rig: 3 beams parallel to the optical axis in quadrants 1, 2 and 4 of
    a square of side ``spacing_mm`` (a virtual fourth in quadrant 3 completes the rectangle
    whose diagonals meet on the axis), and 2 beams tilted at different angles (from the third
    quadrant corner toward +x, and from the axis toward +y) whose spots move with distance.

    The geometry beyond what is published (spacing, tilt angles, where the tilted beams start,
    colours) is our choice; ``laserkit rig design`` shows how it sets the accuracy.
    """
    h = spacing_mm / 2.0
    z = np.array([0.0, 0.0, 1.0])
    return BeamRig((
        Beam("o1", parallel_color, [h, -h, 0.0], z),
        Beam("o2", parallel_color, [-h, -h, 0.0], z),
        Beam("o4", parallel_color, [h, h, 0.0], z),
        Beam("t1", tilted_color, [-h, h, 0.0], _tilt(tilt_deg[0], 0.0)),
        Beam("t2", tilted_color, [0.0, 0.0, 0.0], _tilt(0.0, tilt_deg[1])),
    ), frame)


RIG_PRESETS = {"subject": subject_rig, "objective": objective_rig}


def rig_preset(name: str) -> BeamRig:
    """A preset rig by name (``subject``: camera 1's 3 parallel beams; ``objective``: camera 2's 5)."""
    try:
        return RIG_PRESETS[name]()
    except KeyError:
        raise InputError(f"unknown rig preset {name!r}; choose from {sorted(RIG_PRESETS)}") from None
