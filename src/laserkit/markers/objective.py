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
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from laserkit.camera import CameraModel
from laserkit.errors import EstimationError, InputError
from laserkit.geometry import Plane, Pose, rodrigues
from laserkit.laser.spots import Spot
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


def joint_residuals(
    x: NDArray, cam1: CameraModel, rig1: BeamRig, rig2: BeamRig, obs: Observations, cam2: CameraModel | None = None,
) -> NDArray[np.float64]:
    """Normalised reprojection residuals of all observations for parameters ``x`` (9,).

    Returns an array of infinities when a beam would miss the wall or a spot fall behind a
    camera (the solver rejects such steps).
    """
    m = obs.count() * 2
    bad = np.full(m, np.inf)
    if not np.all(np.isfinite(x)):
        return bad
    n = normal_from_angles(x[0], x[1])
    d = float(x[2])
    R = rodrigues(x[3:6])
    T = x[6:9]
    out = []
    idx, uv, sig = obs.c1_own
    if len(idx):
        X = _hits(rig1.origins[idx], rig1.directions[idx], n, d)
        if X is None or np.any(X[:, 2] <= 0):
            return bad
        out.append(((cam1.project_raw(X) - uv) / sig[:, None]).ravel())
    idx, uv, sig = obs.c1_other
    if len(idx):
        X = _hits(rig2.origins[idx] @ R.T + T, rig2.directions[idx] @ R.T, n, d)
        if X is None or np.any(X[:, 2] <= 0):
            return bad
        out.append(((cam1.project_raw(X) - uv) / sig[:, None]).ravel())
    if obs.c2_own is not None or obs.c2_other is not None:
        if cam2 is None:
            raise InputError("fused observations need camera 2's model")
        n2 = R.T @ n
        d2 = d - float(n @ T)
        if d2 <= 0:
            return bad
        if obs.c2_own is not None and len(obs.c2_own[0]):
            idx, uv, sig = obs.c2_own
            X = _hits(rig2.origins[idx], rig2.directions[idx], n2, d2)
            if X is None or np.any(X[:, 2] <= 0):
                return bad
            out.append(((cam2.project_raw(X) - uv) / sig[:, None]).ravel())
        if obs.c2_other is not None and len(obs.c2_other[0]):
            idx, uv, sig = obs.c2_other
            X1 = _hits(rig1.origins[idx], rig1.directions[idx], n, d)
            if X1 is None:
                return bad
            X = (X1 - T) @ R
            if np.any(X[:, 2] <= 0):
                return bad
            out.append(((cam2.project_raw(X) - uv) / sig[:, None]).ravel())
    return np.concatenate(out) if out else np.zeros(0)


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
        return np.sqrt(np.diag(self.covariance)[6:9])

    def rotation_std_rad(self) -> NDArray[np.float64]:
        """Standard deviations of the rotation vector's components (small-angle: about camera 1's axes)."""
        return np.sqrt(np.diag(self.covariance)[3:6])

    def to_dict(self) -> dict[str, Any]:
        rx, ry, rz = Rotation.from_matrix(self.cam1_from_cam2.R).as_euler("xyz")
        return {
            "cam1_from_cam2": self.cam1_from_cam2.to_list(),
            "position_mm": [float(v) for v in self.position_mm],
            "rotation_xyz_deg": [float(np.degrees(a)) for a in (rx, ry, rz)],
            "plane": self.plane.to_dict(),
            "std": {"position_mm": [float(v) for v in self.position_std_mm()],
                    "rotation_deg": [float(np.degrees(v)) for v in self.rotation_std_rad()]},
            "spots": [s.to_dict() for s in self.spots],
            "method": self.method,
            "fused": self.fused,
            "chi2": self.chi2,
            "dof": self.dof,
        }


def _rotation_grid(n: NDArray, max_tilt_deg: float = 75.0, step_deg: float = 12.0,
                   roll_step_deg: float = 15.0) -> NDArray[np.float64]:
    """Rotations (G, 3, 3) whose z axis spans a cap of directions around ``n`` and every roll."""
    e1 = np.array([1.0, 0.0, 0.0]) - n[0] * n
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(n, e1)
    axes = [n]
    for tilt in np.arange(step_deg, max_tilt_deg + 1e-9, step_deg):
        k = max(int(round(360.0 * np.sin(np.radians(tilt)) / step_deg)), 3)
        for az in np.arange(k) * 2 * np.pi / k:
            t = np.radians(tilt)
            axes.append(np.cos(t) * n + np.sin(t) * (np.cos(az) * e1 + np.sin(az) * e2))
    out = []
    for a in axes:
        ref = e1 - (e1 @ a) * a
        ref /= np.linalg.norm(ref)
        for roll in np.radians(np.arange(0.0, 360.0, roll_step_deg)):
            x = np.cos(roll) * ref + np.sin(roll) * np.cross(a, ref)
            out.append(np.column_stack([x, np.cross(a, x), a]))
    return np.array(out)


