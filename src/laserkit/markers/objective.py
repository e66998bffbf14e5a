"""Objective view: camera 2's 6-DoF pose in camera 1's frame from camera 2's laser spots on
the wall that camera 1 sees (and, fused, from camera 2's own image of them).

Parameters of the joint model (camera 1's frame, mm and radians)::

    x = [theta_x, theta_y, distance_mm,   # the wall (see markers.wall)
         rotvec (3),                      # rotation of cam1_from_cam2
         t_mm (3)]                        # camera 2's centre

Observations: camera 1's own spots and camera 2's spots in camera 1's image; with fusion also
camera 2's spots (and any of camera 1's) in camera 2's image. ``ml`` minimises all of their
noise-weighted reprojection errors jointly; its covariance is the inverse Fisher information
at the solution. ``paper`` is our reading of the published closed forms (module docs/inspect.md).

Correspondence: spots of one colour can belong to any beam of that colour. Every colour-
consistent assignment is scored (pose initialised by alternating absolute orientation and
refined on camera 1's image); the best ones are refined jointly, and if the runner-up fits
about as well the result is reported as ambiguous instead of guessing.
"""

from __future__ import annotations

import itertools
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from laserkit.camera import CameraModel
from laserkit.errors import EstimationError, InputError
from laserkit.geometry import Plane, Pose
from laserkit.laser.spots import Spot
from laserkit.markers._batch import BatchModel, batch_lm
from laserkit.markers._solve import levenberg_marquardt
from laserkit.markers.rig import BeamRig
from laserkit.markers.subject import AssignedSpot, SubjectView, estimate_subject, solve_subject_paper
from laserkit.markers.wall import (
    normal_from_angles,
    params_from_plane,
    plane_from_params,
)

__all__ = ["ObjectiveView", "Observations", "joint_residuals", "solve_objective_ml", "solve_objective_paper",
           "estimate_objective", "pose_from_params", "params_from_pose"]

_STEPS = np.array([1e-7, 1e-7, 1e-4, 1e-7, 1e-7, 1e-7, 1e-4, 1e-4, 1e-4])


def pose_from_params(x: NDArray) -> Pose:
    """``cam1_from_cam2`` from the parameter vector."""
    return Pose.from_rotvec(x[3:6], x[6:9], "cam1", "cam2")


def params_from_pose(plane: Plane, cam1_from_cam2: Pose) -> NDArray[np.float64]:
    """The parameter vector of a wall plane (camera 1 frame) and a pose."""
    return np.concatenate([params_from_plane(plane), cam1_from_cam2.rotvec, cam1_from_cam2.t_mm])


@dataclass(frozen=True)
class Observations:
    """Assigned spot pixels for the joint model.

    Each group is (beam indices into its rig, pixels (K, 2), sigmas (K,)):

    - ``c1_own``: camera 1's beams seen by camera 1;
    - ``c1_other``: camera 2's beams seen by camera 1;
    - ``c2_own``: camera 2's beams seen by camera 2 (fusion);
    - ``c2_other``: camera 1's beams seen by camera 2 (fusion).
    """

    c1_own: tuple[NDArray, NDArray, NDArray]
    c1_other: tuple[NDArray, NDArray, NDArray]
    c2_own: tuple[NDArray, NDArray, NDArray] | None = None
    c2_other: tuple[NDArray, NDArray, NDArray] | None = None

    def count(self) -> int:
        return sum(len(g[0]) for g in (self.c1_own, self.c1_other, self.c2_own, self.c2_other) if g is not None)


def _empty() -> tuple[NDArray, NDArray, NDArray]:
    return np.zeros(0, int), np.zeros((0, 2)), np.zeros(0)


def _hits(o: NDArray, b: NDArray, n: NDArray, d: float) -> NDArray | None:
    nb = b @ n
    if np.any(nb <= 1e-9):
        return None
    t = (d - o @ n) / nb
    if np.any(t <= 0):
        return None
    return o + t[:, None] * b


def _rotvec_matrix(r: NDArray) -> NDArray:
    """Rodrigues for one rotation vector with scalar maths (the solver's hot path)."""
    x, y, z = float(r[0]), float(r[1]), float(r[2])
    th2 = x * x + y * y + z * z
    if th2 < 1e-16:
        s, c = 1.0, 0.5
    else:
        th = th2**0.5
        s, c = np.sin(th) / th, (1.0 - np.cos(th)) / th2
    return np.array([
        [1.0 - c * (y * y + z * z), c * x * y - s * z, c * x * z + s * y],
        [c * x * y + s * z, 1.0 - c * (x * x + z * z), c * y * z - s * x],
        [c * x * z - s * y, c * y * z + s * x, 1.0 - c * (x * x + y * y)],
    ])


