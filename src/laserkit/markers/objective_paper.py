"""The published closed forms of the objective view, as we read them (docs/inspect.md)."""


from __future__ import annotations

import itertools
from collections.abc import Sequence

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from laserkit.camera import CameraModel
from laserkit.errors import EstimationError
from laserkit.laser.spots import Spot
from laserkit.markers.objective_model import (
    ObjectiveView,
    Observations,
    _empty,
    _spot_group,
    joint_residuals,
    pose_from_params,
)
from laserkit.markers.rig import BeamRig
from laserkit.markers.subject import AssignedSpot, SubjectView, solve_subject_paper
from laserkit.markers.wall import (
    plane_from_params,
)

__all__ = ["solve_objective_paper"]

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
