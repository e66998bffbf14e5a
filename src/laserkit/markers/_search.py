"""The objective view's global search: a rotation grid scored for every assignment at once,
distinct and mirrored starting poses, absolute orientation, the assignment hypotheses."""


from __future__ import annotations

import itertools
from collections.abc import Iterable, Sequence
from functools import lru_cache

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from laserkit.errors import EstimationError
from laserkit.geometry import Plane, rodrigues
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


def _wall_frame(n: NDArray) -> NDArray[np.float64]:
    """Rotation (3, 3) from a frame whose z axis is the wall normal ``n`` to camera 1's."""
    e1 = np.array([1.0, 0.0, 0.0]) - n[0] * n
    e1 /= np.linalg.norm(e1)
    return np.column_stack([e1, np.cross(n, e1), n])


class _GridTables:
    """What the grid search needs of a beam set on the canonical grid (wall normal +z), for
    every rotation: it depends on the beams alone, so it is computed once per rig and reused
    for every frame and assignment (the wall's own rotation is applied to the points instead).

    Arrays (G rotations, K beams; ``m_k = R b_k``, ``Ro_k = R o_k``, ``Q_k = I - m_k m_k^T``):
    ``MMt`` the stacked ``m_k m_k^T`` as (G * 3, K * 3) and ``MMf`` as (G, 9 K); ``QRo_flat``
    the ``Q_k Ro_k`` as (G, 3 K) and ``QRo_sum`` their sum (G, 3, 1); ``RoQRo`` the sum of
    ``Ro_k . Q_k Ro_k`` (G,); ``Ainv`` the inverse of ``sum_k Q_k`` (G, 3, 3); ``valid`` (G,)
    bool: every beam towards the wall and the system regular; ``ahead`` (G,): how far beyond
    the beams' origins the wall must lie (mm, >= 0); ``grid`` the rotations (G, 3, 3).
    """

    def __init__(self, o: NDArray, b: NDArray, grid: NDArray) -> None:
        G, K = grid.shape[0], o.shape[0]
        gf = grid.reshape(G * 3, 3)
        m = np.ascontiguousarray((gf @ b.T).reshape(G, 3, K).transpose(0, 2, 1))
        Ro = np.ascontiguousarray((gf @ o.T).reshape(G, 3, K).transpose(0, 2, 1))
        MM = m[..., :, None] * m[..., None, :]
        Ainv, det = _inv3_sym(K * np.eye(3)[None] - MM.sum(axis=1))  # (sum_k Q_k)^-1
        QRo = Ro - m * np.einsum("gki,gki->gk", m, Ro)[..., None]
        self.QRo_sum = QRo.sum(axis=1)[..., None]
        self.QRo_flat = QRo.reshape(G, K * 3)
        self.RoQRo = np.einsum("gki,gki->g", Ro, QRo)
        self.MMt = np.ascontiguousarray(MM.transpose(0, 2, 1, 3).reshape(G * 3, K * 3))
        self.MMf = MM.reshape(G, K * 9)
        self.Ainv = Ainv
        self.valid = (m[..., 2].min(axis=1) > 0) & (det > 1e-12)
        self.ahead = np.maximum(Ro[..., 2].max(axis=1), 0.0)
        self.grid = grid


@lru_cache(maxsize=16)
def _grid_tables(o_bytes: bytes, b_bytes: bytes, max_tilt_deg: float = 75.0, step_deg: float = 12.5,
                 roll_step_deg: float = 15.0) -> _GridTables:
    o = np.frombuffer(o_bytes).reshape(-1, 3)
    b = np.frombuffer(b_bytes).reshape(-1, 3)
    return _GridTables(o, b, _canonical_grid(max_tilt_deg, step_deg, roll_step_deg))


