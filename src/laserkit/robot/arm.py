"""The tracking arm: a DH chain with a laser beam on its tool, as a preset and as a YAML file.

The published arm (three Dynamixel MX-64 servos; modified/Craig DH, lengths mm, angles deg):

====  ===========  =======  =====  ==============
i     alpha_{i-1}  a_{i-1}  d_i    theta_i
====  ===========  =======  =====  ==============
1     0            0        100    theta_0
2     -90          50       0      theta_1 - 90
3     0            100      0      theta_2 + 180
tool  90           0        68     0
====  ===========  =======  =====  ==============

The laser lies on the tool z axis, leaving the tool origin. Joint 1 (``theta_1``, the shoulder) is
the free joint of pointing. Arm YAML (angles in degrees in the file)::

    name: track-arm
    convention: modified            # or standard
    joints:                         # base to tip; alpha/a are alpha_{i-1}/a_{i-1} when modified
      - {name: theta0, alpha_deg: 0, a_mm: 0, d_mm: 100, offset_deg: 0, direction: 1, limits_deg: [-150, 150]}
      - {name: theta1, alpha_deg: -90, a_mm: 50, d_mm: 0, offset_deg: -90, direction: 1, limits_deg: [-90, 90]}
      - {name: theta2, alpha_deg: 0, a_mm: 100, d_mm: 0, offset_deg: 180, direction: 1, limits_deg: [-150, 60]}
    tool: {alpha_deg: 90, a_mm: 0, d_mm: 68, theta_deg: 0}   # a fixed DH row, or {matrix: 4x4 (mm)}
    beam: {origin_mm: [0, 0, 0], direction: [0, 0, 1]}      # tool frame
    free_joint: 1

``offset_deg``, ``direction`` (+1/-1), ``limits_deg``, ``tool``, ``beam`` and ``free_joint`` are
optional. The DH angle of joint i is ``direction * q_i + offset``.

Default joint limits (assumptions, not published; edit them in the YAML for the real arm): an
MX-64 turns 0-360 deg in joint mode, but brackets and cables allow less.

* ``theta0`` (yaw) +-150 deg about the home position (cable wrap).
* ``theta1`` (shoulder) +-90 deg: link 2 stays above the shoulder's horizontal plane.
* ``theta2`` (elbow) -150 .. +60 deg: at +90 deg the 68 mm forearm would fold back onto link 2
  (the beam points back at the shoulder); 30 deg of clearance is kept. At -90 deg the forearm
  continues link 2 straight; -150 deg keeps the servo's usual +-150 deg span about home.
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from laserkit._fileio import atomic_write_text, dump_yaml, load_yaml_mapping
from laserkit.errors import InputError
from laserkit.geometry import Pose
from laserkit.robot.dh import DHChain, DHJoint, dh_matrix
from laserkit.robot.pointing import Beam, PointingSolution, Policy, beam_in_base, beam_miss, point_beam

__all__ = [
    "Arm",
    "published_arm",
    "PUBLISHED_TABLE",
    "DEFAULT_LIMITS_DEG",
    "arm_from_dict",
    "arm_to_dict",
    "load_arm",
    "save_arm",
]

#: (alpha_{i-1} deg, a_{i-1} mm, d_i mm, theta offset deg) of the published arm; the last row is the tool.
PUBLISHED_TABLE = ((0.0, 0.0, 100.0, 0.0), (-90.0, 50.0, 0.0, -90.0), (0.0, 100.0, 0.0, 180.0), (90.0, 0.0, 68.0, 0.0))
#: Assumed joint limits of the MX-64 arm, deg (see the module docstring).
DEFAULT_LIMITS_DEG = ((-150.0, 150.0), (-90.0, 90.0), (-150.0, 60.0))


@dataclass(frozen=True)
class Arm:
    """A chain whose tool carries a beam.

    Parameters
    ----------
    chain : DHChain
    beam : Beam
        In the tool frame.
    name : str
    free_joint : int
        The joint a caller may fix when pointing (``theta1`` of the published arm).
    """

    chain: DHChain
    beam: Beam = field(default_factory=Beam)
    name: str = "arm"
    free_joint: int = 1

    def __post_init__(self) -> None:
        if not isinstance(self.chain, DHChain):
            raise InputError(f"Arm chain: expected a DHChain, got {type(self.chain).__name__}")
        if not isinstance(self.beam, Beam):
            raise InputError(f"Arm beam: expected a Beam, got {type(self.beam).__name__}")
        fj = self.free_joint
        if isinstance(fj, bool) or not isinstance(fj, (int, np.integer)) or not 0 <= fj < self.chain.n_joints:
            raise InputError(f"Arm free_joint: expected an index in 0..{self.chain.n_joints - 1}, got {fj!r}")

    @property
    def n_joints(self) -> int:
        return self.chain.n_joints

    def base_from_tool(self, q: ArrayLike) -> Pose:
        """``base_from_tool`` of the posture ``q`` (shape (n,), rad)."""
        return self.chain.base_from_tool(q)

    def beam_in_base(self, q: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Beam origin (mm) and unit direction in the base frame, each shape (3,) or (N, 3)."""
        return beam_in_base(self.chain, q, self.beam)

    def residual_mm(self, q: ArrayLike, target_base_mm: ArrayLike) -> NDArray[np.float64]:
        """Distance from the target(s) to the beam line of posture(s) ``q``, mm (see :func:`beam_miss`)."""
        return beam_miss(self.chain, q, target_base_mm, self.beam)[0]

    def aim(
        self,
        target_base_mm: ArrayLike,
        *,
        free_value_rad: float | None = None,
        current_rad: ArrayLike | None = None,
        policy: Policy | None = None,
        **kwargs: Any,
    ) -> PointingSolution:
        """Point the beam at a target (base frame, mm).

        The policy defaults to ``"fixed"`` when ``free_value_rad`` is given (the free joint held
        there), else ``"nearest"`` when ``current_rad`` is given, else ``"max_margin"``. Other keyword
        arguments go to :func:`~laserkit.robot.pointing.point_beam`.
        """
        if policy is None:
            policy = "fixed" if free_value_rad is not None else "nearest" if current_rad is not None else "max_margin"
        return point_beam(self.chain, target_base_mm, self.beam, policy=policy, free_joint=self.free_joint,
                          free_value_rad=free_value_rad, current_rad=current_rad, **kwargs)