def _grid_poses(P: NDArray, o: NDArray, b: NDArray, n: NDArray, d: float, grid: NDArray, keep: int = 3
                ) -> list[tuple[NDArray, NDArray, float]]:
    """Best poses of a rotation grid for one assignment: for each rotation R the translation
    that best puts the beams through the wall points is linear (points-to-lines least squares),
    so the whole grid is scored at once; returns the ``keep`` best (R, T, cost mm^2)."""
    m = np.einsum("gij,kj->gki", grid, b)  # (G, K, 3) beam directions in camera 1
    v = P[None] - np.einsum("gij,kj->gki", grid, o)  # (G, K, 3)
    eye = np.eye(3)
    proj = eye[None, None] - m[..., :, None] * m[..., None, :]  # (G, K, 3, 3)
    A = proj.sum(axis=1)
    c = np.einsum("gkij,gkj->gi", proj, v)
    try:
        T = np.linalg.solve(A, c[..., None])[..., 0]
    except np.linalg.LinAlgError:
        return []
    w = v - T[:, None, :]
    t = np.einsum("gki,gki->gk", m, w)
    perp = w - t[..., None] * m
    cost = np.einsum("gki,gki->g", perp, perp)
    ok = (t.min(axis=1) > 0) & ((m @ n).min(axis=1) > 0) & (d - T @ n > 0)
    cost = np.where(ok, cost, np.inf)
    order = np.argsort(cost)[:keep]
    return [(grid[g], T[g], float(cost[g])) for g in order if np.isfinite(cost[g])]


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

    def fun(x: NDArray) -> NDArray:
        return joint_residuals(x, cam1, rig1, rig2, obs, cam2)

    res = levenberg_marquardt(fun, x0, steps=_STEPS, max_iter=max_iter)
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


def _hypotheses(rig2: BeamRig, spots: Sequence[Spot], free: list[int], min_beams: int) -> list[dict[int, int]]:
    """Colour-consistent assignments {beam index -> spot index}, largest first."""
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
    keep: int = 3,
) -> ObjectiveView:
    """Camera 2's pose from camera 1's image (and optionally camera 2's).

    Parameters
    ----------
    cam1 : CameraModel
    rig1, rig2 : BeamRig
        Camera 1's and camera 2's beams (each in its camera's frame).
    spots1 : sequence of Spot
        Spots detected in camera 1's image (its own and camera 2's).
    method : {"ml", "paper"}
    cam2, spots2 : optional
        Camera 2's model and the spots detected in its image: fusion.
    min_beams : int, optional
        Fewest camera-2 spots to accept (default: all of rig2's beams, or 4 if it has more).
    keep : int
        Hypotheses refined jointly after scoring.

    Raises
    ------
    EstimationError
        Too few spots, ambiguous correspondence, degenerate rig or geometry.
    """
    if method not in ("ml", "paper"):
        raise InputError(f"unknown method {method!r}; choose from ('ml', 'paper')")
    if (cam2 is None) != (spots2 is None):
        raise InputError("fusion needs both camera 2's model and its image")
    _check_rig2(rig2)
    sv = estimate_subject(cam1, rig1, spots1, method="ml", gate_px=gate_px, sigma_floor_px=sigma_floor_px)
    used = {(s.u, s.v) for s in sv.spots}
    free = [k for k, s in enumerate(spots1) if (s.u, s.v) not in used]
    need = min_beams if min_beams is not None else min(len(rig2), 4 if len(rig2) > 4 else len(rig2))
    hyps = _hypotheses(rig2, spots1, free, need)
    if not hyps:
        counts = {c: sum(1 for k in free if spots1[k].color == c) for c in sorted(set(rig2.colors))}
        raise EstimationError(f"too few spots of camera 2's beams in camera 1's image: need {need}, have {counts}")
    own = _own_group(sv, rig1)
    x_plane = sv.params
    plane = sv.plane
    grid = _rotation_grid(plane.normal)
    scored = []
    best_n = len(hyps[0])
    for a in hyps:
        if len(a) < best_n:
            break
        grp = _spot_group(a, spots1, sigma_floor_px)
        try:
            P = _wall_points(cam1, grp[1], plane)
        except EstimationError:
            continue
        o, b = rig2.origins[grp[0]], rig2.directions[grp[0]]
        obs = Observations(_empty(), grp)
        best_h = None
        for R, T, _ in _grid_poses(P, o, b, plane.normal, plane.distance_mm, grid, keep=2):
            x0 = np.concatenate([x_plane, Rotation.from_matrix(R).as_rotvec(), T])

            def fun(xp: NDArray, x0: NDArray = x0, obs: Observations = obs) -> NDArray:
                return joint_residuals(np.concatenate([x0[:3], xp]), cam1, rig1, rig2, obs)

            r = levenberg_marquardt(fun, x0[3:], steps=_STEPS[3:], max_iter=40)
            if np.isfinite(r.cost) and (best_h is None or r.cost < best_h[0]):
                best_h = (r.cost, np.concatenate([x0[:3], r.x]))
        if best_h is not None:
            scored.append((best_h[0], a, best_h[1]))
    if not scored:
        raise EstimationError("no assignment of camera 2's spots to its beams gives a valid pose")
    scored.sort(key=lambda s: s[0])
    fused = cam2 is not None and spots2 is not None
    final = []
    for _cost, a, x0 in scored[:keep]:
        obs = _observations(own, a, spots1, sigma_floor_px, cam2, rig1, rig2, spots2, x0, gate_px)
        try:
            x, cov, chi2, dof = solve_objective_ml(cam1, rig1, rig2, obs, x0, cam2 if fused else None)
        except EstimationError as exc:
            final.append((np.inf, a, None, str(exc)))
            continue
        final.append((chi2, a, (x, cov, dof, obs), ""))
    final.sort(key=lambda s: s[0])
    if not np.isfinite(final[0][0]):
        raise EstimationError(f"objective-view fit failed: {final[0][3]}")
    best = final[0]
    if len(final) > 1 and np.isfinite(final[1][0]) and final[1][0] <= max(3.0 * best[0], best[0] + 16.0):
        names = lambda a: {rig2.beams[i].name: (round(spots1[k].u, 1), round(spots1[k].v, 1))  # noqa: E731
                           for i, k in a.items()}
        raise EstimationError(f"ambiguous correspondence of camera 2's spots: {names(best[1])} (chi2 {best[0]:.1f})"
                              f" and {names(final[1][1])} (chi2 {final[1][0]:.1f}) fit about equally well")
    x, cov, dof, obs = best[2]
    spots_out = list(sv.spots) + [
        AssignedSpot(rig2.beams[i].name, spots1[k].color, spots1[k].u, spots1[k].v,
                     float(np.hypot(spots1[k].sigma_px, sigma_floor_px)), "cam1") for i, k in sorted(best[1].items())]
    if obs.c2_own is not None:
        for i, (u, v), s in zip(*obs.c2_own, strict=True):
            spots_out.append(AssignedSpot(rig2.beams[int(i)].name, rig2.beams[int(i)].color, float(u), float(v),
                                          float(s), "cam2"))
    if obs.c2_other is not None:
        for i, (u, v), s in zip(*obs.c2_other, strict=True):
            spots_out.append(AssignedSpot(rig1.beams[int(i)].name, rig1.beams[int(i)].color, float(u), float(v),
                                          float(s), "cam2"))
    if method == "paper":
        x = solve_objective_paper(cam1, rig1, rig2, obs)
        chi2 = float(np.sum(joint_residuals(x, cam1, rig1, rig2, Observations(obs.c1_own, obs.c1_other)) ** 2))
        fused = False
    else:
        chi2 = best[0]
    pose = pose_from_params(x)
    return ObjectiveView(pose, plane_from_params(x[:3], "cam1"), x, cov, tuple(spots_out), method, fused,
                         float(chi2), int(dof))


