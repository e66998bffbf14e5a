"""The objective view's joint model evaluated for many parameter vectors at once, and a
Levenberg-Marquardt loop over the whole batch.

Correspondence search and multi-start optimisation need hundreds of small solves per frame;
vectorising over the batch (starts x hypotheses) costs about as much as one solve in plain
numpy, whose per-call overhead dominates arrays this small.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from laserkit.camera import CameraModel
from laserkit.geometry import rodrigues

__all__ = ["BatchModel", "batch_lm", "BatchLMResult", "STEPS"]

# Forward-difference steps: theta_x, theta_y (rad), d (mm), rotvec (rad), t (mm).
STEPS = np.array([1e-7, 1e-7, 1e-4, 1e-7, 1e-7, 1e-7, 1e-4, 1e-4, 1e-4])


def _hits(O: NDArray, B: NDArray, n: NDArray, d: NDArray) -> tuple[NDArray, NDArray]:
    """Where beams (S, K, 3) (origins O, unit directions B) meet the planes ``n . X = d``
    (n (S, 3), d (S,)): points (S, K, 3), and (S,) whether every beam meets its plane ahead
    of its origin (unchecked arithmetic: the caller marks the other rows invalid)."""
    nb = np.einsum("ski,si->sk", B, n)
    t = (d[:, None] - np.einsum("ski,si->sk", O, n)) / nb
    return O + t[..., None] * B, (nb > 1e-9).all(axis=1) & (t > 0).all(axis=1)


def _weighted_residuals(cam: CameraModel, P: NDArray, uv: NDArray, w: NDArray) -> NDArray:
    """(projection of P (S, K, 3) - observed uv (S, K, 2)) * w (S, K), flattened to (S, 2K);
    unchecked arithmetic (z > 0 is the caller's test)."""
    iz = 1.0 / P[..., 2]
    x = P[..., 0] * iz
    y = P[..., 1] * iz
    if cam.has_distortion:
        k1, k2, p1, p2, k3 = cam.dist
        xy = x * y
        r2 = x * x + y * y
        radial = 1.0 + r2 * (k1 + r2 * (k2 + r2 * k3))
        x, y = (x * radial + 2.0 * p1 * xy + p2 * (r2 + 2.0 * x * x),
                y * radial + p1 * (r2 + 2.0 * y * y) + 2.0 * p2 * xy)
    r = np.empty(P.shape[:2] + (2,))
    r[..., 0] = (cam.fx * x + (cam.cx - uv[..., 0])) * w
    r[..., 1] = (cam.fy * y + (cam.cy - uv[..., 1])) * w
    return r.reshape(P.shape[0], -1)


def _group(g: tuple[NDArray | None, ...]) -> tuple[NDArray, NDArray, NDArray, NDArray] | None:
    """A group of camera 2's observations (origins, directions, pixels, weights), or None when
    it is absent or empty."""
    if any(a is None for a in g) or len(g[0]) == 0:  # type: ignore[arg-type]
        return None
    return g  # type: ignore[return-value]


@dataclass
class BatchModel:
    """Observations of one beam assignment; pixels may differ per batch element.

    Arrays (K = spots in the group, S = batch): beam origins/directions (K, 3) in their
    camera's frame; observed pixels (S, K, 2) or (K, 2); weights 1/sigma (S, K) or (K,).
    Groups: ``own`` camera 1's beams in camera 1; ``oth`` camera 2's beams in camera 1;
    ``c2own`` camera 2's beams in camera 2; ``c2oth`` camera 1's beams in camera 2.
    """

    cam1: CameraModel
    o_own: NDArray
    b_own: NDArray
    uv_own: NDArray
    w_own: NDArray
    o_oth: NDArray
    b_oth: NDArray
    uv_oth: NDArray
    w_oth: NDArray
    cam2: CameraModel | None = None
    o_c2own: NDArray | None = None
    b_c2own: NDArray | None = None
    uv_c2own: NDArray | None = None
    w_c2own: NDArray | None = None
    o_c2oth: NDArray | None = None
    b_c2oth: NDArray | None = None
    uv_c2oth: NDArray | None = None
    w_c2oth: NDArray | None = None

    def n_residuals(self) -> int:
        k = len(self.o_own) + len(self.o_oth)
        if self.cam2 is not None:
            k += len(self.o_c2own if self.o_c2own is not None else ()) + len(
                self.o_c2oth if self.o_c2oth is not None else ())
        return 2 * k

    def residuals(self, X: NDArray, sel: NDArray | None = None) -> NDArray:
        """Residuals (S, M) for parameters X (S, 9); rows with an invalid geometry are inf.

        ``sel`` (S,) picks, for each row of X, which batch element's observed pixels to use
        (default: row i uses element i, or the shared pixels).

        Every beam that meets the wall in camera 1's frame (camera 1's own, camera 2's moved by
        the pose, and camera 1's as camera 2 sees them) is intersected in one pass, and each
        camera's spots are projected in one pass: these batches are small, and the cost is
        the number of numpy calls.
        """
        S = X.shape[0]
        cxa, sxa, cya, sya = np.cos(X[:, 0]), np.sin(X[:, 0]), np.cos(X[:, 1]), np.sin(X[:, 1])
        n = np.empty((S, 3))
        n[:, 0], n[:, 1], n[:, 2] = sya, -sxa * cya, cxa * cya
        d = X[:, 2]
        R = rodrigues(X[:, 3:6])  # (S, 3, 3)
        T = X[:, 6:9]
        cam2 = self.cam2
        # Camera 2's groups, present only with its camera (fusion) and spots: (origins, directions,
        # observed pixels, weights).
        g_c2own = (self.o_c2own, self.b_c2own, self.uv_c2own, self.w_c2own)
        g_c2oth = (self.o_c2oth, self.b_c2oth, self.uv_c2oth, self.w_c2oth)
        c2own = _group(g_c2own) if cam2 is not None else None
        c2oth = _group(g_c2oth) if cam2 is not None else None
        k1, k2 = len(self.o_own), len(self.o_oth)
        k12 = k1 + k2
        k3 = len(c2oth[0]) if c2oth is not None else 0
        O = np.empty((S, k12 + k3, 3))
        B = np.empty((S, k12 + k3, 3))
        O[:, :k1], B[:, :k1] = self.o_own, self.b_own
        Rt = R.transpose(0, 2, 1)
        O[:, k1:k12] = self.o_oth @ Rt + T[:, None, :]
        B[:, k1:k12] = self.b_oth @ Rt
        if c2oth is not None:
            O[:, k12:], B[:, k12:] = c2oth[0], c2oth[1]
        with np.errstate(all="ignore"):
            P, ok = _hits(O, B, n, d)
            groups: list[tuple[CameraModel, NDArray, list[tuple[NDArray, NDArray, int]]]] = [
                (self.cam1, P[:, :k12], [(self.uv_own, self.w_own, k1), (self.uv_oth, self.w_oth, k2)])]
            if cam2 is not None:
                n2 = np.einsum("si,sij->sj", n, R)  # R^T n: the wall in camera 2's frame
                d2 = d - np.einsum("si,si->s", n, T)
                ok &= d2 > 0
                P2, obs2 = [], []
                if c2own is not None:
                    o2, b2, uv2, w2 = c2own
                    Q, ok2 = _hits(np.broadcast_to(o2, (S,) + o2.shape), np.broadcast_to(b2, (S,) + b2.shape), n2, d2)
                    ok &= ok2
                    P2.append(Q)
                    obs2.append((uv2, w2, len(o2)))
                if c2oth is not None:
                    P2.append((P[:, k12:] - T[:, None, :]) @ R)  # R^T (P - T)
                    obs2.append((c2oth[2], c2oth[3], k3))
                if P2:
                    groups.append((cam2, np.concatenate(P2, axis=1) if len(P2) > 1 else P2[0], obs2))
            parts = []
            for cam, Pc, obs in groups:
                uvs = [(uv if uv.ndim == 2 or sel is None else uv[sel], w if w.ndim == 1 or sel is None else w[sel])
                       for uv, w, k in obs if k]
                if not uvs:
                    continue
                ok &= (Pc[..., 2] > 0).all(axis=1)
                if len(uvs) == 1:
                    uvc, wc = uvs[0]
                else:  # one array of observations per camera: (S, K, 2) and (S, K)
                    uvc = np.concatenate([np.broadcast_to(uv, (S,) + uv.shape[-2:]) for uv, _ in uvs], axis=1)
                    wc = np.concatenate([np.broadcast_to(w, (S, w.shape[-1])) for _, w in uvs], axis=1)
                parts.append(_weighted_residuals(cam, Pc, uvc, wc))  # type: ignore[arg-type]
        r = np.concatenate(parts, axis=1) if len(parts) > 1 else (parts[0] if parts else np.zeros((S, 0)))
        ok &= np.isfinite(X).all(axis=1)
        r[~ok] = np.inf
        return r


@dataclass(frozen=True)
class BatchLMResult:
    x: NDArray  # (S, 9)
    cost: NDArray  # (S,)
    jacobian: NDArray  # (S, M, 9)
    residuals: NDArray  # (S, M)
    iterations: int = 0


def batch_lm(model: BatchModel, X0: NDArray, sel: NDArray | None = None, *, max_iter: int = 60,
             free: NDArray | None = None, tol: float = 1e-7, atol: float = 1e-3,
             stop: Callable[[NDArray, NDArray, NDArray], NDArray] | None = None,
             lam0: float = 1e-3) -> BatchLMResult:
    """Levenberg-Marquardt on every row of X0 (S, 9) at once.

    ``sel`` (S,) maps rows to the batch element whose pixels they fit (hypotheses x starts).
    ``free`` (9,) bool: parameters to optimise (others stay at X0).
    A row stops when its cost (a chi^2) falls by less than ``atol`` or a relative ``tol`` in an
    accepted step: differences of 1e-3 in chi^2 mean nothing statistically. ``stop(X, cost,
    jacobian)`` is asked every 5 iterations which rows need not go on (e.g. rows that have
    joined another row's basin).
    """
    X = np.array(X0, dtype=np.float64)
    S, p = X.shape
    free = np.ones(p, bool) if free is None else np.asarray(free, bool)
    fi = np.flatnonzero(free)
    steps = STEPS[fi]

    def with_jacobian(X: NDArray, rows_sel: NDArray | None) -> tuple[NDArray, NDArray]:
        """Residuals (n, M) at X (n, p) and their forward-difference Jacobian (n, M, f), from
        one call of the model on the points and their perturbations together: the model's
        per-call overhead, not its arithmetic, is what these small batches cost, so each trial
        step is evaluated with the Jacobian it needs if it is accepted (one call per
        iteration instead of two)."""
        n_rows = X.shape[0]
        Xp = np.repeat(X[:, None, :], len(fi) + 1, axis=1)
        Xp[:, 1 + np.arange(len(fi)), fi] += steps
        selp = None if rows_sel is None else np.repeat(rows_sel, len(fi) + 1)
        rp = model.residuals(Xp.reshape(-1, p), selp).reshape(n_rows, len(fi) + 1, -1)
        r0 = rp[:, 0]
        with np.errstate(invalid="ignore"):
            Jt = (rp[:, 1:] - r0[:, None, :]) / steps[None, :, None]
        Jt = np.where(np.isfinite(Jt), Jt, 0.0)
        return r0, np.transpose(Jt, (0, 2, 1))

    r, J = with_jacobian(X, sel)  # J always belongs to the current X
    cost = np.where(np.all(np.isfinite(r), axis=1), np.einsum("sm,sm->s", r, r), np.inf)
    lam = np.full(S, float(lam0))
    nu = np.full(S, 2.0)
    rejects = np.zeros(S, int)
    active = np.isfinite(cost)
    it = -1
    for it in range(max_iter):  # noqa: B007 - the count is reported
        if not active.any():
            break
        idx = np.flatnonzero(active)
        Ja, ra = J[idx], r[idx]
        Jt = Ja.transpose(0, 2, 1)
        A = Jt @ Ja  # matmul: a third of einsum's time at these sizes
        g = (Jt @ ra[..., None])[..., 0]
        diag = np.maximum(np.einsum("sii->si", A), 1e-12)
        Ad = A.copy()
        Ad.reshape(len(idx), -1)[:, ::len(fi) + 1] += lam[idx, None] * diag
        try:
            dx = -np.linalg.solve(Ad, g[..., None])[..., 0]
        except np.linalg.LinAlgError:
            dx = np.zeros_like(g)
        Xn = X[idx].copy()
        Xn[:, fi] += dx
        rn, Jn = with_jacobian(Xn, None if sel is None else sel[idx])
        with np.errstate(invalid="ignore", over="ignore"):
            cn = np.where(np.all(np.isfinite(rn), axis=1), np.einsum("sm,sm->s", rn, rn), np.inf)
        # Gain ratio of the actual to the predicted decrease (Nielsen's damping update).
        pred = -(2.0 * np.einsum("si,si->s", g, dx) + np.einsum("si,sij,sj->s", dx, A, dx))
        with np.errstate(invalid="ignore", divide="ignore"):
            rho = (cost[idx] - cn) / np.where(pred > 0, pred, np.inf)
        better = (cn < cost[idx]) & np.isfinite(cn)
        bi = idx[better]
        gain = cost[bi] - cn[better]
        rel = gain / np.maximum(cost[bi], 1e-300)
        X[bi], r[bi], cost[bi], J[bi] = Xn[better], rn[better], cn[better], Jn[better]
        rb = np.clip(rho[better], 0.0, 1.0)
        lam[bi] = np.maximum(lam[bi] * np.maximum(1.0 / 3.0, 1.0 - (2.0 * rb - 1.0) ** 3), 1e-12)
        nu[bi] = 2.0
        rejects[bi] = 0
        wi = idx[~better]
        lam[wi] *= nu[wi]
        nu[wi] *= 2.0
        rejects[wi] += 1
        done = np.zeros(S, bool)
        done[bi[(rel < tol) | (gain < atol) | (np.linalg.norm(dx[better], axis=1) < 1e-12)]] = True
        # Several rejected steps in a row with growing damping: a minimum (or a dead end); or a
        # rejected step that promised less than atol anyway (at the minimum, where the forward-
        # difference Jacobian's error is larger than what is left to gain).
        done[wi[(rejects[wi] >= 8) | (lam[wi] > 1e10) | (pred[~better] < atol)]] = True
        if it == 15:
            # Rows far worse than the best after a while are in another basin: stop them.
            done |= cost > 1e3 * max(float(np.min(cost)), 1.0)
        if stop is not None and it % 5 == 4:
            done |= stop(X, cost, J)
        active &= ~done
    J_full = np.zeros((S, J.shape[1], p))
    J_full[:, :, fi] = J
    J = J_full
    return BatchLMResult(X, cost, J, r, it + 1 if max_iter else 0)