def published_arm(limits_deg: ArrayLike | None = None) -> Arm:
    """The published 3-axis tracking arm (module docstring), with :data:`DEFAULT_LIMITS_DEG` unless given.

    Parameters
    ----------
    limits_deg : array_like, shape (3, 2), optional
        ``(lower_deg, upper_deg)`` per joint.
    """
    lim = np.asarray(DEFAULT_LIMITS_DEG if limits_deg is None else limits_deg, dtype=np.float64)
    if lim.shape != (3, 2):
        raise InputError(f"limits_deg: expected shape (3, 2), got {lim.shape}")
    joints = tuple(
        DHJoint(math.radians(al), a, d, math.radians(off), 1, math.radians(lo), math.radians(hi), f"theta{i}")
        for i, ((al, a, d, off), (lo, hi)) in enumerate(zip(PUBLISHED_TABLE[:3], lim, strict=True))
    )
    al, a, d, off = PUBLISHED_TABLE[3]
    tool = dh_matrix(math.radians(al), a, math.radians(off), d, "modified")
    return Arm(DHChain(joints, "modified", tool), Beam(), "track-arm", 1)


# ---------------------------------------------------------------------------------------- YAML
_JOINT_KEYS = {"name", "alpha_deg", "a_mm", "d_mm", "offset_deg", "direction", "limits_deg"}
_TOP_KEYS = {"name", "convention", "joints", "tool", "beam", "free_joint"}


def _num(v: Any, where: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)):
        raise InputError(f"{where}: expected a number, got {v!r}")
    f = float(v)
    if not math.isfinite(f):
        raise InputError(f"{where}: not finite ({f})")
    return f


