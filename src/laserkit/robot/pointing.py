"""Pointing inverse kinematics: joint angles that aim a beam carried by the tool at a point.

The beam is a ray fixed in the tool frame (:class:`Beam`, by default the tool z axis from the tool
origin). Pointing at a target ``P`` (base frame) is two constraints: the beam line passes through
``P``, and ``P`` lies in front of the beam origin (the beam points *toward* it). A chain with ``n``
joints has ``n - 2`` free degrees of freedom; a *policy* chooses among the solutions:

``"fixed"``
    One joint (``free_joint``) is held at ``free_value_rad``.
``"nearest"``
    The solution nearest to ``current_rad`` (Euclidean distance in joint space, rad).
``"max_margin"``
    The solution that maximises the smallest joint-limit margin, each margin taken relative to the
    joint's range: ``min_i min(q_i - lower_i, upper_i - q_i) / (upper_i - lower_i)``.

Two solvers:

analytic
    For chains of the published tracking-arm structure: a yaw joint about the base z axis, then two
    parallel horizontal axes, and a beam lying in the plane of the arm (modified DH,
    ``alpha = (0, +-90, 0)``, ``a_0 = 0``, ``d_2 = d_3 = 0``; link lengths, offsets, directions, tool
    transform and in-plane beam are free). Closed form for ``q0`` and ``q2`` given ``q1``; the free
    ``q1`` is chosen by the policy over a fine grid refined with a bounded scalar search. The
    derivation is in ``docs/kinematics.md``.
numeric
    Any chain: :func:`scipy.optimize.least_squares` on the residual
    ``r(q) = (P - O) - |P - O| d`` (``O``, ``d``: beam origin and unit direction in the base frame;
    zero only when ``d`` points toward ``P``), with analytic Jacobian, joint-limit bounds and several
    starts (the current posture, the middle of the limits, ``n_starts`` random postures). When
    joints are redundant, the best distinct solutions are then moved along the solution set to the
    exact policy optimum with :func:`scipy.optimize.minimize` (SLSQP, pointing as an equality
    constraint, the max-min margin through a slack variable) and polished again. A penalty
    ("regularise toward the reference posture") inside least_squares was tried first: it crawls
    along the solution set for hundreds of evaluations, since its curvature there is tiny compared
    with the pointing residual's.

When no joint vector within the limits points at ``P``, :class:`UnreachableError` (an
:class:`~laserkit.errors.EstimationError`) says why, in ``reason``:

``"too_close"``
    Inside the arm: where the beam line passes through the target, the target lies between the
    last joint axis and the beam origin (the beam starts beyond it), or no posture points toward it
    at all while some beam line still meets it behind its origin.
``"behind_beam"``
    Within the limits the beam line passes through the target only pointing away from it (the
    target is behind the beam origin); pointing toward it needs joints outside the limits.
``"joint_limits"``
    Pointing toward the target needs a joint outside its limits (the message names one posture
    that would do, with the joints out of range).
``"out_of_reach"``
    No posture puts the beam line through the target at all.

The analytic solver examines every branch, so its reason is the first that applies in that order
(with ``too_close`` before ``behind_beam``); the numeric solver finds its evidence from its starts
and may name another reason that also applies.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.optimize import least_squares, minimize, minimize_scalar

from laserkit.errors import EstimationError, InputError
from laserkit.geometry import as_array, as_points, as_vector
from laserkit.robot.dh import DHChain

__all__ = [
    "Beam",
    "Policy",
    "PointingSolution",
    "UnreachableError",
    "REASONS",
    "beam_in_base",
    "beam_miss",
    "point_beam",
    "supports_analytic",
]

Policy = Literal["fixed", "nearest", "max_margin"]
_POLICIES = ("fixed", "nearest", "max_margin")
REASONS = ("too_close", "behind_beam", "joint_limits", "out_of_reach")

_GRID = 1441  # samples of the free joint in the analytic solver (0.125 deg over a 180 deg range)
_TWO_PI = 2.0 * math.pi


class UnreachableError(EstimationError):
    """The beam cannot be pointed at the target within the joint limits.

    Attributes
    ----------
    reason : str
        One of :data:`REASONS` (module docstring).
    """

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(f"{message} [{reason}]")
        self.reason = reason


@dataclass(frozen=True, eq=False)
class Beam:
    """A ray fixed in the tool frame.

    Parameters
    ----------
    origin_mm : ndarray, shape (3,)
        Where the beam leaves the tool, mm, tool frame.
    direction : ndarray, shape (3,)
        Beam direction, tool frame; normalised on construction.
    """

    origin_mm: NDArray[np.float64] = field(default_factory=lambda: np.zeros(3))
    direction: NDArray[np.float64] = field(default_factory=lambda: np.array([0.0, 0.0, 1.0]))

    def __post_init__(self) -> None:
        o = as_vector(self.origin_mm, 3, "beam origin_mm").copy()
        d = as_vector(self.direction, 3, "beam direction")
        n = float(np.linalg.norm(d))
        if n < 1e-12:
            raise InputError("beam direction: zero vector")
        d = d / n
        o.setflags(write=False)
        d.setflags(write=False)
        object.__setattr__(self, "origin_mm", o)
        object.__setattr__(self, "direction", d)

    def to_dict(self) -> dict[str, list[float]]:
        return {"origin_mm": [float(v) for v in self.origin_mm], "direction": [float(v) for v in self.direction]}


@dataclass(frozen=True, eq=False)
class PointingSolution:
    """Joint angles that point the beam at a target.

    Attributes
    ----------
    joints_rad : ndarray, shape (n,)
        rad, within the joint limits.
    residual_mm : float
        Distance from the target to the beam line, from forward kinematics, mm.
    range_mm : float
        Distance along the beam from its origin to the target's foot point, mm (> 0).
    method : {"analytic", "numeric"}
    policy : str
    """

    joints_rad: NDArray[np.float64]
    residual_mm: float
    range_mm: float
    method: str
    policy: str

    @property
    def joints_deg(self) -> NDArray[np.float64]:
        return np.degrees(self.joints_rad)


# ---------------------------------------------------------------------------------------- beam in base
def beam_in_base(
    chain: DHChain, q: ArrayLike, beam: Beam | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Beam origin and unit direction in the base frame.

    Parameters
    ----------
    chain : DHChain
    q : array_like, shape (n,) or (N, n)
        rad.
    beam : Beam, optional
        Default: the tool z axis from the tool origin.

    Returns
    -------
    origin_mm : ndarray, shape (3,) or (N, 3)
        mm, base frame.
    direction : ndarray, shape (3,) or (N, 3)
        Unit, base frame.
    """
    beam = beam or Beam()
    T = chain.tool_matrices(q)
    o = T[..., :3, :3] @ beam.origin_mm + T[..., :3, 3]
    d = T[..., :3, :3] @ beam.direction
    return o, d