class _Problem:
    """The joint model's observations packed into arrays once, so that a residual evaluation
    is a handful of vectorised operations (it runs thousands of times per frame)."""

    def __init__(self, cam1: CameraModel, rig1: BeamRig, rig2: BeamRig, obs: Observations,
                 cam2: CameraModel | None = None) -> None:
        self.cam1, self.cam2 = cam1, cam2
        i1, uv1, s1 = obs.c1_own
        i2, uv2, s2 = obs.c1_other
        self.o_own, self.b_own = rig1.origins[i1], rig1.directions[i1]
        self.o_oth, self.b_oth = rig2.origins[i2], rig2.directions[i2]
        self.uv_c1 = np.vstack([uv1.reshape(-1, 2), uv2.reshape(-1, 2)])
        self.w_c1 = 1.0 / np.concatenate([s1, s2])[:, None]
        self.n1 = len(i1)
        self.fused = obs.c2_own is not None or obs.c2_other is not None
        if self.fused:
            if cam2 is None:
                raise InputError("fused observations need camera 2's model")
            j1, vv1, t1 = obs.c2_own if obs.c2_own is not None else _empty()
            j2, vv2, t2 = obs.c2_other if obs.c2_other is not None else _empty()
            self.o_c2own, self.b_c2own = rig2.origins[j1], rig2.directions[j1]
            self.o_c2oth, self.b_c2oth = rig1.origins[j2], rig1.directions[j2]
            self.uv_c2 = np.vstack([vv1.reshape(-1, 2), vv2.reshape(-1, 2)])
            self.w_c2 = 1.0 / np.concatenate([t1, t2])[:, None]
            self.m1 = len(j1)
        self.size = 2 * (self.uv_c1.shape[0] + (self.uv_c2.shape[0] if self.fused else 0))

    def residuals(self, x: NDArray) -> NDArray:
        bad = np.full(self.size, np.inf)
        if not np.all(np.isfinite(x)):
            return bad
        cx_, sx_, cy_, sy_ = np.cos(x[0]), np.sin(x[0]), np.cos(x[1]), np.sin(x[1])
        n = np.array([sy_, -sx_ * cy_, cx_ * cy_])
        d = float(x[2])
        R = _rotvec_matrix(x[3:6])
        T = x[6:9]
        O = np.vstack([self.o_own, self.o_oth @ R.T + T])
        B = np.vstack([self.b_own, self.b_oth @ R.T])
        nb = B @ n
        if nb.min() <= 1e-9:
            return bad
        t = (d - O @ n) / nb
        X = O + t[:, None] * B
        if t.min() <= 0 or X[:, 2].min() <= 0:
            return bad
        r1 = ((self.cam1.project_raw(X) - self.uv_c1) * self.w_c1).ravel()
        if not self.fused:
            return r1
        n2 = R.T @ n
        d2 = d - float(n @ T)
        if d2 <= 0:
            return bad
        parts = []
        if self.m1:
            nb2 = self.b_c2own @ n2
            if nb2.min() <= 1e-9:
                return bad
            t2 = (d2 - self.o_c2own @ n2) / nb2
            if t2.min() <= 0:
                return bad
            parts.append(self.o_c2own + t2[:, None] * self.b_c2own)
        if len(self.o_c2oth):
            nb3 = self.b_c2oth @ n
            if nb3.min() <= 1e-9:
                return bad
            t3 = (d - self.o_c2oth @ n) / nb3
            if t3.min() <= 0:
                return bad
            parts.append((self.o_c2oth + t3[:, None] * self.b_c2oth - T) @ R)
        X2 = np.vstack(parts)
        if X2[:, 2].min() <= 0:
            return bad
        r2 = ((self.cam2.project_raw(X2) - self.uv_c2) * self.w_c2).ravel()  # type: ignore[union-attr]
        return np.concatenate([r1, r2])


def joint_residuals(
    x: NDArray, cam1: CameraModel, rig1: BeamRig, rig2: BeamRig, obs: Observations, cam2: CameraModel | None = None,
) -> NDArray[np.float64]:
    """Normalised reprojection residuals of all observations for parameters ``x`` (9,):
    camera 1's image first (its own beams, then camera 2's), then camera 2's (fused).

    Returns an array of infinities when a beam would miss the wall or a spot fall behind a
    camera (the solver rejects such steps).
    """
    return _Problem(cam1, rig1, rig2, obs, cam2).residuals(x)


@dataclass(frozen=True)
class ObjectiveView:
    """Camera 2's pose in camera 1's frame, and the wall.

    Attributes
    ----------
    cam1_from_cam2 : Pose
    plane : Plane
        The wall in camera 1's frame.
    params : ndarray, shape (9,)
    covariance : ndarray, shape (9, 9)
        Of ``params`` (inverse Fisher information for ``ml``).
    spots : tuple of AssignedSpot
    method : str
    fused : bool
        Camera 2's own image was used.
    chi2 : float
    dof : int
    """

    cam1_from_cam2: Pose
    plane: Plane
    params: NDArray[np.float64]
    covariance: NDArray[np.float64] = field(repr=False)
    spots: tuple[AssignedSpot, ...]
    method: str
    fused: bool
    chi2: float
    dof: int

    @property
    def position_mm(self) -> NDArray[np.float64]:
        return self.cam1_from_cam2.t_mm

    def position_std_mm(self) -> NDArray[np.float64]:
        return np.sqrt(np.maximum(np.diag(self.covariance)[6:9], 0.0))

    def rotation_std_rad(self) -> NDArray[np.float64]:
        """Standard deviations of the rotation vector's components (small-angle: about camera 1's axes)."""
        return np.sqrt(np.maximum(np.diag(self.covariance)[3:6], 0.0))

    def to_dict(self) -> dict[str, Any]:
        rx, ry, rz = Rotation.from_matrix(self.cam1_from_cam2.R).as_euler("xyz")
        return {
            "cam1_from_cam2": self.cam1_from_cam2.to_list(),
            "position_mm": [float(v) for v in self.position_mm],
            "rotation_xyz_deg": [float(np.degrees(a)) for a in (rx, ry, rz)],
            "plane": self.plane.to_dict(),
            # An unobservable component (camera 1 alone, camera 2 parallel to the wall) is None.
            "std": {"position_mm": [float(v) if np.isfinite(v) else None for v in self.position_std_mm()],
                    "rotation_deg": [float(np.degrees(v)) if np.isfinite(v) else None
                                     for v in self.rotation_std_rad()]},
            "spots": [s.to_dict() for s in self.spots],
            "method": self.method,
            "fused": self.fused,
            "chi2": self.chi2,
            "dof": self.dof,
        }


@lru_cache(maxsize=4)
def _canonical_grid(max_tilt_deg: float, step_deg: float, roll_step_deg: float) -> NDArray[np.float64]:
    """Rotations (G, 3, 3) whose z axis spans a cap around +z, with every roll about that axis."""
    axes = [np.array([0.0, 0.0, 1.0])]
    for tilt in np.arange(step_deg, max_tilt_deg + 1e-9, step_deg):
        k = max(int(round(360.0 * np.sin(np.radians(tilt)) / step_deg)), 3)
        t = np.radians(tilt)
        az = np.arange(k) * 2 * np.pi / k
        axes += list(np.column_stack([np.sin(t) * np.cos(az), np.sin(t) * np.sin(az), np.full(k, np.cos(t))]))
    a = np.array(axes)  # (A, 3)
    ref = np.array([1.0, 0.0, 0.0]) - a[:, :1] * a  # x projected off each axis
    ref /= np.linalg.norm(ref, axis=1, keepdims=True)
    side = np.cross(a, ref)
    rolls = np.radians(np.arange(0.0, 360.0, roll_step_deg))
    x = np.cos(rolls)[None, :, None] * ref[:, None, :] + np.sin(rolls)[None, :, None] * side[:, None, :]
    z = np.broadcast_to(a[:, None, :], x.shape)
    y = np.cross(z, x)
    R = np.stack([x, y, z], axis=-1).reshape(-1, 3, 3)
    R.setflags(write=False)
    return R