def _vec(v: Any, n: int, where: str) -> NDArray[np.float64]:
    if not isinstance(v, (list, tuple)) or len(v) != n:
        raise InputError(f"{where}: expected a list of {n} numbers, got {v!r}")
    return np.array([_num(x, f"{where}[{i}]") for i, x in enumerate(v)])


def _unknown(d: dict[str, Any], allowed: set[str], where: str) -> None:
    extra = sorted(set(d) - allowed)
    if extra:
        raise InputError(f"{where}: unknown key(s) {extra}; allowed: {sorted(allowed)}")


def arm_from_dict(data: dict[str, Any], source: str = "arm") -> Arm:
    """Build an :class:`Arm` from an arm mapping (module docstring), naming ``source`` in errors."""
    if not isinstance(data, dict):
        raise InputError(f"{source}: expected a mapping, got {type(data).__name__}")
    _unknown(data, _TOP_KEYS, source)
    convention = data.get("convention", "modified")
    if convention not in ("modified", "standard"):
        raise InputError(f"{source}: key 'convention': expected 'modified' or 'standard', got {convention!r}")
    rows = data.get("joints")
    if not isinstance(rows, list) or not rows:
        raise InputError(f"{source}: key 'joints' must be a non-empty list of joint mappings")
    joints = []
    for i, row in enumerate(rows):
        where = f"{source}: joints[{i}]"
        if not isinstance(row, dict):
            raise InputError(f"{where}: expected a mapping, got {type(row).__name__}")
        _unknown(row, _JOINT_KEYS, where)
        for key in ("alpha_deg", "a_mm", "d_mm"):
            if key not in row:
                raise InputError(f"{where}: missing key '{key}'")
        lim = _vec(row.get("limits_deg", [-180.0, 180.0]), 2, f"{where}.limits_deg")
        direction = row.get("direction", 1)
        if direction not in (1, -1) or isinstance(direction, bool):
            raise InputError(f"{where}.direction: expected 1 or -1, got {direction!r}")
        name = row.get("name", f"q{i}")
        if not isinstance(name, str) or not name:
            raise InputError(f"{where}.name: expected a non-empty string, got {name!r}")
        try:
            joints.append(DHJoint(
                math.radians(_num(row["alpha_deg"], f"{where}.alpha_deg")),
                _num(row["a_mm"], f"{where}.a_mm"),
                _num(row["d_mm"], f"{where}.d_mm"),
                math.radians(_num(row.get("offset_deg", 0.0), f"{where}.offset_deg")),
                int(direction), math.radians(lim[0]), math.radians(lim[1]), name,
            ))
        except InputError as exc:
            raise InputError(f"{where}: {exc}") from None
    tool = _tool_from_dict(data.get("tool"), convention, len(joints), f"{source}: key 'tool'")
    chain = DHChain(tuple(joints), convention, tool)
    beam_d = data.get("beam", {"origin_mm": [0.0, 0.0, 0.0], "direction": [0.0, 0.0, 1.0]})
    if not isinstance(beam_d, dict):
        raise InputError(f"{source}: key 'beam' must be a mapping with origin_mm and direction")
    _unknown(beam_d, {"origin_mm", "direction"}, f"{source}: key 'beam'")
    try:
        beam = Beam(_vec(beam_d.get("origin_mm", [0.0, 0.0, 0.0]), 3, f"{source}: beam.origin_mm"),
                    _vec(beam_d.get("direction", [0.0, 0.0, 1.0]), 3, f"{source}: beam.direction"))
    except InputError as exc:
        raise InputError(f"{source}: {exc}") from None
    name = data.get("name", "arm")
    if not isinstance(name, str):
        raise InputError(f"{source}: key 'name' must be a string, got {name!r}")
    free = data.get("free_joint", 1 if len(joints) > 1 else 0)
    try:
        return Arm(chain, beam, name, free)
    except InputError as exc:
        raise InputError(f"{source}: {exc}") from None