def beam_miss(
    chain: DHChain, q: ArrayLike, target_base_mm: ArrayLike, beam: Beam | None = None
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """How far the beam of posture(s) ``q`` passes from target(s), by forward kinematics.

    Parameters
    ----------
    q : array_like, shape (n,) or (N, n)
        rad.
    target_base_mm : array_like, shape (3,) or (N, 3)
        mm, base frame (broadcast against ``q``).

    Returns
    -------
    miss_mm : ndarray, shape () or (N,)
        Distance from the target to the beam *line*, mm.
    range_mm : ndarray, shape () or (N,)
        Signed distance along the beam from its origin to the target's foot point, mm; negative
        when the target is behind the beam origin.
    """
    o, d = beam_in_base(chain, q, beam)
    p = np.asarray(target_base_mm, dtype=np.float64)
    if p.shape[-1:] != (3,) or p.ndim > 2:
        raise InputError(f"target_base_mm: expected shape (3,) or (N, 3), got {p.shape}")
    w = p - o
    t = np.sum(w * d, axis=-1)
    perp = w - t[..., None] * d
    return np.linalg.norm(perp, axis=-1), t


# ---------------------------------------------------------------------------------------- policies
def _margin(q: NDArray[np.float64], lo: NDArray[np.float64], hi: NDArray[np.float64]) -> NDArray[np.float64]:
    """Smallest relative joint-limit margin, shape q.shape[:-1]."""
    return np.min(np.minimum(q - lo, hi - q) / (hi - lo), axis=-1)


def _cost(
    q: NDArray[np.float64], chain: DHChain, policy: str, current: NDArray[np.float64] | None
) -> NDArray[np.float64]:
    """Policy cost to minimise (smaller is better), shape q.shape[:-1]."""
    if policy == "nearest" or (policy == "fixed" and current is not None):
        return np.sum((q - current) ** 2, axis=-1)
    return -_margin(q, chain.lower_rad, chain.upper_rad)


def _deg(x: float) -> str:
    return f"{math.degrees(x):.2f} deg"


# ---------------------------------------------------------------------------------------- analytic
@dataclass(frozen=True)
class _Planar:
    """The published arm's structure, reduced to what the closed form needs (see docs/kinematics.md)."""

    d1: float  # height of the shoulder plane above the base origin, mm
    a1: float  # shoulder offset from the yaw axis, mm
    a2: float  # shoulder-to-elbow length, mm
    s: float  # +1 when alpha_1 = -90 deg, -1 when +90 deg
    beta: float  # beam direction angle in the x3-y3 plane, rad
    c: float  # signed offset of the beam line from the elbow axis (plane orientation), mm
    ou: float  # beam origin . beam direction in frame 3, mm
    off: NDArray[np.float64]
    sgn: NDArray[np.float64]


def _planar_structure(chain: DHChain, beam: Beam) -> _Planar | None:
    if chain.convention != "modified" or chain.n_joints != 3:
        return None
    j0, j1, j2 = chain.joints
    tiny = 1e-9
    if abs(math.sin(j0.alpha_rad)) > tiny or math.cos(j0.alpha_rad) < 0 or abs(j0.a_mm) > tiny:
        return None
    if abs(j1.d_mm) > tiny or abs(j2.d_mm) > tiny or abs(abs(math.sin(j1.alpha_rad)) - 1.0) > tiny:
        return None
    if abs(math.sin(j2.alpha_rad)) > tiny or math.cos(j2.alpha_rad) < 0:
        return None
    o3 = chain.tool.apply(beam.origin_mm)[0]
    u3 = chain.tool.rotate(beam.direction)[0]
    if abs(o3[2]) > 1e-9 * max(1.0, float(np.linalg.norm(o3))) or abs(u3[2]) > 1e-12:
        return None  # the beam leaves the plane of the arm
    s = -math.copysign(1.0, math.sin(j1.alpha_rad))
    c = -s * float(u3[0] * o3[1] - u3[1] * o3[0])
    return _Planar(
        d1=j0.d_mm, a1=j1.a_mm, a2=j2.a_mm, s=s, beta=math.atan2(u3[1], u3[0]), c=c, ou=float(o3 @ u3),
        off=np.array([j.offset_rad for j in chain.joints]), sgn=np.array([float(j.direction) for j in chain.joints]),
    )


def supports_analytic(chain: DHChain, beam: Beam | None = None) -> bool:
    """Whether ``chain`` with ``beam`` has the structure the closed-form pointing solution handles."""
    return _planar_structure(chain, beam or Beam()) is not None


def _wraps(q: NDArray[np.float64], lo: float) -> NDArray[np.float64]:
    """``q + 2 pi k`` for the three k that put it just below, at or above ``lo``: shape q.shape + (3,).

    The middle value is the one in ``[lo, lo + 2 pi)``; the caller marks which are within the
    limits (the first never is, but it names an out-of-range angle the short way round).
    """
    base = lo + np.mod(q - lo, _TWO_PI)
    return np.stack([base - _TWO_PI, base, base + _TWO_PI], axis=-1)


def _analytic(
    chain: DHChain,
    beam: Beam,
    arm: _Planar,
    p: NDArray[np.float64],
    policy: str,
    free_value: float | None,
    current: NDArray[np.float64] | None,
    min_range: float,
) -> NDArray[np.float64]:
    lo, hi = chain.lower_rad, chain.upper_rad
    off, sgn, s = arm.off, arm.sgn, arm.s
    tol = 1e-9
    # --- yaw: the target must lie in the arm plane (two branches, rho = +-|P_xy|).
    r_xy = math.hypot(p[0], p[1])
    if r_xy > 1e-9:
        psi = math.atan2(p[1], p[0])
        phi0 = np.array([psi, psi + math.pi])
        rho0 = np.array([r_xy, -r_xy])
        q0 = (phi0 - off[0]) * sgn[0]
        q0 = _wraps(q0, lo[0])  # (2, 3)
        rho0 = np.repeat(rho0[:, None], 3, axis=1)
        q0, rho0 = q0.ravel(), rho0.ravel()
    else:  # on the yaw axis: every yaw works; take the current one or the middle of the range
        q0 = np.array([current[0] if current is not None else 0.5 * (lo[0] + hi[0])])
        rho0 = np.array([0.0])
    ok0 = (q0 >= lo[0] - tol) & (q0 <= hi[0] + tol)
    # --- shoulder: fixed or a grid over its limits.
    q1 = np.array([free_value]) if policy == "fixed" else np.linspace(lo[1], hi[1], _GRID)

    def solve(q1v: NDArray[np.float64], rho: NDArray[np.float64]) -> tuple[NDArray[np.float64], ...]:
        """q2 (principal), toward-range t and geometric validity for each (rho, q1) pair (broadcast)."""
        phi1 = sgn[1] * q1v + off[1]
        gx = -s * phi1
        er, ez = arm.a1 + arm.a2 * np.cos(gx), arm.d1 + arm.a2 * np.sin(gx)
        dr, dz = rho - er, p[2] - ez
        L = np.hypot(dr, dz)
        geom = L > abs(arm.c) + 1e-12
        Ls = np.where(geom, L, 1.0)
        along = np.sqrt(np.maximum(Ls**2 - arm.c**2, 0.0))
        t = np.where(geom, along - arm.ou, -np.inf)
        gamma = np.arctan2(dz, dr) - np.arcsin(np.clip(arm.c / Ls, -1.0, 1.0))
        phi2 = -s * gamma - phi1 - arm.beta
        q2 = (phi2 - off[2]) * sgn[2]
        return q2, t, geom

    Q1, RHO = np.meshgrid(q1, rho0)  # (branches, grid)
    q2, t, geom = solve(Q1, RHO)
    q2w = _wraps(q2, lo[2])  # (B, G, 3)
    shape = q2w.shape
    Q = np.stack([np.broadcast_to(q0[:, None, None], shape), np.broadcast_to(Q1[..., None], shape), q2w], axis=-1)
    ok2 = (q2w >= lo[2] - tol) & (q2w <= hi[2] + tol)
    toward = (t > min_range)[..., None] & geom[..., None]
    feasible = toward & ok2 & ok0[:, None, None]
    if not feasible.any():
        _raise_analytic(chain, Q, toward, ok0, t, min_range, q2, arm, p, policy)
    cost = np.where(feasible, _cost(Q, chain, policy, current), np.inf)
    b, g, k = np.unravel_index(int(np.argmin(cost)), cost.shape)
    best = Q[b, g, k].copy()
    if policy == "fixed" or _GRID < 3:
        return best
    # --- refine the free joint between the neighbouring grid samples, same branch and wrap.
    a_lo, a_hi = q1[max(g - 1, 0)], q1[min(g + 1, q1.size - 1)]
    q2_ref = best[2]

    def f(x: float) -> float:
        q2x, tx, gx = solve(np.array([x]), np.array([rho0[b]]))
        q2x = q2x[0] + _TWO_PI * np.round((q2_ref - q2x[0]) / _TWO_PI)
        qx = np.array([q0[b], x, q2x])
        bad = (not gx[0]) or tx[0] <= min_range or q2x < lo[2] - tol or q2x > hi[2] + tol
        return float(_cost(qx, chain, policy, current)) + (1e6 if bad else 0.0)

    res = minimize_scalar(f, bounds=(a_lo, a_hi), method="bounded", options={"xatol": 1e-12})
    if res.success and res.fun <= cost[b, g, k]:
        q2x, _, _ = solve(np.array([res.x]), np.array([rho0[b]]))
        best = np.array([q0[b], res.x, q2x[0] + _TWO_PI * np.round((q2_ref - q2x[0]) / _TWO_PI)])
    return best


def _raise_analytic(
    chain: DHChain,
    Q: NDArray[np.float64],
    toward: NDArray[np.bool_],
    ok0: NDArray[np.bool_],
    t_toward: NDArray[np.float64],
    min_range: float,
    q2: NDArray[np.float64],
    arm: _Planar,
    p: NDArray[np.float64],
    policy: str,
) -> None:
    where = f"target ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm"
    shoulder = f" with {chain.joints[1].name} = {_deg(Q[0, 0, 0, 1])}" if policy == "fixed" else ""
    if not toward.any():
        raise UnreachableError(
            "too_close",
            f"{where} is inside the arm{shoulder}: it is nearer to the elbow axis than the beam origin "
            f"({arm.ou:.1f} mm along the beam) for every allowed {chain.joints[1].name}, so the beam starts beyond it",
        )
    # Within the limits, does the beam line pass through P with P behind the beam origin? Either
    # with P between the elbow and the beam origin (inside the arm), or with the beam turned by pi
    # (q2 + pi) pointing away from P.
    lo, hi = chain.lower_rad, chain.upper_rad
    geom = np.isfinite(t_toward)[..., None]

    def inlim2(v: NDArray[np.float64]) -> NDArray[np.bool_]:
        return (v >= lo[2] - 1e-9) & (v <= hi[2] + 1e-9)

    inside = bool((geom & (t_toward <= min_range)[..., None] & inlim2(_wraps(q2, lo[2]))
                   & ok0[:, None, None]).any())
    away = bool((geom & inlim2(_wraps(q2 + math.pi, lo[2])) & ok0[:, None, None]).any())
    # The toward candidate that violates the limits least, for the message.
    viol = np.maximum.reduce([np.maximum(lo - Q, 0.0).max(axis=-1), np.maximum(Q - hi, 0.0).max(axis=-1)])
    viol = np.where(toward, viol, np.inf)
    b, g, k = np.unravel_index(int(np.argmin(viol)), viol.shape)
    q = Q[b, g, k]
    bad = [i for i in range(3) if not lo[i] - 1e-9 <= q[i] <= hi[i] + 1e-9]
    need = ", ".join(f"{chain.joints[i].name} = {_deg(q[i])} outside [{_deg(lo[i])}, {_deg(hi[i])}]" for i in bad)
    if inside:
        raise UnreachableError(
            "too_close",
            f"{where} is inside the arm{shoulder}: within the joint limits it lies between the elbow axis and "
            f"the beam origin ({arm.ou:.1f} mm along the beam); pointing toward it needs {need}",
        )
    if away:
        raise UnreachableError(
            "behind_beam",
            f"{where}{shoulder}: within the joint limits the beam line passes through it only pointing away "
            f"(it is behind the beam origin); pointing toward it needs {need}",
        )
    raise UnreachableError("joint_limits", f"{where}{shoulder}: pointing at it needs {need}")


# ---------------------------------------------------------------------------------------- numeric
def _residual_and_jac(
    chain: DHChain, beam: Beam, p: NDArray[np.float64], q: NDArray[np.float64], toward: bool
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Pointing residual (3,) mm and its Jacobian (3, n), from one forward pass (``q`` validated)."""
    frames, J = chain._frames_and_jacobian(q[None, :], beam.origin_mm)  # skips re-validating q
    T, J = frames[0, -1], J[0]
    o = T[:3, :3] @ beam.origin_mm + T[:3, 3]
    d = T[:3, :3] @ beam.direction
    Jo = J[:3]
    Jd = np.cross(J[3:].T, d).T  # d(d)/dq = omega x d
    w = p - o
    if toward:  # r = w - |w| d
        nw = max(float(np.linalg.norm(w)), 1e-12)
        return w - nw * d, -Jo + np.outer(d, (w / nw) @ Jo) - nw * Jd
    # r = (I - d d^T) w: the line through P in either direction
    Pm = np.eye(3) - np.outer(d, d)
    return Pm @ w, -Pm @ Jo - np.outer(d, w @ Jd) - (d @ w) * Jd


class _Problem:
    """The pointing residual over the free joints of one target, with the last evaluation cached
    (least_squares and SLSQP ask for the value and the Jacobian at the same point)."""

    def __init__(self, chain: DHChain, beam: Beam, p: NDArray[np.float64], free: NDArray[np.intp],
                 q_fixed: NDArray[np.float64], toward: bool) -> None:
        self.chain, self.beam, self.p, self.free, self.q_fixed, self.toward = chain, beam, p, free, q_fixed, toward
        self._key: bytes | None = None
        self._val: tuple[NDArray[np.float64], NDArray[np.float64]] = (np.zeros(3), np.zeros((3, free.size)))

    def full(self, x: NDArray[np.float64]) -> NDArray[np.float64]:
        q = self.q_fixed.copy()
        q[self.free] = x
        return q

    def eval(self, x: NDArray[np.float64]) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        key = np.asarray(x, dtype=np.float64).tobytes()
        if key != self._key:
            r, Jr = _residual_and_jac(self.chain, self.beam, self.p, self.full(x), self.toward)
            self._key, self._val = key, (r, Jr[:, self.free])
        return self._val

    def solve(self, x0: NDArray[np.float64], lo: NDArray[np.float64], hi: NDArray[np.float64]) -> NDArray[np.float64]:
        """Pure pointing solve from ``x0`` within [lo, hi]; returns the full joint vector."""
        x = np.clip(x0, lo + 1e-9 * np.isfinite(lo), hi - 1e-9 * np.isfinite(hi))
        res = least_squares(lambda v: self.eval(v)[0], x, jac=lambda v: self.eval(v)[1], bounds=(lo, hi),
                            method="trf", xtol=1e-12, ftol=1e-12, gtol=1e-12, max_nfev=100)
        return self.full(res.x)


def _refine(
    prob: _Problem, q: NDArray[np.float64], chain: DHChain, policy: str, current: NDArray[np.float64] | None
) -> NDArray[np.float64] | None:
    """Move a pointing solution along the solution set to the exact policy optimum (SLSQP).

    The pointing constraint has rank 2, but its residual has 3 components; SLSQP needs independent
    equality constraints, so the residual is projected on two fixed axes perpendicular to the
    target direction at ``q`` (near the solution set the residual is perpendicular to it, to first
    order; the projection's spurious zeros point the beam away and are far from ``q``). The result
    is polished with :meth:`_Problem.solve`. ``max_margin`` maximises a slack ``s`` under
    ``margin_i >= s`` for every joint (the exact max-min), ``nearest`` the squared distance.
    """
    free = prob.free
    lo, hi = chain.lower_rad, chain.upper_rad
    o, d = beam_in_base(chain, q, prob.beam)
    w = prob.p - o
    w = w / np.linalg.norm(w)
    a = np.eye(3)[int(np.argmin(np.abs(w)))]
    e1 = np.cross(w, a)
    e1 /= np.linalg.norm(e1)
    E = np.stack([e1, np.cross(w, e1)])
    nf = free.size
    bounds = list(zip(lo[free], hi[free], strict=True))
    eq = {"type": "eq", "fun": lambda x: E @ prob.eval(x[:nf])[0], "jac": lambda x: np.hstack(
        [E @ prob.eval(x[:nf])[1], np.zeros((2, x.size - nf))])}
    if policy == "nearest" or (policy == "fixed" and current is not None):
        c = current[free]
        res = minimize(lambda x: float(np.sum((x - c) ** 2)), q[free], jac=lambda x: 2.0 * (x - c),
                       method="SLSQP", bounds=bounds, constraints=[eq], options={"maxiter": 50, "ftol": 1e-14})
        x = res.x
    else:
        rng_ = hi - lo
        qf = prob.q_fixed
        # margins of the free joints against s; fixed joints add constant caps on s
        cap = np.inf if free.size == chain.n_joints else float(
            np.min(np.minimum(qf - lo, hi - qf)[np.setdiff1d(np.arange(chain.n_joints), free)]
                   / rng_[np.setdiff1d(np.arange(chain.n_joints), free)]))
        A = np.vstack([np.hstack([np.diag(1.0 / rng_[free]), -np.ones((nf, 1))]),
                       np.hstack([np.diag(-1.0 / rng_[free]), -np.ones((nf, 1))])])
        b = np.concatenate([-lo[free] / rng_[free], hi[free] / rng_[free]])
        ineq = {"type": "ineq", "fun": lambda x: A @ x + b, "jac": lambda x: A}
        x0 = np.append(q[free], float(_margin(q, lo, hi)))
        res = minimize(lambda x: -x[-1], x0, jac=lambda x: np.append(np.zeros(nf), -1.0), method="SLSQP",
                       bounds=bounds + [(None, cap if np.isfinite(cap) else None)], constraints=[eq, ineq],
                       options={"maxiter": 50, "ftol": 1e-14})
        x = res.x[:nf]
    if not np.all(np.isfinite(x)):
        return None
    return prob.solve(x, lo[free], hi[free])


def _t_last_joint(chain: DHChain, beam: Beam, q: NDArray[np.float64]) -> float:
    """Beam parameter (mm from the beam origin, negative behind it) of the point of the beam line
    nearest to the last joint axis: targets between it and the beam origin are inside the arm."""
    o, d = beam_in_base(chain, q, beam)
    z, a = chain.joint_axes(q)
    z, a = z[-1], a[-1]
    b = float(d @ z)
    den = 1.0 - b * b
    w = a - o
    if den < 1e-12:  # beam parallel to the axis: use the axis point
        return float(w @ d)
    return float((w @ d - b * (w @ z)) / den)


def _numeric(
    chain: DHChain,
    beam: Beam,
    p: NDArray[np.float64],
    policy: str,
    free_joint: int | None,
    free_value: float | None,
    current: NDArray[np.float64] | None,
    min_range: float,
    n_starts: int,
    seed: int,
    tol_mm: float,
) -> NDArray[np.float64]:
    n = chain.n_joints
    lo, hi = chain.lower_rad, chain.upper_rad
    mid = 0.5 * (lo + hi)
    q_fixed = np.zeros(n)
    free = np.arange(n)
    if policy == "fixed":
        q_fixed[free_joint] = free_value
        free = np.array([i for i in range(n) if i != free_joint], dtype=np.intp)
    rng = np.random.default_rng(seed)
    starts = ([current] if current is not None else []) + [mid] + [lo + rng.random(n) * (hi - lo)
                                                                   for _ in range(n_starts)]
    starts = [np.asarray(s_, dtype=np.float64)[free] for s_ in starts]
    inf = np.full(free.size, np.inf)

    def run(bounded: bool, toward: bool) -> list[tuple[NDArray[np.float64], float]]:
        prob = _Problem(chain, beam, p, free, q_fixed, toward)
        bl, bh = (lo[free], hi[free]) if bounded else (-inf, inf)
        found = []
        for x0 in starts:
            q = prob.solve(x0, bl, bh)
            miss, t = beam_miss(chain, q, p, beam)
            if miss <= tol_mm and (not bounded or chain.within_limits(q)):
                found.append((q, float(t)))
        return found

    def cost(q: NDArray[np.float64]) -> float:
        return float(_cost(q, chain, policy, current))

    where = f"target ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm"
    good = [q for q, t in run(True, True) if t > min_range]
    if good:
        good.sort(key=cost)
        if free.size > 2:  # redundant: move the best distinct solutions to the policy optimum
            prob = _Problem(chain, beam, p, free, q_fixed, True)
            distinct: list[NDArray[np.float64]] = []
            for q in good:
                if all(np.max(np.abs(q - d_)) > 1e-6 for d_ in distinct):
                    distinct.append(q)
                if len(distinct) == 3:
                    break
            for q in distinct:
                qr = _refine(prob, q, chain, policy, current)
                if qr is None:
                    continue
                miss, t = beam_miss(chain, qr, p, beam)
                if miss <= tol_mm and t > min_range and chain.within_limits(qr):
                    good.append(qr)
        return min(good, key=cost)
    unbounded = run(False, True)
    if unbounded:
        q = min((q for q, _ in unbounded), key=lambda q: float(np.max(np.maximum(lo - q, q - hi))))
        bad = [i for i in range(n) if not lo[i] - 1e-9 <= q[i] <= hi[i] + 1e-9]
        need = ", ".join(f"{chain.joints[i].name} = {_deg(q[i])} outside [{_deg(lo[i])}, {_deg(hi[i])}]"
                         for i in bad)
        behind = run(True, False)  # the line meets P within the limits, but only with P behind the origin
        if any(t > _t_last_joint(chain, beam, q) for q, t in behind):
            raise UnreachableError(
                "too_close",
                f"{where} is inside the arm: within the joint limits it lies between the last joint axis and "
                f"the beam origin; pointing toward it needs e.g. {need}",
            )
        if behind:
            raise UnreachableError(
                "behind_beam",
                f"{where}: within the joint limits the beam line passes through it only pointing away "
                f"(it is behind the beam origin); pointing toward it needs e.g. {need}",
            )
        raise UnreachableError("joint_limits", f"{where}: pointing at it needs e.g. {need}")
    if run(False, False):
        raise UnreachableError(
            "too_close", f"{where} is inside the arm: the beam line meets it only behind the beam origin"
        )
    raise UnreachableError("out_of_reach", f"{where}: no posture puts the beam line through it")


# ---------------------------------------------------------------------------------------- entry point
def point_beam(
    chain: DHChain,
    target_base_mm: ArrayLike,
    beam: Beam | None = None,
    *,
    policy: Policy = "max_margin",
    free_joint: int | None = None,
    free_value_rad: float | None = None,
    current_rad: ArrayLike | None = None,
    method: Literal["auto", "analytic", "numeric"] = "auto",
    min_range_mm: float = 0.0,
    n_starts: int = 8,
    seed: int = 0,
    tol_mm: float = 1e-6,
) -> PointingSolution:
    """Joint angles that point the tool's beam at a target.

    Parameters
    ----------
    chain : DHChain
    target_base_mm : array_like, shape (3,)
        The target ``P``, mm, base frame.
    beam : Beam, optional
        The beam in the tool frame; default the tool z axis from the tool origin.
    policy : {"fixed", "nearest", "max_margin"}
        How the free joint(s) are chosen (module docstring).
    free_joint : int, optional
        Index of the joint held fixed by ``policy="fixed"`` (required then). The analytic solver
        handles ``free_joint=1`` (the shoulder of the published arm).
    free_value_rad : float, optional
        Its value, rad, within its limits.
    current_rad : array_like, shape (n,), optional
        Current posture, rad: required by ``"nearest"``; with ``"fixed"`` it breaks ties between
        discrete solutions (otherwise the largest margin wins).
    method : {"auto", "analytic", "numeric"}
        ``"auto"`` uses the closed form when :func:`supports_analytic` holds.
    min_range_mm : float
        The target must lie more than this far in front of the beam origin, mm.
    n_starts : int
        Random starts of the numeric solver (in addition to the reference posture and the middle
        of the limits).
    seed : int
        Seed of the random starts.
    tol_mm : float
        Largest accepted distance from the target to the beam line, mm.

    Returns
    -------
    PointingSolution

    Raises
    ------
    InputError
        Bad target, policy or policy arguments (the free value outside its limits).
    UnreachableError
        No joint vector within the limits points at the target; ``reason`` says why.
    """
    beam = beam or Beam()
    p = as_points(target_base_mm, "target_base_mm")
    if p.shape[0] != 1:
        raise InputError(f"target_base_mm: expected shape (3,), got {np.shape(target_base_mm)}")
    p = p[0]
    n = chain.n_joints
    if policy not in _POLICIES:
        raise InputError(f"policy: expected one of {_POLICIES}, got {policy!r}")
    if method not in ("auto", "analytic", "numeric"):
        raise InputError(f"method: expected 'auto', 'analytic' or 'numeric', got {method!r}")
    if not math.isfinite(min_range_mm) or min_range_mm < 0:
        raise InputError(f"min_range_mm: expected a finite value >= 0, got {min_range_mm}")
    if n_starts < 0:
        raise InputError(f"n_starts: expected >= 0, got {n_starts}")
    current = None if current_rad is None else as_array(current_rad, (n,), "current_rad")
    if policy == "nearest" and current is None:
        raise InputError("policy 'nearest' needs current_rad (the current posture, shape (n,))")
    if policy == "fixed":
        if free_joint is None or free_value_rad is None:
            raise InputError("policy 'fixed' needs free_joint and free_value_rad")
        if not isinstance(free_joint, (int, np.integer)) or not 0 <= free_joint < n:
            raise InputError(f"free_joint: expected an index in 0..{n - 1}, got {free_joint!r}")
        jf = chain.joints[free_joint]
        free_value_rad = float(free_value_rad)
        if not jf.lower_rad - 1e-12 <= free_value_rad <= jf.upper_rad + 1e-12:
            raise InputError(
                f"free value of joint {jf.name}: {_deg(free_value_rad)} is outside its limits "
                f"[{_deg(jf.lower_rad)}, {_deg(jf.upper_rad)}]"
            )
    if n < 2:
        raise InputError(f"pointing needs a chain with at least 2 joints, got {n}")
    arm = _planar_structure(chain, beam)
    analytic_ok = arm is not None and (policy != "fixed" or free_joint == 1)
    if method == "analytic" and not analytic_ok:
        raise InputError("method 'analytic': the chain does not have the published arm's structure "
                         "(or the fixed joint is not joint 1); use method='numeric'")
    if analytic_ok and method != "numeric":
        q = _analytic(chain, beam, arm, p, policy, free_value_rad, current, min_range_mm)
        used = "analytic"
    else:
        q = _numeric(chain, beam, p, policy, free_joint, free_value_rad, current, min_range_mm, n_starts, seed, tol_mm)
        used = "numeric"
    miss, t = beam_miss(chain, q, p, beam)
    if not np.isfinite(miss) or miss > max(tol_mm, 1e-6):
        raise EstimationError(f"pointing: the {used} solution misses the target by {float(miss):.3g} mm")
    return PointingSolution(q, float(miss), float(t), used, policy)
