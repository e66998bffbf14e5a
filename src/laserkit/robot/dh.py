"""Serial chains of revolute joints described by Denavit-Hartenberg parameters.

Two conventions are supported (``convention=``):

``"modified"`` (Craig)
    Row ``i`` holds ``(alpha_{i-1}, a_{i-1}, d_i, theta_i)`` and
    ``link{i-1}_from_link{i} = RotX(alpha_{i-1}) TransX(a_{i-1}) RotZ(theta_i) TransZ(d_i)``.
    Joint ``i`` turns about the z axis of frame ``i``.
``"standard"`` (classic DH)
    Row ``i`` holds ``(theta_i, d_i, a_i, alpha_i)`` and
    ``link{i-1}_from_link{i} = RotZ(theta_i) TransZ(d_i) TransX(a_i) RotX(alpha_i)``.
    Joint ``i`` turns about the z axis of frame ``i - 1``.

The DH angle of joint ``i`` is ``theta_i = direction_i * q_i + offset_i`` where ``q`` is the joint
vector (what a servo is commanded to, radians). Frames are named ``base`` (frame 0), ``link1`` ..
``link{n}`` and ``tool``; ``tool`` is fixed to ``link{n}`` by a constant transform
(``link{n}_from_tool``). All lengths are mm, all angles radians.

The elementary transforms are written as closed-form 4x4 matrices and batched with numpy: a DH
row is two rotations about coordinate axes, and building them through
:class:`scipy.spatial.transform.Rotation` for every row of every joint vector of a batch would
only add overhead.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from laserkit.errors import InputError
from laserkit.geometry import Pose, as_array

__all__ = [
    "Convention",
    "DHJoint",
    "DHChain",
    "dh_matrix",
    "chain_from_rows",
]

Convention = Literal["modified", "standard"]
_CONVENTIONS = ("modified", "standard")


def dh_matrix(
    alpha_rad: ArrayLike, a_mm: ArrayLike, theta_rad: ArrayLike, d_mm: ArrayLike, convention: Convention = "modified"
) -> NDArray[np.float64]:
    """Homogeneous transforms of DH rows (vectorised; arguments broadcast together).

    Parameters
    ----------
    alpha_rad, a_mm, theta_rad, d_mm : array_like, broadcastable to shape S
        Link twist (rad), link length (mm), joint angle (rad), link offset (mm). In the modified
        convention ``alpha`` and ``a`` are ``alpha_{i-1}`` and ``a_{i-1}``.
    convention : {"modified", "standard"}

    Returns
    -------
    ndarray, shape S + (4, 4)
        ``link{i-1}_from_link{i}``, mm.
    """
    if convention not in _CONVENTIONS:
        raise InputError(f"DH convention: expected one of {_CONVENTIONS}, got {convention!r}")
    al, a, th, d = np.broadcast_arrays(*(np.asarray(x, dtype=np.float64) for x in (alpha_rad, a_mm, theta_rad, d_mm)))
    ca, sa, ct, st = np.cos(al), np.sin(al), np.cos(th), np.sin(th)
    T = np.zeros(al.shape + (4, 4))
    if convention == "modified":
        # RotX(alpha) TransX(a) RotZ(theta) TransZ(d)
        T[..., 0, 0], T[..., 0, 1], T[..., 0, 3] = ct, -st, a
        T[..., 1, 0], T[..., 1, 1], T[..., 1, 2], T[..., 1, 3] = st * ca, ct * ca, -sa, -sa * d
        T[..., 2, 0], T[..., 2, 1], T[..., 2, 2], T[..., 2, 3] = st * sa, ct * sa, ca, ca * d
    else:
        # RotZ(theta) TransZ(d) TransX(a) RotX(alpha)
        T[..., 0, 0], T[..., 0, 1], T[..., 0, 2], T[..., 0, 3] = ct, -st * ca, st * sa, a * ct
        T[..., 1, 0], T[..., 1, 1], T[..., 1, 2], T[..., 1, 3] = st, ct * ca, -ct * sa, a * st
        T[..., 2, 1], T[..., 2, 2], T[..., 2, 3] = sa, ca, d
    T[..., 3, 3] = 1.0
    return T


def _finite_float(v: object, what: str) -> float:
    try:
        f = float(v)  # type: ignore[arg-type]
    except (TypeError, ValueError):
        raise InputError(f"{what}: expected a number, got {v!r}") from None
    if not math.isfinite(f):
        raise InputError(f"{what}: not finite ({f})")
    return f


@dataclass(frozen=True)
class DHJoint:
    """One revolute joint: a DH row, its offset and direction, and its limits.

    Parameters
    ----------
    alpha_rad : float
        Link twist, rad (``alpha_{i-1}`` in the modified convention, ``alpha_i`` in the standard one).
    a_mm : float
        Link length, mm (``a_{i-1}`` modified, ``a_i`` standard).
    d_mm : float
        Link offset along the joint axis, mm.
    offset_rad : float
        Constant added to the DH angle: ``theta_i = direction * q_i + offset_rad``.
    direction : {1, -1}
        Sign between the joint (servo) angle and the DH angle.
    lower_rad, upper_rad : float
        Joint limits on ``q_i``, rad, ``lower_rad < upper_rad``.
    name : str
        For messages (default ``q{i}`` when the chain is built).
    """

    alpha_rad: float
    a_mm: float
    d_mm: float
    offset_rad: float = 0.0
    direction: int = 1
    lower_rad: float = -math.pi
    upper_rad: float = math.pi
    name: str = ""

    def __post_init__(self) -> None:
        label = f"DH joint {self.name!r}" if self.name else "DH joint"
        for key in ("alpha_rad", "a_mm", "d_mm", "offset_rad", "lower_rad", "upper_rad"):
            object.__setattr__(self, key, _finite_float(getattr(self, key), f"{label} {key}"))
        if self.direction not in (1, -1) or isinstance(self.direction, bool):
            raise InputError(f"{label} direction: expected 1 or -1, got {self.direction!r}")
        object.__setattr__(self, "direction", int(self.direction))
        if not self.lower_rad < self.upper_rad:
            raise InputError(f"{label} limits: expected lower < upper, got [{self.lower_rad}, {self.upper_rad}] rad")
        if not isinstance(self.name, str):
            raise InputError(f"{label} name: expected a string, got {self.name!r}")


def _as_tool_pose(tool: Pose | ArrayLike | None, n: int) -> Pose:
    last = f"link{n}"
    if tool is None:
        return Pose.identity(last, "tool")
    if isinstance(tool, Pose):
        if (tool.dst, tool.src) != (last, "tool"):
            raise InputError(f"DHChain tool: expected a pose {last}_from_tool, got {tool.name}")
        return tool
    return Pose.from_list(np.asarray(tool, dtype=np.float64), last, "tool", name=f"DHChain tool ({last}_from_tool)")


@dataclass(frozen=True, eq=False)
class DHChain:
    """A serial chain of revolute joints with a fixed tool transform.

    Parameters
    ----------
    joints : sequence of DHJoint
        One per joint, base to tip (at least one).
    convention : {"modified", "standard"}
        How the rows are read (module docstring).
    tool : Pose or array_like, shape (4, 4), optional
        ``link{n}_from_tool``, mm; identity by default.

    Notes
    -----
    Joint vectors ``q`` are radians, shape ``(n,)`` for one posture or ``(N, n)`` for a batch.
    Chains compare by identity (they hold arrays).
    """

    joints: tuple[DHJoint, ...]
    convention: Convention = "modified"
    tool: Pose = field(default=None)  # type: ignore[assignment]

    def __post_init__(self) -> None:
        joints = tuple(self.joints)
        if not joints:
            raise InputError("DHChain: needs at least one joint")
        for i, j in enumerate(joints):
            if not isinstance(j, DHJoint):
                raise InputError(f"DHChain joint {i}: expected a DHJoint, got {type(j).__name__}")
        named = tuple(
            j if j.name else DHJoint(j.alpha_rad, j.a_mm, j.d_mm, j.offset_rad, j.direction, j.lower_rad, j.upper_rad,
                                     f"q{i}")
            for i, j in enumerate(joints)
        )
        object.__setattr__(self, "joints", named)
        if self.convention not in _CONVENTIONS:
            raise InputError(f"DHChain convention: expected one of {_CONVENTIONS}, got {self.convention!r}")
        object.__setattr__(self, "tool", _as_tool_pose(self.tool, len(named)))

    # ------------------------------------------------------------------ parameters
    @property
    def n_joints(self) -> int:
        return len(self.joints)

    @property
    def names(self) -> tuple[str, ...]:
        return tuple(j.name for j in self.joints)

    @cached_property
    def _params(self) -> dict[str, NDArray[np.float64]]:
        cols = ("alpha_rad", "a_mm", "d_mm", "offset_rad", "direction", "lower_rad", "upper_rad")
        out = {k: np.array([float(getattr(j, k)) for j in self.joints]) for k in cols}
        for v in out.values():
            v.setflags(write=False)
        return out

    def _column(self, key: str) -> NDArray[np.float64]:
        return self._params[key]

    @property
    def lower_rad(self) -> NDArray[np.float64]:
        """Lower joint limits, shape (n,), rad."""
        return self._column("lower_rad")

    @property
    def upper_rad(self) -> NDArray[np.float64]:
        """Upper joint limits, shape (n,), rad."""
        return self._column("upper_rad")

    def with_limits(self, lower_rad: ArrayLike, upper_rad: ArrayLike) -> DHChain:
        """The same chain with other joint limits (each shape (n,), rad)."""
        lo = as_array(lower_rad, (self.n_joints,), "lower_rad")
        hi = as_array(upper_rad, (self.n_joints,), "upper_rad")
        joints = tuple(
            DHJoint(j.alpha_rad, j.a_mm, j.d_mm, j.offset_rad, j.direction, float(a), float(b), j.name)
            for j, a, b in zip(self.joints, lo, hi, strict=True)
        )
        return DHChain(joints, self.convention, self.tool)

    def as_joints(self, q: ArrayLike, name: str = "q") -> NDArray[np.float64]:
        """Validate joint vectors: shape (n,) or (N, n), finite, radians; returned as given."""
        a = np.asarray(q, dtype=np.float64)
        n = self.n_joints
        if a.ndim == 1:
            return as_array(a, (n,), name)
        return as_array(a, (None, n), name)

    def within_limits(self, q: ArrayLike, tol_rad: float = 1e-9) -> NDArray[np.bool_] | bool:
        """Whether joint vectors lie within the limits (a bool, or shape (N,) for a batch)."""
        a = self.as_joints(q)
        ok = np.all((a >= self.lower_rad - tol_rad) & (a <= self.upper_rad + tol_rad), axis=-1)
        return bool(ok) if a.ndim == 1 else ok

    def check_limits(self, q: ArrayLike, tol_rad: float = 1e-9) -> None:
        """Raise :class:`InputError` naming the first joint of ``q`` (shape (n,)) outside its limits."""
        a = as_array(q, (self.n_joints,), "q")
        for j, v in zip(self.joints, a, strict=True):
            if not j.lower_rad - tol_rad <= v <= j.upper_rad + tol_rad:
                raise InputError(
                    f"joint {j.name} = {math.degrees(v):.3f} deg is outside its limits "
                    f"[{math.degrees(j.lower_rad):.3f}, {math.degrees(j.upper_rad):.3f}] deg"
                )

    def dh_theta(self, q: ArrayLike) -> NDArray[np.float64]:
        """DH angles ``direction * q + offset``, same shape as ``q``, rad."""
        a = self.as_joints(q)
        return a * self._column("direction") + self._column("offset_rad")

    # ------------------------------------------------------------------ forward kinematics
    def fk_matrices(self, q: ArrayLike) -> NDArray[np.float64]:
        """Forward kinematics of every frame, vectorised.

        Parameters
        ----------
        q : array_like, shape (n,) or (N, n)
            Joint angles, rad.

        Returns
        -------
        ndarray, shape (n + 1, 4, 4) or (N, n + 1, 4, 4)
            ``base_from_link1`` .. ``base_from_link{n}``, then ``base_from_tool``; mm.
        """
        a = self.as_joints(q)
        single = a.ndim == 1
        out = self._frames(a[None, :] if single else a)
        return out[0] if single else out

    def _frames(self, qq: NDArray[np.float64]) -> NDArray[np.float64]:
        """fk_matrices of a validated (N, n) batch."""
        prm = self._params
        theta = qq * prm["direction"] + prm["offset_rad"]
        local = dh_matrix(prm["alpha_rad"], prm["a_mm"], theta, prm["d_mm"], self.convention)  # (N, n, 4, 4)
        out = np.empty((qq.shape[0], self.n_joints + 1, 4, 4))
        acc = local[:, 0]
        out[:, 0] = acc
        for i in range(1, self.n_joints):
            acc = acc @ local[:, i]
            out[:, i] = acc
        out[:, -1] = acc @ self.tool.matrix
        return out

    def tool_matrices(self, q: ArrayLike) -> NDArray[np.float64]:
        """``base_from_tool`` as matrices, shape (4, 4) or (N, 4, 4), mm (``q`` as in :meth:`fk_matrices`)."""
        return self.fk_matrices(q)[..., -1, :, :]

    def base_from_tool(self, q: ArrayLike) -> Pose:
        """``base_from_tool`` of one posture ``q`` (shape (n,), rad) as a :class:`Pose`."""
        m = self.fk_matrices(as_array(q, (self.n_joints,), "q"))
        return Pose(m[-1], "base", "tool")

    def link_poses(self, q: ArrayLike) -> tuple[Pose, ...]:
        """Every frame of one posture: ``base_from_link1`` .. ``base_from_link{n}``, ``base_from_tool``.

        Parameters
        ----------
        q : array_like, shape (n,)
            Joint angles, rad.
        """
        m = self.fk_matrices(as_array(q, (self.n_joints,), "q"))
        names = [f"link{i + 1}" for i in range(self.n_joints)] + ["tool"]
        return tuple(Pose(m[i], "base", nm) for i, nm in enumerate(names))

    # ------------------------------------------------------------------ differential kinematics
    def _axes(self, frames: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Joint axes (unit, base frame) and points on them, each (N, n, 3), from fk_matrices output."""
        if self.convention == "modified":
            z = frames[:, :-1, :3, 2]
            o = frames[:, :-1, :3, 3]
        else:
            n_batch = frames.shape[0]
            z = np.concatenate([np.broadcast_to([0.0, 0.0, 1.0], (n_batch, 1, 3)), frames[:, :-2, :3, 2]], axis=1)
            o = np.concatenate([np.zeros((n_batch, 1, 3)), frames[:, :-2, :3, 3]], axis=1)
        return z, o

    def joint_axes(self, q: ArrayLike) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The joint axes in the base frame.

        Parameters
        ----------
        q : array_like, shape (n,) or (N, n)
            rad.

        Returns
        -------
        axes : ndarray, shape ([N,] n, 3)
            Unit direction of each joint's positive rotation (``direction`` included), base frame.
        points_mm : ndarray, shape ([N,] n, 3)
            A point on each axis, mm, base frame.
        """
        a = self.as_joints(q)
        single = a.ndim == 1
        frames = self.fk_matrices(a[None, :] if single else a)
        z, o = self._axes(frames)
        z = z * self._column("direction")[:, None]
        return (z[0], o[0]) if single else (z, o)

    def _frames_and_jacobian(
        self, qq: NDArray[np.float64], p_tool: NDArray[np.float64]
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """Frames (N, n+1, 4, 4) and the point Jacobian (N, 6, n) of a validated (N, n) batch."""
        frames = self._frames(qq)
        z, o = self._axes(frames)
        z = z * self._params["direction"][:, None]
        p = frames[:, -1, :3, :3] @ p_tool + frames[:, -1, :3, 3]
        J = np.empty((qq.shape[0], 6, self.n_joints))
        J[:, :3, :] = np.cross(z, p[:, None, :] - o).transpose(0, 2, 1)
        J[:, 3:, :] = z.transpose(0, 2, 1)
        return frames, J

    def forward_and_jacobian(
        self, q: ArrayLike, point_tool_mm: ArrayLike = (0.0, 0.0, 0.0)
    ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``base_from_tool`` and :meth:`jacobian` from one forward pass.

        Parameters
        ----------
        q : array_like, shape (n,) or (N, n)
            rad.
        point_tool_mm : array_like, shape (3,)
            mm, tool frame.

        Returns
        -------
        base_from_tool : ndarray, shape ([N,] 4, 4)
            mm.
        J : ndarray, shape ([N,] 6, n)
            As :meth:`jacobian`.
        """
        a = self.as_joints(q)
        single = a.ndim == 1
        frames, J = self._frames_and_jacobian(a[None, :] if single else a,
                                              as_array(point_tool_mm, (3,), "point_tool_mm"))
        T = frames[:, -1]
        return (T[0], J[0]) if single else (T, J)

    def jacobian(self, q: ArrayLike, point_tool_mm: ArrayLike = (0.0, 0.0, 0.0)) -> NDArray[np.float64]:
        """Geometric Jacobian of a point fixed in the tool frame.

        Parameters
        ----------
        q : array_like, shape (n,) or (N, n)
            Joint angles, rad.
        point_tool_mm : array_like, shape (3,)
            The point, mm, tool frame (default the tool origin).

        Returns
        -------
        ndarray, shape (6, n) or (N, 6, n)
            Rows 0-2: linear velocity of the point (mm/rad); rows 3-5: angular velocity of the tool
            (rad/rad); both in the base frame, per unit joint rate ``dq``.
        """
        a = self.as_joints(q)
        single = a.ndim == 1
        p_tool = as_array(point_tool_mm, (3,), "point_tool_mm")
        _, J = self._frames_and_jacobian(a[None, :] if single else a, p_tool)
        return J[0] if single else J