def _tool_from_dict(t: Any, convention: str, n: int, where: str) -> NDArray[np.float64]:
    if t is None:
        return np.eye(4)
    if not isinstance(t, dict):
        raise InputError(f"{where}: expected a DH row mapping or {{matrix: 4x4}}, got {type(t).__name__}")
    if "matrix" in t:
        _unknown(t, {"matrix"}, where)
        m = t["matrix"]
        if not isinstance(m, list) or len(m) != 4:
            raise InputError(f"{where}.matrix: expected 4 rows of 4 numbers")
        rows = np.array([_vec(r, 4, f"{where}.matrix[{i}]") for i, r in enumerate(m)])
        Pose.from_list(rows, f"link{n}", "tool", name=f"{where}.matrix")  # validates the rotation
        return rows
    _unknown(t, {"alpha_deg", "a_mm", "d_mm", "theta_deg"}, where)
    vals = {k: _num(t.get(k, 0.0), f"{where}.{k}") for k in ("alpha_deg", "a_mm", "d_mm", "theta_deg")}
    return dh_matrix(math.radians(vals["alpha_deg"]), vals["a_mm"], math.radians(vals["theta_deg"]), vals["d_mm"],
                     convention)  # type: ignore[arg-type]


def _tool_as_row(m: NDArray[np.float64], convention: str) -> dict[str, float] | None:
    """The DH row reproducing ``m`` in ``convention``, or None when ``m`` is not a single DH row."""
    R, t = m[:3, :3], m[:3, 3]
    if convention == "modified":  # R = Rx(alpha) Rz(theta), t = (a, -sin(alpha) d, cos(alpha) d)
        theta, alpha = math.atan2(-R[0, 1], R[0, 0]), math.atan2(-R[1, 2], R[2, 2])
        a, d = t[0], -math.sin(alpha) * t[1] + math.cos(alpha) * t[2]
    else:  # R = Rz(theta) Rx(alpha), t = (a cos(theta), a sin(theta), d)
        theta, alpha = math.atan2(R[1, 0], R[0, 0]), math.atan2(R[2, 1], R[2, 2])
        a, d = math.cos(theta) * t[0] + math.sin(theta) * t[1], t[2]
    if not np.allclose(dh_matrix(alpha, a, theta, d, convention), m, atol=1e-9):  # type: ignore[arg-type]
        return None
    return {"alpha_deg": _clean(math.degrees(alpha)), "a_mm": _clean(a), "d_mm": _clean(d),
            "theta_deg": _clean(math.degrees(theta))}


def _clean(x: float) -> float:
    """Round away float noise (1e-10) so saved files read like the table they came from."""
    r = round(float(x), 10)
    return 0.0 if r == 0 else r


def arm_to_dict(arm: Arm) -> dict[str, Any]:
    """The arm mapping of :func:`arm_from_dict` (degrees in the file)."""
    c = arm.chain
    joints = [
        {"name": j.name, "alpha_deg": _clean(math.degrees(j.alpha_rad)), "a_mm": _clean(j.a_mm),
         "d_mm": _clean(j.d_mm), "offset_deg": _clean(math.degrees(j.offset_rad)), "direction": j.direction,
         "limits_deg": [_clean(math.degrees(j.lower_rad)), _clean(math.degrees(j.upper_rad))]}
        for j in c.joints
    ]
    m = c.tool.matrix
    row = _tool_as_row(m, c.convention)
    tool: dict[str, Any] = row if row is not None else {"matrix": [[float(v) for v in r] for r in m]}
    return {"name": arm.name, "convention": c.convention, "joints": joints, "tool": tool,
            "beam": arm.beam.to_dict(), "free_joint": int(arm.free_joint)}


def load_arm(path: str | os.PathLike[str]) -> Arm:
    """Read an arm YAML file (module docstring).

    Raises
    ------
    InputError
        Naming the file and key: missing, not YAML, unknown key, bad value.
    """
    return arm_from_dict(load_yaml_mapping(path, "arm file"), str(path))


def save_arm(arm: Arm, path: str | os.PathLike[str]) -> Path:
    """Write ``arm`` as YAML (atomically); returns the path."""
    return atomic_write_text(path, dump_yaml(arm_to_dict(arm)))