def _rotation_grid(n: NDArray, max_tilt_deg: float = 75.0, step_deg: float = 12.5,
                   roll_step_deg: float = 15.0) -> NDArray[np.float64]:
    """Rotations (G, 3, 3) whose z axis spans a cap of directions around the wall normal ``n``
    and every roll: the canonical grid carried into the wall's frame."""
    e1 = np.array([1.0, 0.0, 0.0]) - n[0] * n
    e1 /= np.linalg.norm(e1)
    R_1w = np.column_stack([e1, np.cross(n, e1), n])
    return R_1w[None] @ _canonical_grid(max_tilt_deg, step_deg, roll_step_deg)


def _grid_poses(P: NDArray, o: NDArray, b: NDArray, n: NDArray, d: float, grid: NDArray, keep: int = 3
                ) -> list[list[tuple[NDArray, NDArray, float]]]:
    """Best poses of a rotation grid for assignments sharing the same beams.

    For each rotation R the translation that best puts the beams through the wall points is
    linear (points-to-lines least squares: ``sum_k (I - m_k m_k^T) (P_k - R o_k - T) = 0`` with
    ``m_k = R b_k``), so the whole grid is scored at once for every assignment; the matrix of
    that system depends only on the beams, not on which spots are assigned to them.

    Parameters
    ----------
    P : ndarray, shape (H, K, 3)
        Wall points of the spots for H assignments of the same K beams.
    o, b : ndarray, shape (K, 3)
    grid : ndarray, shape (G, 3, 3)

    Returns
    -------
    list (H) of lists of (R, T, cost mm^2), best first, at most ``keep`` each.
    """
    m = np.einsum("gij,kj->gki", grid, b)  # (G, K, 3)
    Ro = np.einsum("gij,kj->gki", grid, o)  # (G, K, 3)
    K = o.shape[0]
    A = K * np.eye(3)[None] - np.einsum("gki,gkj->gij", m, m)  # sum_k (I - m m^T)
    try:
        Ainv = np.linalg.inv(A)
    except np.linalg.LinAlgError:
        return [[] for _ in range(P.shape[0])]
    v = P[:, None, :, :] - Ro[None]  # (H, G, K, 3)
    mv = np.einsum("gki,hgki->hgk", m, v)
    c = v.sum(axis=2) - np.einsum("gki,hgk->hgi", m, mv)  # (H, G, 3)
    T = np.einsum("gij,hgj->hgi", Ainv, c)
    w = v - T[:, :, None, :]
    t = np.einsum("gki,hgki->hgk", m, w)
    cost = np.einsum("hgki,hgki->hg", w, w) - np.einsum("hgk,hgk->hg", t, t)
    ok = (t.min(axis=2) > 0) & ((m @ n).min(axis=1) > 0)[None] & (d - T @ n > 0)
    cost = np.where(ok, cost, np.inf)
    out = []
    for h in range(P.shape[0]):
        order = np.argsort(cost[h])[:keep]
        out.append([(grid[g], T[h, g], float(cost[h, g])) for g in order if np.isfinite(cost[h, g])])
    return out


def _wall_points(camera: CameraModel, uv: NDArray, plane: Plane) -> NDArray:
    rays = camera.unproject(uv)
    nd = rays @ plane.normal
    if np.any(nd <= 1e-9):
        raise EstimationError("a spot's ray does not meet the wall")
    return rays * (plane.distance_mm / nd)[:, None]


def solve_objective_ml(
    cam1: CameraModel, rig1: BeamRig, rig2: BeamRig, obs: Observations, x0: NDArray, cam2: CameraModel | None = None,
    max_iter: int = 50,
) -> tuple[NDArray, NDArray, float, int]:
    """Joint maximum likelihood from a starting point; returns (x, covariance, chi2, dof)."""

    res = levenberg_marquardt(_Problem(cam1, rig1, rig2, obs, cam2).residuals, x0, steps=_STEPS, max_iter=max_iter)
    if not np.isfinite(res.cost):
        raise EstimationError("objective-view fit failed: beams miss the wall for every trial pose")
    JtJ = res.jacobian.T @ res.jacobian
    dof = res.residuals.size - 9
    # Rank test on the Jacobi-scaled information (parameters mix radians and millimetres).
    scale = np.sqrt(np.maximum(np.diag(JtJ), 1e-300))
    w = np.linalg.eigvalsh(JtJ / np.outer(scale, scale))
    if w[0] <= 1e-13 or dof < 0:
        raise EstimationError(
            "degenerate geometry: the spots do not fix camera 2's pose (e.g. all camera-2 beams parallel, "
            "or too few spots)")
    return res.x, np.linalg.inv(JtJ), res.cost, dof


def _check_rig2(rig2: BeamRig) -> None:
    if rig2.max_divergence_rad() < 1e-6:
        raise EstimationError("degenerate rig: all camera-2 beams are parallel, so camera 2's distance along "
                              "them cannot be observed (tilt at least one beam)")


MAX_HYPOTHESES = 5000