def chain_from_rows(
    rows_deg: Sequence[Sequence[float]],
    *,
    convention: Convention = "modified",
    offsets_deg: Sequence[float] | None = None,
    directions: Sequence[int] | None = None,
    limits_deg: Sequence[Sequence[float]] | None = None,
    tool: Pose | ArrayLike | None = None,
) -> DHChain:
    """Convenience constructor from a table in degrees and mm.

    Parameters
    ----------
    rows_deg : sequence of (alpha_deg, a_mm, d_mm)
        One row per joint (``alpha_{i-1}, a_{i-1}, d_i`` for the modified convention).
    offsets_deg, directions, limits_deg : optional
        Per joint: DH angle offset (deg), sign (+1/-1), ``(lower_deg, upper_deg)``.
    """
    n = len(rows_deg)
    offsets_deg = [0.0] * n if offsets_deg is None else list(offsets_deg)
    directions = [1] * n if directions is None else list(directions)
    limits_deg = [(-180.0, 180.0)] * n if limits_deg is None else list(limits_deg)
    for key, seq in (("offsets_deg", offsets_deg), ("directions", directions), ("limits_deg", limits_deg)):
        if len(seq) != n:
            raise InputError(f"chain_from_rows {key}: expected {n} values, got {len(seq)}")
    joints = []
    for i, (row, off, sgn, lim) in enumerate(zip(rows_deg, offsets_deg, directions, limits_deg, strict=True)):
        if len(row) != 3 or len(lim) != 2:
            raise InputError(f"chain_from_rows row {i}: expected (alpha_deg, a_mm, d_mm) and (lower, upper)")
        joints.append(DHJoint(math.radians(row[0]), row[1], row[2], math.radians(off), sgn,
                              math.radians(lim[0]), math.radians(lim[1])))
    return DHChain(tuple(joints), convention, tool)