def _inv3_sym(A: NDArray) -> tuple[NDArray, NDArray]:
    """Inverses (G, 3, 3) and determinants (G,) of symmetric 3x3 matrices by the adjugate; a
    singular one gets a zero inverse and determinant 0."""
    a, b_, c, d, e, f = A[:, 0, 0], A[:, 0, 1], A[:, 0, 2], A[:, 1, 1], A[:, 1, 2], A[:, 2, 2]
    c00, c01, c02 = d * f - e * e, c * e - b_ * f, b_ * e - c * d
    c11, c12, c22 = a * f - c * c, b_ * c - a * e, a * d - b_ * b_
    det = a * c00 + b_ * c01 + c * c02
    inv_det = np.where(np.abs(det) > 1e-12, 1.0 / np.where(det == 0, 1.0, det), 0.0)
    adj = np.stack([c00, c01, c02, c01, c11, c12, c02, c12, c22], axis=1).reshape(-1, 3, 3)
    return adj * inv_det[:, None, None], det


def _grid_poses(P: NDArray, o: NDArray, b: NDArray, n: NDArray, d: float, keep: int = 3
                ) -> tuple[NDArray, NDArray, NDArray]:
    """Best poses of a rotation grid for assignments sharing the same beams.

    For each rotation R the translation that best puts the beams through the wall points is
    linear (points-to-lines least squares: ``sum_k Q_k (P_k - R o_k - T) = 0`` with the
    projector ``Q_k = I - m_k m_k^T`` off the beam direction ``m_k = R b_k``), so the whole
    grid is scored at once for every assignment.

    The minimum over T is ``sum_k v_k^T Q_k v_k - c^T A^-1 c`` (``v_k = P_k - R o_k``,
    ``c = sum_k Q_k v_k``, ``A = sum_k Q_k``). Everything that depends on the rotation alone
    comes from :class:`_GridTables` (once per rig); the terms that mix the assignment (P) with
    the rotation are matrix products over the flattened (k, i, j) indices. Together about 8x
    faster than evaluating the (H, G, K, 3) residuals directly (2700 rotations x 12
    assignments: 30 -> 4 ms).

    Parameters
    ----------
    P : ndarray, shape (H, K, 3)
        Wall points (camera 1's frame) of the spots for H assignments of the same K beams.
    o, b : ndarray, shape (K, 3)
        The beams' origins and directions in camera 2's frame.
    n, d : wall normal (3,) and distance (mm) in camera 1's frame.

    Returns
    -------
    R (H, k, 3, 3), T (H, k, 3), cost (H, k) mm^2: each assignment's ``k = min(keep, G)`` best
    grid poses, best first (an invalid pose costs inf).
    """
    tab = _grid_tables(np.ascontiguousarray(o, np.float64).tobytes(), np.ascontiguousarray(b, np.float64).tobytes())
    chunk = max(1, int(2e6 // (tab.grid.shape[0] * 3)))  # assignments per pass: bounds the (G, 3, H) arrays
    if P.shape[0] > chunk:
        parts = [_grid_poses(P[c0:c0 + chunk], o, b, n, d, keep) for c0 in range(0, P.shape[0], chunk)]
        return tuple(np.concatenate([part[i] for part in parts]) for i in range(3))  # type: ignore[return-value]
    grid = tab.grid
    H, K = P.shape[:2]
    G = grid.shape[0]
    R_1w = _wall_frame(n)
    # The cost is invariant to a common shift of the points (T absorbs it): centring them
    # (sum_k P_k = 0) keeps the products small, so their differences lose no precision.
    Pw = P @ R_1w  # the wall's frame: normal +z
    Pc = Pw.mean(axis=1)  # (H, 3)
    Pk = Pw - Pc[:, None, :]
    # c = sum_k Q_k (P_k - R o_k) = -sum_k m_k m_k^T P_k - sum_k Q_k R o_k (centred points)
    c = -(tab.MMt @ Pk.reshape(H, K * 3).T).reshape(G, 3, H) - tab.QRo_sum
    # sum_k v^T Q v = sum_k (|P|^2 - P^T m m^T P - 2 P . Q R o + R o . Q R o)
    PP = (Pk[..., :, None] * Pk[..., None, :]).reshape(H, K * 9)
    vQv = (np.einsum("hki,hki->h", Pk, Pk)[None] - tab.MMf @ PP.T
           - 2.0 * (tab.QRo_flat @ Pk.reshape(H, K * 3).T) + tab.RoQRo[:, None])  # (G, H)
    T = tab.Ainv @ c  # (G, 3, H), centred wall frame
    cost = (vQv - np.einsum("gih,gih->gh", c, T)).T  # (H, G)
    # Every laser and camera 2 on camera 1's side of the wall (z of R o_k + T below d).
    ok = ((T[:, 2, :].T + Pc[:, 2:3]) < d - tab.ahead[None]) & tab.valid[None]
    cost = np.where(ok, np.maximum(cost, 0.0), np.inf)
    k = min(keep, G)
    part = np.argpartition(cost, k - 1, axis=1)[:, :k] if k < G else np.tile(np.arange(G), (H, 1))
    order = np.take_along_axis(part, np.argsort(np.take_along_axis(cost, part, axis=1), axis=1, kind="stable"),
                               axis=1)  # (H, k) best first
    Rs = R_1w @ grid[order]  # (H, k, 3, 3)
    Ts = (T[order, :, np.arange(H)[:, None]] + Pc[:, None, :]) @ R_1w.T  # (H, k, 3)
    return Rs, Ts, np.take_along_axis(cost, order, axis=1)


def _line_residuals(P: NDArray, o: NDArray, b: NDArray, R: NDArray, n: NDArray, d: float
                    ) -> tuple[NDArray, NDArray]:
    """Offsets (S, K * 3, mm) of the wall points from the beams' lines at rotations R
    (S, 3, 3), with camera 2's position T (S, 3) the best for each rotation (closed form, as
    in :func:`_grid_poses`); a pose with a laser or camera 2 beyond the wall, or a beam away
    from it, has infinite offsets."""
    m = R @ b.T  # (S, 3, K)
    Ro = R @ o.T
    m = m.transpose(0, 2, 1)
    Ro = Ro.transpose(0, 2, 1)  # (S, K, 3)
    K = o.shape[0]
    v = P - Ro
    Qv = v - m * np.einsum("ski,ski->sk", m, v)[..., None]
    A = K * np.eye(3)[None] - m.transpose(0, 2, 1) @ m
    # LAPACK's batched det and solve: a third of the adjugate's numpy calls (a singular
    # system, all beams of the assignment parallel, is solved as the identity and marked bad).
    det = np.linalg.det(A)
    T = np.linalg.solve(np.where((det > 1e-12)[:, None, None], A, np.eye(3)), Qv.sum(axis=1)[..., None])[..., 0]
    w = v - T[:, None, :]
    r = (w - m * np.einsum("ski,ski->sk", m, w)[..., None]).reshape(len(R), -1)
    bad = ((np.einsum("ski,i->sk", Ro, n) + (T @ n)[:, None]).max(axis=1) >= d) | ((m @ n).min(axis=1) <= 0) | (
        det <= 1e-12)
    r[bad] = np.inf
    return r, T


def _refine_poses(P: NDArray, o: NDArray, b: NDArray, R0: NDArray, n: NDArray, d: float, iters: int = 30,
                  best_known: float = np.inf) -> tuple[NDArray, NDArray, NDArray]:
    """Levenberg-Marquardt over the rotation alone of the points-to-lines cost, camera 2's
    position eliminated in closed form at every rotation (variable projection).

    A grid pose of nearly parallel beams lies anywhere along the long valley in which camera
    2's tilt trades against its sideways position (20 deg and 400 mm away is common); the joint
    model in camera 1's image then crawls along it for 15-30 iterations. With the position
    profiled out the valley is a wide, shallow bowl over three parameters, crossed in a few
    steps, and each step costs a fraction of an image-model step.

    Parameters
    ----------
    P : ndarray, shape (S, K, 3)
        Wall points (camera 1's frame) of each start's assignment.
    o, b : ndarray, shape (K, 3)
    R0 : ndarray, shape (S, 3, 3)
        Starting rotations.
    best_known : float
        The best cost (mm^2) already found elsewhere (another reading of the spots): starts
        far worse than it are dropped early, as those far worse than the best start here.

    Returns
    -------
    R (S, 3, 3), T (S, 3), cost (S,) mm^2.
    """
    S = R0.shape[0]
    h = 1e-6
    steps = rodrigues(h * np.eye(3))  # (3, 3, 3): small rotations about each axis

    def with_jacobian(Pi: NDArray, Ri: NDArray) -> tuple[NDArray, NDArray, NDArray]:
        """Offsets (s, M), positions (s, 3) and forward-difference Jacobian (s, M, 3) at
        rotations Ri (s, 3, 3), from one evaluation of the rotations and their perturbations
        together (left-multiplied: about camera 1's axes). A trial step is evaluated with the
        Jacobian it needs if accepted: one call per iteration instead of two, which is what
        these small arrays cost."""
        Rp = np.concatenate([Ri[:, None], steps[None] @ Ri[:, None]], axis=1).reshape(-1, 3, 3)
        rp, Tp = _line_residuals(np.repeat(Pi, 4, axis=0), o, b, Rp, n, d)
        rp = rp.reshape(len(Ri), 4, -1)
        with np.errstate(invalid="ignore"):
            J = ((rp[:, 1:] - rp[:, :1]) / h).transpose(0, 2, 1)
        return rp[:, 0], Tp[::4], np.where(np.isfinite(J), J, 0.0)

    R = np.array(R0, float)
    r, T, J = with_jacobian(P, R)
    cost = np.einsum("sm,sm->s", r, r)
    cost[~np.isfinite(cost)] = np.inf
    lam = np.full(S, 1e-3)
    active = np.isfinite(cost)
    for it in range(iters):
        idx = np.flatnonzero(active)
        if idx.size == 0:
            break
        Ja = J[idx]
        A = Ja.transpose(0, 2, 1) @ Ja
        g = (Ja.transpose(0, 2, 1) @ r[idx][..., None])[..., 0]
        diag = np.maximum(np.einsum("sii->si", A), 1e-12)
        Ad = A + (lam[idx, None] * diag)[:, :, None] * np.eye(3)[None]
        try:  # positive definite with the damping
            dx = -np.linalg.solve(Ad, g[..., None])[..., 0]
        except np.linalg.LinAlgError:
            Ainv, _ = _inv3_sym(Ad)
            dx = -(Ainv @ g[..., None])[..., 0]
        Rn = rodrigues(dx) @ R[idx]
        rn, Tn, Jn = with_jacobian(P[idx], Rn)
        cn = np.einsum("sm,sm->s", rn, rn)
        better = np.isfinite(cn) & (cn < cost[idx]) & np.isfinite(dx).all(axis=1)
        bi = idx[better]
        gain = cost[bi] - cn[better]
        R[bi], T[bi], r[bi], cost[bi], J[bi] = Rn[better], Tn[better], rn[better], cn[better], Jn[better]
        lam[bi] = np.maximum(lam[bi] / 3.0, 1e-9)
        wi = idx[~better]
        lam[wi] *= 4.0
        done = np.zeros(S, bool)
        # Converged: the step gains under 1e-4 mm^2 (spot noise is ~0.01 mm^2 per spot) or
        # under 1e-6 relative; or it keeps being rejected.
        done[bi[(gain < 1e-4) | (gain < 1e-6 * cost[bi])]] = True
        done[wi[lam[wi] > 1e8]] = True
        # Starts far worse than the best after a few steps, or settled (under 0.1 % per step)
        # in a basin much worse than it, are wrong assignments or other minima: the caller
        # drops them anyway, and they would take most of the iterations.
        best = min(float(np.min(cost)), best_known)
        if it >= 2:
            done |= cost > 1e3 * best + 100.0
        done[bi[(gain < 1e-3 * cost[bi]) & (cost[bi] > 100.0 * best + 1.0)]] = True
        active &= ~done
    return R, T, cost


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


def _angle_deg(R1: NDArray, R2: NDArray) -> float:
    """Angle (deg) of the rotation between two rotation matrices."""
    return float(np.degrees(np.arccos(np.clip((np.trace(R1.T @ R2) - 1.0) / 2.0, -1.0, 1.0))))


def _distinct(starts: Iterable[tuple[NDArray, NDArray]], min_rot_deg: float = 15.0, min_shift_mm: float = 100.0,
              limit: int = 6) -> list[tuple[NDArray, NDArray]]:
    """The best grid poses that differ from each other (rotation or position): one start per basin."""
    out: list[tuple[NDArray, NDArray]] = []
    for R, T in starts:
        if all(_angle_deg(R, R2) > min_rot_deg or np.linalg.norm(T - T2) > min_shift_mm for R2, T2 in out):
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
