"""The objective view's global search: a rotation grid scored for every assignment at once,
distinct and mirrored starting poses, absolute orientation, the assignment hypotheses."""


from __future__ import annotations

import itertools
from collections.abc import Sequence
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from laserkit.errors import EstimationError
from laserkit.geometry import Plane
from laserkit.laser.spots import Spot
from laserkit.markers.rig import BeamRig

__all__ = ["MAX_HYPOTHESES"]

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
