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
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from laserkit.camera import CameraModel
from laserkit.errors import EstimationError, InputError
from laserkit.laser.spots import Spot
from laserkit.markers._batch import BatchModel, batch_lm
from laserkit.markers._search import (
    MAX_HYPOTHESES,
    _angle_deg,
    _distinct,
    _grid_poses,
    _hypotheses,
    _kabsch,
    _mirror,
    _refine_poses,
)
from laserkit.markers._solve import levenberg_marquardt
from laserkit.markers.objective_model import (
    _STEPS,
    ObjectiveView,
    Observations,
    _empty,
    _hits,
    _model,
    _own_group,
    _Problem,
    _spot_group,
    _spot_wall_points,
    joint_residuals,
    params_from_pose,
    pose_from_params,
)
from laserkit.markers.objective_paper import _paper_view, solve_objective_paper
from laserkit.markers.rig import BeamRig
from laserkit.markers.subject import (
    AssignedSpot,
    SubjectView,
    _tie,
    ambiguity_error,
    estimate_subject,
    subject_alternatives,
)
from laserkit.markers.wall import (
    normal_from_angles,
    plane_from_params,
)

__all__ = ["ObjectiveView", "Observations", "joint_residuals", "solve_objective_ml", "solve_objective_paper",
           "estimate_objective", "pose_from_params", "params_from_pose", "MAX_HYPOTHESES"]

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
    # Started at a minimum (of slightly different weights): Gauss-Newton steps, barely damped.
    # The new weights move chi^2 by a few 1e-3 in all (over the published geometries): steps
    # that gain under 1e-3 are not worth their evaluation.
    r = batch_lm(_model(cam1, rig1, rig2, obs, cam2), c.x[None], max_iter=100, tol=1e-10, atol=1e-3, lam0=1e-7)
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
                     hyps: list[dict[int, int]], spots1: Sequence[Spot], floor: float, starts: int,
                     shared: dict[str, float]) -> list[_Cand]:
    """Candidates from camera 1's image alone: a rotation grid scores every assignment, the
    survivors' starts are refined on the beams' lines and optimised in one batch.
    ``shared["line_cost_mm2"]`` is the best lines' fit of earlier readings of camera 1's own
    spots (updated here)."""
    plane = sv.plane
    groups: dict[tuple[int, ...], list[tuple[dict[int, int], tuple]]] = {}
    for a in hyps:
        grp = _spot_group(a, spots1, floor)
        groups.setdefault(tuple(int(i) for i in grp[0]), []).append((a, grp))
    wall, meets = _spot_wall_points(cam1, spots1, plane)
    out: list[_Cand] = []
    for beams_t, members in groups.items():
        beams = np.array(beams_t)
        kept, P = [], []
        for a, grp in members:
            k = [a[int(i)] for i in grp[0]]
            if meets[k].all():  # an assignment with a spot whose ray misses the wall is no pose
                P.append(wall[k])
                kept.append((a, grp))
        if not kept:
            continue
        g_R, g_T, g_c = _grid_poses(np.array(P), rig2.origins[beams], rig2.directions[beams], plane.normal,
                                    plane.distance_mm, keep=80)  # (H, k, ...), best first
        if not np.isfinite(g_c[:, 0]).any():
            continue
        # Wrong assignments fit the beams' lines orders of magnitude worse than the right one
        # already on the grid: keep those within a factor 100 of the best.
        g_min = float(g_c[:, 0].min())
        kept3 = [(a, grp, (g_R[h], g_T[h], g_c[h]), P[h]) for h, (a, grp) in enumerate(kept)
                 if g_c[h, 0] <= max(100.0 * g_min, g_min + 1.0)]
        seed_R, seed_h = [], []
        for h, (_a, _grp, (Rs, Ts, cs), _P) in enumerate(kept3):
            # The best grid pose, its mirror (camera 2's tilt reflected about the wall normal:
            # the second minimum of nearly parallel beams), and other distinct grid poses.
            # (A generator: the few distinct ones are usually among the first of the 80.)
            seeds = itertools.chain([(Rs[0], Ts[0]), _mirror(Rs[0], Ts[0], plane)],
                                    ((Rs[j], Ts[j]) for j in np.flatnonzero(np.isfinite(cs[1:])) + 1))
            for R, _T in _distinct(seeds, limit=starts):
                seed_R.append(R)
                seed_h.append(h)
        o2, b2 = rig2.origins[beams], rig2.directions[beams]
        R_ref, T_ref, c_ref = _refine_poses(np.array([kept3[h][3] for h in seed_h]), o2, b2, np.array(seed_R),
                                            plane.normal, plane.distance_mm, best_known=shared["line_cost_mm2"])
        # Starts that reached the same minimum are one start; minima whose lines fit far worse
        # than the best (beyond 100x, and beyond what spot noise could explain: 64 x the
        # spots' variance on the wall, at least 1 mm^2) are wrong assignments or dead ends.
        # (The final choice, and the ambiguity test, are made on camera 1's image.)
        i1, uv1, s1 = own
        mm_per_px = plane.distance_mm / cam1.fx
        tol = max(1.0, 64.0 * float(np.mean([np.sum((grp[2] * mm_per_px) ** 2) for _, grp, _, _ in kept3])))
        finite = np.flatnonzero(np.isfinite(c_ref))
        if finite.size == 0:
            continue
        c_best = min(float(c_ref[finite].min()), shared["line_cost_mm2"])
        shared["line_cost_mm2"] = c_best
        X0, sel = [], []
        taken: list[tuple[int, NDArray, NDArray]] = []
        for j in finite[np.argsort(c_ref[finite], kind="stable")]:
            if c_ref[j] > max(100.0 * c_best, c_best + tol):
                break
            h = seed_h[j]
            if any(h == h2 and np.linalg.norm(T_ref[j] - T2) < 20.0 and _angle_deg(R_ref[j], R2) < 2.0
                   for h2, R2, T2 in taken):
                continue
            taken.append((h, R_ref[j], T_ref[j]))
            X0.append(np.concatenate([sv.params, Rotation.from_matrix(R_ref[j]).as_rotvec(), T_ref[j]]))
            sel.append(h)
        if not X0:  # every minimum fits far worse than one already found
            continue
        used = sorted(set(sel))
        remap = {h: k for k, h in enumerate(used)}
        kept3 = [kept3[h] for h in used]
        sel = [remap[h] for h in sel]
        uv = np.array([grp[1] for _, grp, _, _ in kept3])
        w = np.array([1.0 / grp[2] for _, grp, _, _ in kept3])
        model = BatchModel(cam1, rig1.origins[i1], rig1.directions[i1], uv1, 1.0 / s1, o2, b2, uv, w)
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

        # Basins are told apart by chi^2 differences of order 1: stop at 0.01. The starts are
        # minima of the lines' fit, close to the image's: barely damped steps.
        res = batch_lm(model, np.array(X0), sel_a, stop=joined, atol=1e-2, lam0=1e-7)
        for k in range(len(X0)):
            if np.isfinite(res.cost[k]):
                a, grp, _, _ = kept3[sel[k]]
                out.append(_Cand(float(res.cost[k]), a, res.x[k], res.jacobian[k], Observations(own, grp)))
    out.sort(key=lambda c: c.chi2)
    return out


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
    wall, meets = _spot_wall_points(cam1, spots1, sv.plane)
    scored = []
    for a in hyps:
        common = [int(i) for i in idx2 if int(i) in a]
        if len(common) < 3:
            continue
        k = [a[i] for i in common]
        if not meets[k].all():  # a spot's ray misses the wall
            continue
        P = wall[k]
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
        # Absolute orientation of the two spot sets is close: lightly damped steps.
        r = batch_lm(_model(cam1, rig1, rig2, obs, cam2), x0[None], max_iter=100, lam0=1e-6)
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
    # Camera 1's own spots first. When one of camera 2's spots lies on an own beam's image the
    # subject view alone cannot tell which is which; each reading is then carried through
    # the joint model, which explains all spots and decides.
    views = subject_alternatives(cam1, rig1, spots1, gate_px=gate_px, sigma_floor_px=sigma_floor_px)
    if len(views) > 1 and method == "paper":  # the published method has no joint model to decide
        raise ambiguity_error(views, spots1)
    results: list[ObjectiveView] = []
    errors: list[str] = []
    # The best fit of camera 2's beams' lines found so far, over the readings: a reading whose
    # own spot is really camera 2's leaves camera 2's spots far off every line, and is not
    # worth optimising in the image once a good reading is known (the best-fitting subject
    # view is tried first).
    shared = {"line_cost_mm2": np.inf}
    for sv in sorted(views, key=lambda v: v.chi2):
        try:
            results.append(_objective_from_subject(cam1, rig1, rig2, spots1, sv, method, cam2, spots2, gate_px,
                                                   sigma_floor_px, min_beams, starts_per_hypothesis, shared))
        except EstimationError as exc:
            if len(views) == 1:
                raise
            errors.append(str(exc))
    if not results:
        raise EstimationError(f"no reading of camera 1's own spots gives camera 2's pose: {errors[0]}")
    results.sort(key=lambda r: r.chi2)
    if len(results) > 1 and _tie(results[0].chi2, results[1].chi2):
        a, b = results[0], results[1]
        raise EstimationError(
            "ambiguous spot-to-beam correspondence of camera 1's own spots: two readings explain all spots about "
            f"equally well (chi2 {a.chi2:.1f} and {b.chi2:.1f}; camera 2 at "
            f"{np.round(a.position_mm, 1).tolist()} or {np.round(b.position_mm, 1).tolist()} mm)")
    return results[0]


def _objective_from_subject(cam1: CameraModel, rig1: BeamRig, rig2: BeamRig, spots1: Sequence[Spot],
                            sv: SubjectView, method: str, cam2: CameraModel | None, spots2: Sequence[Spot] | None,
                            gate_px: float, sigma_floor_px: float, min_beams: int | None,
                            starts_per_hypothesis: int, shared: dict[str, float]) -> ObjectiveView:
    """The objective view given camera 1's reading of its own spots."""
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
        cands = _cam1_candidates(cam1, rig1, rig2, sv, own, hyps, spots1, sigma_floor_px, starts_per_hypothesis,
                                 shared)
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