def _observations(own: tuple, a: dict[int, int], spots1: Sequence[Spot], floor: float, cam2: CameraModel | None,
                  rig1: BeamRig, rig2: BeamRig, spots2: Sequence[Spot] | None, x0: NDArray, gate_px: float
                  ) -> Observations:
    """The joint model's observations for one hypothesis; with fusion, camera 2's spots are
    assigned by predicting where each beam's spot falls in camera 2's image at the starting
    pose and taking the nearest detected spot of that colour within the gate."""
    grp = _spot_group(a, spots1, floor)
    if cam2 is None or spots2 is None:
        return Observations(own, grp)
    n = normal_from_angles(x0[0], x0[1])
    R = Rotation.from_rotvec(x0[3:6]).as_matrix()
    T = x0[6:9]
    n2, d2 = R.T @ n, x0[2] - float(n @ T)

    def match(origins: NDArray, dirs: NDArray, colors: list[str], to_cam2: bool) -> tuple[NDArray, NDArray, NDArray]:
        if to_cam2:
            X = _hits(origins, dirs, n, x0[2])
            X = None if X is None else (X - T) @ R
        else:
            X = _hits(origins, dirs, n2, d2)
        if X is None:
            return _empty()
        idx, uv, sig = [], [], []
        front = X[:, 2] > 0
        pred = cam2.project(X, allow_behind=True)
        taken: set[int] = set()
        for i in range(len(colors)):
            if not front[i] or not cam2.in_image(pred[i:i + 1])[0]:
                continue
            best, bd = None, np.inf
            for k, s in enumerate(spots2):
                if s.color != colors[i] or k in taken:
                    continue
                dd = float(np.hypot(s.u - pred[i, 0], s.v - pred[i, 1]))
                if dd < bd:
                    best, bd = k, dd
            # The starting pose is only approximate: a generous gate, then the fit decides.
            if best is not None and bd < max(30.0 * gate_px, 0.05 * cam2.width):
                taken.add(best)
                idx.append(i)
                uv.append([spots2[best].u, spots2[best].v])
                sig.append(float(np.hypot(spots2[best].sigma_px, floor)))
        if not idx:
            return _empty()
        return np.array(idx), np.array(uv), np.array(sig)

    c2_own = match(rig2.origins, rig2.directions, rig2.colors, False)
    c2_other = match(rig1.origins, rig1.directions, rig1.colors, True)
    return Observations(own, grp, c2_own, c2_other)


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