def _hypotheses(rig2: BeamRig, spots: Sequence[Spot], free: list[int], min_beams: int) -> list[dict[int, int]]:
    """Colour-consistent assignments {beam index -> spot index}, largest first.

    Raises
    ------
    EstimationError
        More than :data:`MAX_HYPOTHESES` assignments (too many stray spots of the beams' colours).
    """
    n_total = 1
    for color in set(rig2.colors):
        nb = sum(1 for b in rig2.beams if b.color == color)
        nc = sum(1 for k in free if spots[k].color == color)
        m = min(nb, nc)
        n_total *= int(np.prod(np.arange(nc - m + 1, nc + 1))) * int(
            np.prod(np.arange(nb - m + 1, nb + 1)) // max(int(np.prod(np.arange(1, m + 1))), 1))
    if n_total > MAX_HYPOTHESES:
        counts = {c: sum(1 for k in free if spots[k].color == c) for c in sorted(set(rig2.colors))}
        raise EstimationError(f"too many candidate spots for camera 2's beams ({counts}: {n_total} assignments); "
                              "reduce stray light or raise the detection threshold")
    per_color: dict[str, list[list[tuple[int, int]]]] = {}
    for color in sorted(set(rig2.colors)):
        beams = [i for i, b in enumerate(rig2.beams) if b.color == color]
        cands = [k for k in free if spots[k].color == color]
        m = min(len(beams), len(cands))
        opts = []
        for chosen in itertools.permutations(cands, m):
            for beam_sel in itertools.combinations(beams, m):
                opts.append(list(zip(beam_sel, chosen, strict=True)))
        per_color[color] = opts or [[]]
    out = []
    for combo in itertools.product(*per_color.values()):
        a = dict(pair for group in combo for pair in group)
        if len(a) >= min_beams:
            out.append(a)
    out.sort(key=lambda a: -len(a))
    return out


def _own_group(sv: SubjectView, rig: BeamRig) -> tuple[NDArray, NDArray, NDArray]:
    idx = np.array([rig.names.index(s.beam) for s in sv.spots])
    uv = np.array([[s.u, s.v] for s in sv.spots])
    sig = np.array([s.sigma_px for s in sv.spots])
    return idx, uv, sig


def _spot_group(a: dict[int, int], spots: Sequence[Spot], floor: float) -> tuple[NDArray, NDArray, NDArray]:
    idx = np.array(sorted(a))
    uv = np.array([[spots[a[i]].u, spots[a[i]].v] for i in idx]).reshape(-1, 2)
    sig = np.sqrt(np.array([spots[a[i]].sigma_px for i in idx]) ** 2 + floor**2)
    return idx, uv, sig


def _distinct(starts: list[tuple[NDArray, NDArray]], min_rot_deg: float = 15.0, min_shift_mm: float = 100.0,
              limit: int = 6) -> list[tuple[NDArray, NDArray]]:
    """The best grid poses that differ from each other (rotation or position): one start per basin."""
    out: list[tuple[NDArray, NDArray]] = []
    for R, T in starts:
        if all(np.degrees(np.arccos(np.clip((np.trace(R.T @ R2) - 1) / 2, -1, 1))) > min_rot_deg
               or np.linalg.norm(T - T2) > min_shift_mm for R2, T2 in out):
            out.append((R, T))
            if len(out) >= limit:
                break
    return out


def _model(cam1: CameraModel, rig1: BeamRig, rig2: BeamRig, obs: Observations, cam2: CameraModel | None = None
           ) -> BatchModel:
    """The batched joint model of one set of observations."""
    i1, uv1, s1 = obs.c1_own
    i2, uv2, s2 = obs.c1_other
    m = BatchModel(cam1, rig1.origins[i1], rig1.directions[i1], uv1, 1.0 / s1,
                   rig2.origins[i2], rig2.directions[i2], uv2, 1.0 / s2)
    if cam2 is not None and (obs.c2_own is not None or obs.c2_other is not None):
        m.cam2 = cam2
        if obs.c2_own is not None:
            j, uv, sg = obs.c2_own
            m.o_c2own, m.b_c2own, m.uv_c2own, m.w_c2own = rig2.origins[j], rig2.directions[j], uv, 1.0 / sg
        if obs.c2_other is not None:
            j, uv, sg = obs.c2_other
            m.o_c2oth, m.b_c2oth, m.uv_c2oth, m.w_c2oth = rig1.origins[j], rig1.directions[j], uv, 1.0 / sg
    return m


def _covariance(J: NDArray) -> NDArray:
    JtJ = J.T @ J
    scale = np.sqrt(np.maximum(np.diag(JtJ), 1e-300))
    w = np.linalg.eigvalsh(JtJ / np.outer(scale, scale))
    if w[0] <= 1e-13:
        raise EstimationError("degenerate geometry: the spots do not fix camera 2's pose (e.g. all camera-2 "
                              "beams parallel, or too few spots)")
    return np.linalg.inv(JtJ)


def _same_solution(x1: NDArray, x2: NDArray, cov: NDArray) -> bool:
    """Whether two solutions lie in the same basin: closer than 5 marginal standard deviations
    (at least 2 deg and 20 mm) in rotation and position. The cost valley along which camera 2's
    tilt trades against its sideways position is long and curved, so a Mahalanobis distance
    linearised at one end would split one basin in two."""
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    R1, R2 = Rotation.from_rotvec(x1[3:6]), Rotation.from_rotvec(x2[3:6])
    dang = float((R1.inv() * R2).magnitude())
    rot_tol = max(5.0 * float(np.linalg.norm(sd[3:6])), np.radians(2.0))
    pos_tol = max(5.0 * float(np.linalg.norm(sd[6:9])), 20.0)
    return dang < rot_tol and float(np.linalg.norm(x1[6:9] - x2[6:9])) < pos_tol


@dataclass
class _Cand:
    """A candidate solution: its assignment of camera 2's spots in camera 1's image, the
    parameters, the cost and Jacobian at them, and its observations."""

    chi2: float
    assignment: dict[int, int]
    x: NDArray
    J: NDArray
    obs: Observations


def _cal_sigma(rig: BeamRig, idx: NDArray, O: NDArray, B: NDArray, n: NDArray, d: float, to_cam: Callable,
               f_px: float) -> NDArray:
    """Image spread (px) of spots from the beams' calibration uncertainty."""
    if len(idx) == 0:
        return np.zeros(0)
    beams = [rig.beams[int(i)] for i in idx]
    if not any(b.direction_std_rad or b.origin_std_mm for b in beams):
        return np.zeros(len(idx))
    t = (d - O @ n) / (B @ n)
    X = to_cam(O + t[:, None] * B)
    lat = np.array([b.lateral_std_mm(tk) for b, tk in zip(beams, t, strict=True)])
    return lat * f_px / np.maximum(X[:, 2], 1e-9)


def _inflate(obs: Observations, base: Observations, x: NDArray, cam1: CameraModel, rig1: BeamRig, rig2: BeamRig,
             cam2: CameraModel | None) -> Observations:
    """``base``'s observation sigmas with the beams' calibration spread at ``x`` added."""
    n = normal_from_angles(x[0], x[1])
    d = float(x[2])
    R = Rotation.from_rotvec(x[3:6]).as_matrix()
    T = x[6:9]

    def grow(g: tuple | None, extra: NDArray) -> tuple | None:
        if g is None:
            return None
        return g[0], g[1], np.sqrt(g[2] ** 2 + extra**2)

    ident = lambda X: X  # noqa: E731
    to2 = lambda X: (X - T) @ R  # noqa: E731
    i, _, _ = base.c1_own
    own = grow(base.c1_own, _cal_sigma(rig1, i, rig1.origins[i], rig1.directions[i], n, d, ident, cam1.fx))
    i, _, _ = base.c1_other
    oth = grow(base.c1_other, _cal_sigma(rig2, i, rig2.origins[i] @ R.T + T, rig2.directions[i] @ R.T, n, d, ident,
                                         cam1.fx))
    c2own = c2oth = None
    if cam2 is not None and base.c2_own is not None:
        i = base.c2_own[0]
        c2own = grow(base.c2_own, _cal_sigma(rig2, i, rig2.origins[i] @ R.T + T, rig2.directions[i] @ R.T, n, d, to2,
                                             cam2.fx))
    if cam2 is not None and base.c2_other is not None:
        i = base.c2_other[0]
        c2oth = grow(base.c2_other, _cal_sigma(rig1, i, rig1.origins[i], rig1.directions[i], n, d, to2, cam2.fx))
    del obs
    return Observations(own, oth, c2own, c2oth)  # type: ignore[arg-type]


def _polish(c: _Cand, cam1: CameraModel, rig1: BeamRig, rig2: BeamRig, cam2: CameraModel | None,
            calibrated_noise: bool = True) -> _Cand:
    """Refine a candidate to full convergence, with the calibration spread in the noise."""
    obs = _inflate(c.obs, c.obs, c.x, cam1, rig1, rig2, cam2) if calibrated_noise else c.obs
    r = batch_lm(_model(cam1, rig1, rig2, obs, cam2), c.x[None], max_iter=100, tol=1e-10, atol=1e-4)
    if not np.isfinite(r.cost[0]):
        return c
    return _Cand(float(r.cost[0]), c.assignment, r.x[0], r.jacobian[0], obs)


def _representatives(cands: list[_Cand]) -> list[_Cand]:
    """One candidate per basin (candidates sorted best first)."""
    reps: list[_Cand] = []
    for c in cands:
        try:
            cov = _covariance(c.J)
        except EstimationError:
            cov = np.diag(np.full(9, 1e6))
        if not any(r.assignment == c.assignment and _same_solution(c.x, r.x, cov) for r in reps):
            reps.append(c)
    return reps


def _cam1_candidates(cam1: CameraModel, rig1: BeamRig, rig2: BeamRig, sv: SubjectView, own: tuple,
                     hyps: list[dict[int, int]], spots1: Sequence[Spot], floor: float, starts: int) -> list[_Cand]:
    """Candidates from camera 1's image alone: a rotation grid scores every assignment, the
    survivors are optimised from distinct starts in one batch."""
    plane = sv.plane
    grid = _rotation_grid(plane.normal)
    groups: dict[tuple[int, ...], list[tuple[dict[int, int], tuple]]] = {}
    for a in hyps:
        grp = _spot_group(a, spots1, floor)
        groups.setdefault(tuple(int(i) for i in grp[0]), []).append((a, grp))
    out: list[_Cand] = []
    for beams_t, members in groups.items():
        beams = np.array(beams_t)
        kept, P = [], []
        for a, grp in members:
            try:
                P.append(_wall_points(cam1, grp[1], plane))
                kept.append((a, grp))
            except EstimationError:
                continue
        if not kept:
            continue
        poses = []
        chunk = max(1, int(2e6 // (grid.shape[0] * len(beams) * 3)))  # bound the (H, G, K, 3) arrays
        for c0 in range(0, len(P), chunk):
            poses += _grid_poses(np.array(P[c0:c0 + chunk]), rig2.origins[beams], rig2.directions[beams],
                                 plane.normal, plane.distance_mm, grid, keep=80)
        kept3 = [(a, grp, ps) for (a, grp), ps in zip(kept, poses, strict=True) if ps]
        if not kept3:
            continue
        # Wrong assignments fit the beams' lines orders of magnitude worse than the right one
        # already on the grid: keep those within a factor 100 of the best.
        g_min = min(ps[0][2] for _, _, ps in kept3)
        kept3 = [h for h in kept3 if h[2][0][2] <= max(100.0 * g_min, g_min + 1.0)]
        uv = np.array([grp[1] for _, grp, _ in kept3])
        w = np.array([1.0 / grp[2] for _, grp, _ in kept3])
        i1, uv1, s1 = own
        model = BatchModel(cam1, rig1.origins[i1], rig1.directions[i1], uv1, 1.0 / s1,
                           rig2.origins[beams], rig2.directions[beams], uv, w)
        X0, sel = [], []
        for h, (_a, _grp, ps) in enumerate(kept3):
            best_R, best_T = ps[0][0], ps[0][1]
            # The best grid pose, its mirror (camera 2's tilt reflected about the wall normal:
            # the second minimum of nearly parallel beams), and other distinct grid poses.
            seeds = [(best_R, best_T), _mirror(best_R, best_T, plane)]
            seeds += [(R_, T_) for R_, T_, _ in ps[1:]]
            for R, T in _distinct(seeds, limit=starts):
                X0.append(np.concatenate([sv.params, Rotation.from_matrix(R).as_rotvec(), T]))
                sel.append(h)
        sel_a = np.array(sel)
        last: dict[str, Any] = {"cost": None}

        def joined(X: NDArray, cost: NDArray, J: NDArray, sel_a: NDArray = sel_a, last: dict = last) -> NDArray:
            """Rows that add nothing: inside the best row's basin (same assignment), or settled
            (less than 1 % progress in 5 iterations) in a basin far worse than the best."""
            b = int(np.argmin(cost))
            prev = last["cost"]
            last["cost"] = cost.copy()
            settled = np.zeros(len(cost), bool)
            if prev is not None:
                settled = (cost > max(10.0 * cost[b], cost[b] + 100.0)) & (cost > 0.99 * prev)
            try:
                cov = _covariance(J[b])
            except EstimationError:
                return settled
            same = np.array([k != b and sel_a[k] == sel_a[b] and _same_solution(X[k], X[b], cov)
                             for k in range(len(cost))])
            return same | settled

        # Basins are told apart by chi^2 differences of order 1: stop at 0.01.
        res = batch_lm(model, np.array(X0), sel_a, stop=joined, atol=1e-2)
        for k in range(len(X0)):
            if np.isfinite(res.cost[k]):
                a, grp, _ = kept3[sel[k]]
                out.append(_Cand(float(res.cost[k]), a, res.x[k], res.jacobian[k], Observations(own, grp)))
    out.sort(key=lambda c: c.chi2)
    return out


def _mirror(R: NDArray, T: NDArray, plane: Plane) -> tuple[NDArray, NDArray]:
    """Camera 2's pose with its optical axis reflected about the wall normal, aimed at the same
    wall point from the same distance along the axis."""
    n = plane.normal
    a = R[:, 2]
    am = 2.0 * float(a @ n) * n - a
    s = (plane.distance_mm - float(n @ T)) / max(float(n @ a), 1e-9)
    C = T + s * a
    v = np.cross(a, am)
    sn, cs = float(np.linalg.norm(v)), float(a @ am)
    if sn < 1e-12:
        return R, T
    rot = Rotation.from_rotvec(v / sn * np.arctan2(sn, cs)).as_matrix()
    return rot @ R, C - s * am


def _kabsch(q: NDArray, p: NDArray) -> tuple[NDArray, NDArray]:
    """Rotation and translation with p ~ R q + T (least squares, no scale)."""
    cq, cp = q.mean(axis=0), p.mean(axis=0)
    U, _, Vt = np.linalg.svd((q - cq).T @ (p - cp))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return R, cp - R @ cq


def _fused_candidates(cam1: CameraModel, rig1: BeamRig, rig2: BeamRig, sv: SubjectView, own: tuple,
                      hyps: list[dict[int, int]], spots1: Sequence[Spot], cam2: CameraModel, spots2: Sequence[Spot],
                      floor: float, gate_px: float) -> list[_Cand]:
    """Candidates when camera 2's image is available: camera 2's subject view gives its own
    spots in 3D in its frame; camera 1 sees the same spots on the wall in its frame; for each
    assignment, absolute orientation between the two point sets is the pose in closed form."""
    try:
        sv2 = estimate_subject(cam2, rig2, spots2, gate_px=gate_px, sigma_floor_px=floor, camera_name="cam2")
    except EstimationError:
        return []
    names = [s.beam for s in sv2.spots]
    idx2 = np.array([rig2.names.index(nm) for nm in names])
    X2 = _hits(rig2.origins[idx2], rig2.directions[idx2], sv2.plane.normal, sv2.plane.distance_mm)
    if X2 is None:
        return []
    c2own = (idx2, np.array([[s.u, s.v] for s in sv2.spots]), np.array([s.sigma_px for s in sv2.spots]))
    scored = []
    for a in hyps:
        common = [int(i) for i in idx2 if int(i) in a]
        if len(common) < 3:
            continue
        uv = np.array([[spots1[a[i]].u, spots1[a[i]].v] for i in common])
        try:
            P = _wall_points(cam1, uv, sv.plane)
        except EstimationError:
            continue
        q = X2[[list(idx2).index(i) for i in common]]
        R, T = _kabsch(q, P)
        rms = float(np.sqrt(np.mean(np.sum((q @ R.T + T - P) ** 2, axis=1))))
        scored.append((rms, a, R, T))
    if not scored:
        return []
    scored.sort(key=lambda s: s[0])
    best = scored[0][0]
    out = []
    for rms, a, R, T in scored:
        if rms > max(10.0 * best, best + 5.0):
            break
        x0 = np.concatenate([sv.params, Rotation.from_matrix(R).as_rotvec(), T])
        grp = _spot_group(a, spots1, floor)
        c2oth = _predicted_matches(rig1, x0, cam2, spots2, gate_px, floor, to_cam2=True)
        obs = Observations(own, grp, c2own, c2oth)
        r = batch_lm(_model(cam1, rig1, rig2, obs, cam2), x0[None], max_iter=100)
        if np.isfinite(r.cost[0]):
            out.append(_Cand(float(r.cost[0]), a, r.x[0], r.jacobian[0], obs))
    out.sort(key=lambda c: c.chi2)
    return out


def estimate_objective(
    cam1: CameraModel,
    rig1: BeamRig,
    rig2: BeamRig,
    spots1: Sequence[Spot],
    *,
    method: str = "ml",
    cam2: CameraModel | None = None,
    spots2: Sequence[Spot] | None = None,
    gate_px: float = 4.0,
    sigma_floor_px: float = 0.02,
    min_beams: int | None = None,
    starts_per_hypothesis: int = 3,
) -> ObjectiveView:
    """Camera 2's pose from camera 1's image (and optionally camera 2's).

    Parameters
    ----------
    cam1 : CameraModel
    rig1, rig2 : BeamRig
        Camera 1's and camera 2's beams (each in its camera's frame); a calibrated rig's
        uncertainties enter the noise model.
    spots1 : sequence of Spot
        Spots detected in camera 1's image (its own and camera 2's).
    method : {"ml", "paper"}
    cam2, spots2 : optional
        Camera 2's model and the spots detected in its image: fusion.
    gate_px : float
        How far a spot may lie from a camera's own beam's image (subject-view assignment).
    min_beams : int, optional
        Fewest camera-2 spots to accept (default: all of rig2's beams, at most 4).
    starts_per_hypothesis : int
        Distinct starting poses per surviving assignment (the cost has a second, mirrored
        minimum when the beams are nearly parallel).

    Raises
    ------
    EstimationError
        Too few spots, ambiguous correspondence or pose, degenerate rig or geometry.
    """
    if method not in ("ml", "paper"):
        raise InputError(f"unknown method {method!r}; choose from ('ml', 'paper')")
    if (cam2 is None) != (spots2 is None):
        raise InputError("fusion needs both camera 2's model and its image")
    _check_rig2(rig2)
    sv = estimate_subject(cam1, rig1, spots1, method="ml", gate_px=gate_px, sigma_floor_px=sigma_floor_px)
    used = {(s.u, s.v) for s in sv.spots}
    free = [k for k, s in enumerate(spots1) if (s.u, s.v) not in used]
    need = min_beams if min_beams is not None else min(len(rig2), 4)
    hyps = _hypotheses(rig2, spots1, free, need)
    if not hyps:
        counts = {c: sum(1 for k in free if spots1[k].color == c) for c in sorted(set(rig2.colors))}
        raise EstimationError(f"too few spots of camera 2's beams in camera 1's image: need {need}, have {counts}")
    best_n = len(hyps[0])
    hyps = [a for a in hyps if len(a) == best_n]
    own = _own_group(sv, rig1)
    if method == "paper":
        return _paper_view(cam1, rig1, rig2, sv, own, hyps, spots1, sigma_floor_px)
    fused = cam2 is not None and spots2 is not None
    cands: list[_Cand] = []
    if fused:
        cands = _fused_candidates(cam1, rig1, rig2, sv, own, hyps, spots1, cam2, spots2, sigma_floor_px, gate_px)
    if not cands:
        cands = _cam1_candidates(cam1, rig1, rig2, sv, own, hyps, spots1, sigma_floor_px, starts_per_hypothesis)
        if fused and cands:
            cands = [_Cand(c.chi2, c.assignment, c.x, c.J, _observations(own, c.assignment, spots1, sigma_floor_px,
                                                                        cam2, rig1, rig2, spots2, c.x, gate_px))
                     for c in _representatives(cands)[:3]]
    if not cands:
        raise EstimationError("no assignment of camera 2's spots to its beams gives a valid pose")
    c2 = cam2 if fused else None
    best0 = cands[0].chi2
    # Refine those that matter (the winner and any competitor) with the calibration spread.
    cands = [_polish(c, cam1, rig1, rig2, c2) for c in _representatives(cands)[:4]
             if c.chi2 <= max(10.0 * best0, best0 + 100.0)]
    cands.sort(key=lambda c: c.chi2)
    reps = _representatives(cands)
    best = reps[0]
    cov = _covariance(best.J)
    for o in reps[1:]:
        if o.chi2 <= max(3.0 * best.chi2, best.chi2 + 16.0):
            what = "correspondence of camera 2's spots" if o.assignment != best.assignment else "pose (two minima)"
            raise EstimationError(
                f"ambiguous {what}: two solutions fit about equally well (chi2 {best.chi2:.1f} and {o.chi2:.1f}; "
                f"camera 2 at {np.round(best.x[6:9], 1).tolist()} or {np.round(o.x[6:9], 1).tolist()} mm)")
    x, a, obs_best, chi2 = best.x, best.assignment, best.obs, best.chi2
    dof = best.J.shape[0] - 9
    spots_out = list(sv.spots) + [
        AssignedSpot(rig2.beams[i].name, spots1[k].color, spots1[k].u, spots1[k].v,
                     float(np.hypot(spots1[k].sigma_px, sigma_floor_px)), "cam1") for i, k in sorted(a.items())]
    for grp, rig in ((obs_best.c2_own, rig2), (obs_best.c2_other, rig1)):
        if grp is not None:
            for i, (u, v), sg in zip(*grp, strict=True):
                spots_out.append(AssignedSpot(rig.beams[int(i)].name, rig.beams[int(i)].color, float(u), float(v),
                                              float(sg), "cam2"))
    pose = pose_from_params(x)
    return ObjectiveView(pose, plane_from_params(x[:3], "cam1"), x, cov, tuple(spots_out), method, fused,
                         float(chi2), int(dof))


def _paper_view(cam1: CameraModel, rig1: BeamRig, rig2: BeamRig, sv: SubjectView, own: tuple,
                hyps: list[dict[int, int]], spots1: Sequence[Spot], floor: float) -> ObjectiveView:
    """The published closed forms for every assignment; the one whose pose reprojects camera
    2's spots best is kept (ambiguous if another is about as good). Its covariance is the
    linear propagation of the spot noise through the closed forms."""
    scored = []
    for a in hyps:
        grp = _spot_group(a, spots1, floor)
        obs = Observations(own, grp)
        try:
            x = solve_objective_paper(cam1, rig1, rig2, obs)
        except EstimationError as exc:
            scored.append((np.inf, a, None, str(exc)))
            continue
        r = joint_residuals(x, cam1, rig1, rig2, obs)
        scored.append((float(r @ r) if np.all(np.isfinite(r)) else np.inf, a, x, ""))
    scored.sort(key=lambda t: t[0])
    if not scored or not np.isfinite(scored[0][0]):
        why = scored[0][3] if scored else "no assignment"
        raise EstimationError(f"the paper method found no pose: {why}")
    chi2, a, x, _ = scored[0]
    if len(scored) > 1 and np.isfinite(scored[1][0]) and scored[1][0] <= max(3.0 * chi2, chi2 + 16.0):
        raise EstimationError(f"ambiguous correspondence of camera 2's spots for the paper method (chi2 {chi2:.1f} "
                              f"and {scored[1][0]:.1f})")
    grp = _spot_group(a, spots1, floor)
    obs = Observations(own, grp)
    # Linear propagation of the spot noise through the closed forms.
    uv = grp[1].ravel().copy()
    J = np.zeros((9, uv.size))
    h = 1e-3
    for k in range(uv.size):
        q = uv.copy()
        q[k] += h
        try:
            xk = solve_objective_paper(cam1, rig1, rig2, Observations(own, (grp[0], q.reshape(-1, 2), grp[2])))
        except EstimationError:
            xk = x
        J[:, k] = (xk - x) / h
    cov = J @ np.diag(np.repeat(grp[2] ** 2, 2)) @ J.T
    spots_out = list(sv.spots) + [
        AssignedSpot(rig2.beams[i].name, spots1[k].color, spots1[k].u, spots1[k].v,
                     float(np.hypot(spots1[k].sigma_px, floor)), "cam1") for i, k in sorted(a.items())]
    del obs
    return ObjectiveView(pose_from_params(x), plane_from_params(x[:3], "cam1"), x, cov, tuple(spots_out), "paper",
                         False, float(chi2), int(2 * (len(own[0]) + len(grp[0])) - 9))


def _predicted_matches(rig: BeamRig, x: NDArray, cam2: CameraModel, spots2: Sequence[Spot], gate_px: float,
                       floor: float, to_cam2: bool) -> tuple[NDArray, NDArray, NDArray]:
    """Spots in camera 2's image matched to ``rig``'s beams by predicting where they fall at
    the pose ``x`` (nearest spot of the beam's colour within a generous gate: the pose is only
    approximate; the fit decides)."""
    n = normal_from_angles(x[0], x[1])
    R = Rotation.from_rotvec(x[3:6]).as_matrix()
    T = x[6:9]
    if to_cam2:
        X = _hits(rig.origins, rig.directions, n, x[2])
        X = None if X is None else (X - T) @ R
    else:
        X = _hits(rig.origins, rig.directions, R.T @ n, x[2] - float(n @ T))
    if X is None:
        return _empty()
    front = X[:, 2] > 0
    pred = cam2.project(X, allow_behind=True)
    idx, uv, sig = [], [], []
    taken: set[int] = set()
    for i, b in enumerate(rig.beams):
        if not front[i] or not cam2.in_image(pred[i:i + 1])[0]:
            continue
        best, bd = None, np.inf
        for k, s in enumerate(spots2):
            if s.color != b.color or k in taken:
                continue
            dd = float(np.hypot(s.u - pred[i, 0], s.v - pred[i, 1]))
            if dd < bd:
                best, bd = k, dd
        if best is not None and bd < max(30.0 * gate_px, 0.05 * cam2.width):
            taken.add(best)
            idx.append(i)
            uv.append([spots2[best].u, spots2[best].v])
            sig.append(float(np.hypot(spots2[best].sigma_px, floor)))
    if not idx:
        return _empty()
    return np.array(idx), np.array(uv), np.array(sig)


def _observations(own: tuple, a: dict[int, int], spots1: Sequence[Spot], floor: float, cam2: CameraModel,
                  rig1: BeamRig, rig2: BeamRig, spots2: Sequence[Spot], x0: NDArray, gate_px: float) -> Observations:
    """The joint model's observations for one assignment, camera 2's spots matched by prediction."""
    grp = _spot_group(a, spots1, floor)
    return Observations(own, grp, _predicted_matches(rig2, x0, cam2, spots2, gate_px, floor, False),
                        _predicted_matches(rig1, x0, cam2, spots2, gate_px, floor, True))


# ------------------------------------------------------------------------------------ paper
def _rot(axis: int, a: float) -> NDArray:
    v = np.zeros(3)
    v[axis] = a
    return Rotation.from_rotvec(v).as_matrix()


def solve_objective_paper(cam1: CameraModel, rig1: BeamRig, rig2: BeamRig, obs: Observations) -> NDArray:
    """Our reading of the published closed forms (see docs/inspect.md); returns the 9 parameters.

    Needs camera 2's rig to have 3 beams parallel to its axis at three corners of a rectangle
    centred on the axis (quadrants 1, 2, 4) and at least one tilted beam. All spots are mapped
    to the wall with pinhole rays (no distortion correction, as published).
    """
    own_idx, own_uv, _ = obs.c1_own
    if len(own_idx) < 3:
        raise EstimationError("the paper method needs camera 1's 3 own spots")
    p_plane = solve_subject_paper(cam1, rig1.subset([rig1.names[i] for i in own_idx]), own_uv)
    plane = plane_from_params(p_plane)
    n = plane.normal
    idx, uv, _ = obs.c1_other
    xn = np.column_stack([(uv[:, 0] - cam1.cx) / cam1.fx, (uv[:, 1] - cam1.cy) / cam1.fy, np.ones(len(uv))])
    P = xn * (plane.distance_mm / (xn @ n))[:, None]
    by_beam = {int(i): P[k] for k, i in enumerate(idx)}
    z = np.array([0.0, 0.0, 1.0])
    par = [i for i, b in enumerate(rig2.beams) if np.allclose(b.direction, z, atol=1e-9)]
    tilted = [i for i, b in enumerate(rig2.beams) if i not in par]
    o = rig2.origins
    corner = next((i for i in par if o[i, 0] > 0 and o[i, 1] < 0), None)  # quadrant 1
    q2 = next((i for i in par if o[i, 0] < 0 and o[i, 1] < 0), None)
    q4 = next((i for i in par if o[i, 0] > 0 and o[i, 1] > 0), None)
    if len(par) != 3 or None in (corner, q2, q4) or not tilted:
        raise EstimationError("the paper method needs camera 2's rig of 3 parallel beams in quadrants 1, 2, 4 "
                              "and at least one tilted beam")
    if any(i not in by_beam for i in (corner, q2, q4)):
        raise EstimationError("the paper method needs the spots of all 3 parallel beams")
    PA, PB, PC = by_beam[corner], by_beam[q2], by_beam[q4]
    sx = float(np.linalg.norm(o[corner] - o[q2]))
    sy = float(np.linalg.norm(o[corner] - o[q4]))
    # Wall frame: e1 = camera 1's x projected on the wall, e2 = n x e1, normal n.
    e1 = np.array([1.0, 0.0, 0.0]) - n[0] * n
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    R_1w = np.column_stack([e1, e2, n])
    # theta_z: the line through markers 1 and 3 (quadrant 1 and quadrant 4: camera 2's y axis).
    side = (PC - PA) @ R_1w
    theta_z = float(np.arctan2(-side[0], side[1]))
    # theta_x, theta_y from the marker spacings compared with the aligned case (unsigned).
    cy_ = min(sx / max(float(np.linalg.norm(PA - PB)), 1e-9), 1.0)
    cx_ = min(sy / max(float(np.linalg.norm(PA - PC)), 1e-9), 1.0)
    ay, ax = float(np.arccos(cy_)), float(np.arccos(cx_))
    centre = 0.5 * (PB + PC)  # intersection of the diagonals (with the virtual fourth marker)
    best = None
    for sgx, sgy in itertools.product((1, -1), (1, -1)):
        R = R_1w @ _rot(2, theta_z) @ _rot(0, sgx * ax) @ _rot(1, sgy * ay)
        axis = R @ z
        # z from the tilted beams: offset of each tilted spot from where a parallel beam from the
        # same origin would land, over the tangent of its tilt.
        ranges = []
        for i in tilted:
            if i not in by_beam:
                continue
            tilt = float(np.arccos(np.clip(rig2.beams[i].direction @ z, -1, 1)))
            virtual = centre + R @ np.array([o[i, 0], o[i, 1], 0.0])
            virtual = virtual - ((virtual - centre) @ n) * n
            ranges.append(float(np.linalg.norm(by_beam[i] - virtual)) / np.tan(tilt))
        if not ranges:
            raise EstimationError("the paper method needs the spot of at least one tilted beam")
        rng_ = float(np.mean(ranges))
        T = centre - rng_ * axis
        x = np.concatenate([p_plane, Rotation.from_matrix(R).as_rotvec(), T])
        r = joint_residuals(x, cam1, rig1, rig2, Observations(_empty(), obs.c1_other))
        cost = float(r @ r) if np.all(np.isfinite(r)) else np.inf
        if best is None or cost < best[0]:
            best = (cost, x)
    return best[1]
