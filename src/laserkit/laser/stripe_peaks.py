"""Measurement and subpixel centre of stripe candidates along their profiles (steps 4 and 5 of
:mod:`laserkit.laser.stripes`): local background, peak height, width at half maximum and
saturated plateau on a window of raw samples, then the centre by the chosen method (three-point
``parabola`` / ``gaussian``, iterated ``cog``, iterated ``steger``), with saturated stripes
refined on the flanks of their plateau. The methods are described in that module's docstring.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import ArrayLike, NDArray

if TYPE_CHECKING:
    from laserkit.laser.stripes import StripeParams

__all__ = ["FWHM_PER_SIGMA", "Peaks", "fast_clip", "measure_peaks", "subpixel_centres"]  # for laserkit.laser.stripes

FWHM_PER_SIGMA = 2.0 * np.sqrt(2.0 * np.log(2.0))


def fast_clip(a: NDArray, lo: ArrayLike, hi: ArrayLike) -> NDArray:
    """``np.clip`` without its wrapper's overhead (10 us against 6.5 us a call on small arrays)."""
    return np.minimum(np.maximum(a, lo), hi)


@dataclass(frozen=True)
class Peaks:
    """Measurements of K candidates on their windows of n = 2h + 1 raw samples (window index h
    is the detected row)."""

    P: NDArray[np.float64]  # (K, n) samples minus the local background
    sat: NDArray[np.bool_]  # (K, n) raw sample saturated
    bg: NDArray[np.float64]  # (K,) local background
    m: NDArray[np.intp]  # (K,) index of the peak sample (first plateau sample when saturated)
    peak: NDArray[np.float64]  # (K,) P at m
    x_left: NDArray[np.float64]  # (K,) half-maximum crossings (window coordinates)
    x_right: NDArray[np.float64]
    ok_width: NDArray[np.bool_]  # (K,) both crossings found and the stripe not too wide
    is_sat: NDArray[np.bool_]  # (K,)
    plat_lo: NDArray[np.intp]  # (K,) saturated plateau (m, m when not saturated)
    plat_hi: NDArray[np.intp]

    @property
    def width(self) -> NDArray[np.float64]:
        return self.x_right - self.x_left


def _half_max_crossings(P: NDArray[np.float64], m: NDArray[np.intp], level: NDArray[np.float64],
                        log: bool = False) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.bool_]]:
    """Subpixel window positions where P falls below ``level`` left and right of sample m
    (interpolated linearly in P, or in log P)."""
    K, n = P.shape
    J = np.arange(n)
    k = np.arange(K)
    below = P < level[:, None]
    left = below & (J[None, :] < m[:, None])
    right = below & (J[None, :] > m[:, None])
    # Last True left of m, first True right of m (argmax of booleans stops at the first True).
    jl = n - 1 - np.argmax(left[:, ::-1], axis=1)
    jr = np.argmax(right, axis=1)
    ok = left[k, jl] & right[k, jr]
    jl_c = fast_clip(jl, 0, n - 2)
    jr_c = fast_clip(jr, 1, n - 1)
    a, b = P[k, jl_c], P[k, jl_c + 1]
    c, d = P[k, jr_c], P[k, jr_c - 1]
    if log:
        tiny = 1e-6 * np.maximum(level, 1e-30)
        a, b, c, d, lv = (np.log(np.maximum(v, tiny)) for v in (a, b, c, d, level))
    else:
        lv = level
    xl = jl_c + (lv - a) / np.where(b - a > 0, b - a, 1.0)
    xr = jr_c - (lv - c) / np.where(d - c > 0, d - c, 1.0)
    return xl, xr, ok


def measure_peaks(win: NDArray[np.float64], sat: NDArray[np.bool_], p: StripeParams, noise: NDArray[np.float64]
             ) -> Peaks:
    """Local background, peak sample, plateau and half-maximum crossings of each candidate."""
    K, n = win.shape
    h = n // 2
    k = np.arange(K)
    J = np.arange(n)[None, :]
    # Brightest raw sample within +-1 of the detection; the first saturated one when saturated.
    sat_near = sat[:, h - 1: h + 2]
    is_sat = np.asarray(sat_near.any(axis=1), bool)
    m = h - 1 + np.where(is_sat, np.argmax(sat_near, axis=1), np.argmax(win[:, h - 1: h + 2], axis=1))
    # Plateau: the run of saturated samples containing m.
    left_ns = ~sat & (J <= m[:, None])
    right_ns = ~sat & (J >= m[:, None])
    lo = np.where(left_ns.any(axis=1), n - np.argmax(left_ns[:, ::-1], axis=1), 0)
    hi = np.where(right_ns.any(axis=1), np.argmax(right_ns, axis=1) - 1, n - 1)
    plat_lo = np.where(is_sat, lo, m)
    plat_hi = np.where(is_sat, hi, m)
    # Background, first guess: the lower of the window's two ends.
    bg = np.minimum(win[:, :3].mean(axis=1), win[:, -3:].mean(axis=1))
    xl, xr, ok = _half_max_crossings(win, plat_lo, 0.5 * (bg + win[k, m]))
    # Refined with the flanks 0.75 FWHM + 1 px beyond the half-maximum points (3 samples each).
    off = np.ceil(0.75 * np.where(ok, xr - xl, 2.0)).astype(np.intp) + 1
    lj = np.floor(xl).astype(np.intp) - off
    rj = np.ceil(xr).astype(np.intp) + off
    left = sum(win[k, fast_clip(lj - i, 0, n - 1)] for i in range(3)) / 3
    right = sum(win[k, fast_clip(rj + i, 0, n - 1)] for i in range(3)) / 3
    # The mean of both flanks when they agree within their noise, else the lower one (the
    # other may lie on a second stripe or a brighter surface).
    agree = np.abs(left - right) < 4.0 * noise / np.sqrt(3.0)
    bg = np.where(agree, 0.5 * (left + right), np.minimum(left, right))
    P = win - bg[:, None]
    peak = P[k, m]
    xl, xr, ok = _half_max_crossings(P, plat_lo, 0.5 * peak)
    # Clipping widens a saturated stripe's half-maximum: there the plateau is what must fit.
    fwhm_limit = np.where(is_sat, 2.0 * p.max_width_px, p.max_width_px)
    ok = np.asarray(ok & ((xr - xl) <= fwhm_limit) & ((plat_hi - plat_lo + 1) <= 1.5 * p.max_width_px), bool)
    return Peaks(P, sat, bg, m, peak, xl, xr, ok, is_sat, plat_lo, plat_hi)


# ---------------------------------------------------------------------------------- subpixel
def _three_point(P: NDArray[np.float64], m: NDArray[np.intp], floor: NDArray[np.float64] | None = None
                 ) -> NDArray[np.float64]:
    """Offset of the vertex of the parabola through P[m-1], P[m], P[m+1], or with ``floor``
    (the noise level, K,) through their logarithms, samples below the floor raised to it."""
    k = np.arange(P.shape[0])
    a, b, c = P[k, m - 1], P[k, m], P[k, m + 1]
    if floor is not None:
        fl = np.maximum(floor, 1e-6 * np.abs(b))
        b = np.maximum(b, fl)
        a, b, c = np.log(np.maximum(a, fl)), np.log(b), np.log(np.maximum(c, fl))
    den = a - 2.0 * b + c
    peak = den < 0
    return fast_clip(np.where(peak, 0.5 * (a - c) / np.where(peak, den, -1.0), 0.0), -0.5, 0.5)


def _cog(P: NDArray[np.float64], x0: NDArray[np.float64], half: NDArray[np.float64], iters: int
         ) -> NDArray[np.float64]:
    """Iterated centre of gravity in a window [x - half, x + half] with fractional edge weights."""
    J = np.arange(P.shape[1], dtype=np.float64)[None, :]
    x = x0.copy()
    for _ in range(iters):
        w = fast_clip(half[:, None] + 0.5 - np.abs(J - x[:, None]), 0.0, 1.0) * P
        s = w.sum(axis=1)
        ok = s > 0
        x_new = np.where(ok, (w * J).sum(axis=1) / np.where(ok, s, 1.0), x)
        x = fast_clip(x_new, x - 1.0, x + 1.0)
    return x


def _steger(P: NDArray[np.float64], m: NDArray[np.intp], sigma: NDArray[np.float64], iters: int
            ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Zero of the first derivative of the Gaussian-smoothed profile, by Newton's method from the
    sample m, and whether the second derivative there is negative (a ridge).

    Works on a sub-window of the kernel's reach (4 sigma + 1) around m (3 times fewer samples
    than the whole window for typical stripes).
    """
    K, n = P.shape
    R = int(min(n // 2, np.ceil(4.0 * float(sigma.max(initial=1.0)) + 2.0)))
    idx = fast_clip(m[:, None] + np.arange(-R, R + 1)[None, :], 0, n - 1)
    Q = P[np.arange(K)[:, None], idx]
    # A sample clipped to the window's end carries no information: weight 0.
    Q = np.where(idx == m[:, None] + np.arange(-R, R + 1)[None, :], Q, 0.0)
    J = np.arange(-R, R + 1, dtype=np.float64)[None, :]
    inv_s2 = 1.0 / (sigma * sigma)
    reach = (4.0 * sigma + 1.0)[:, None]
    x = np.zeros(K)  # offset from m
    ridge = np.ones(K, bool)
    for _ in range(iters):
        t = J - x[:, None]  # sample position relative to the evaluation point
        tt = t * t * inv_s2[:, None]
        g = np.exp(-0.5 * tt) * (np.abs(t) <= reach)
        # d/dx of sum_j Q_j G(x - j): G'(x - j) = -(x - j)/s^2 G = t/s^2 G; G'' = (t^2/s^2 - 1)/s^2 G.
        gq = g * Q
        r1 = (gq * t).sum(axis=1)
        r2 = (gq * (tt - 1.0)).sum(axis=1)
        ridge = r2 < 0
        step = np.where(ridge, -r1 / np.where(ridge, r2, -1.0), 0.0)
        x = x + fast_clip(step, -1.0, 1.0)
    return m + x, ridge


def _saturated_centre(c: Peaks, idx: NDArray[np.intp], noise: NDArray[np.float64]
                      ) -> NDArray[np.float64]:
    """Centre of saturated stripes: the plateau's centre refined on its edges.

    A Gaussian (a parabola in log P, weighted by P^2) is fitted to up to 3 unsaturated samples
    on each side of the plateau. The fit is kept when it has samples on both sides, a peak above
    the plateau and its vertex on the plateau; otherwise the midpoint of the two half-level
    crossings (interpolated in log P), and without those the plateau's centre.
    """
    lo, hi = c.plat_lo[idx], c.plat_hi[idx]
    centre = 0.5 * (lo + hi)
    Pi = c.P[idx]
    top = c.peak[idx]
    n = Pi.shape[1]
    # The 3 samples on each side of the plateau.
    j = np.concatenate([lo[:, None] - np.arange(3, 0, -1)[None, :], hi[:, None] + np.arange(1, 4)[None, :]], axis=1)
    inside = (j >= 0) & (j < n)
    jc = fast_clip(j, 0, n - 1)
    r = np.arange(idx.size)[:, None]
    v = Pi[r, jc]
    floor = np.maximum(3.0 * noise[idx], 0.005 * top)[:, None]
    use = inside & (v > floor) & ~c.sat[idx][r, jc]
    left_n = use[:, :3].sum(axis=1)
    right_n = use[:, 3:].sum(axis=1)
    x = j - centre[:, None]
    x2 = x * x
    rel = np.where(use, v, 1.0) / np.maximum(top, 1e-30)[:, None]
    y = np.log(rel)
    w = np.where(use, rel * rel, 0.0)  # var(log P) ~ sigma^2 / P^2
    wx, wx2 = w * x, w * x2
    S = [w.sum(axis=1), wx.sum(axis=1), wx2.sum(axis=1), (wx2 * x).sum(axis=1), (wx2 * x2).sum(axis=1)]
    T = [(w * y).sum(axis=1), (wx * y).sum(axis=1), (wx2 * y).sum(axis=1)]
    A = np.stack([np.stack([S[0], S[1], S[2]], -1), np.stack([S[1], S[2], S[3]], -1),
                  np.stack([S[2], S[3], S[4]], -1)], -2)
    good = (left_n >= 1) & (right_n >= 1) & (left_n + right_n >= 3)
    good &= np.abs(np.linalg.det(A)) > 1e-12
    sol = np.zeros((idx.size, 3))
    if np.any(good):
        sol[good] = np.linalg.solve(A[good], np.stack(T, -1)[good][:, :, None])[:, :, 0]
    a, b, q = sol[:, 0], sol[:, 1], sol[:, 2]
    good &= q < 0
    shift = np.where(good, -b / (2.0 * np.where(good, q, -1.0)), 0.0)
    log_peak = a - b * b / (4.0 * np.where(good, q, -1.0))  # log(fitted peak / plateau)
    good &= (np.abs(shift) <= 0.5 * (hi - lo) + 0.5) & (log_peak > -0.05)
    xl, xr, ok = _half_max_crossings(Pi, lo, 0.5 * top, log=True)
    return np.where(good, centre + shift, np.where(ok, 0.5 * (xl + xr), centre))


def subpixel_centres(c: Peaks, method: str, p: StripeParams, noise: NDArray[np.float64]) -> NDArray[np.float64]:
    """Window coordinate of each candidate's centre (K,)."""
    P, m = c.P, c.m
    if method == "argmax":
        x = m.astype(np.float64)
    elif method == "parabola":
        x = m + _three_point(P, m)
    elif method == "gaussian":
        x = m + _three_point(P, m, noise)
    elif method == "cog":
        fw = np.where(c.ok_width, c.width, 2.0)
        half = np.maximum(p.cog_window * fw, 1.5)
        x0 = m + _three_point(P, m)
        x = _cog(P, x0, half, p.cog_iterations)
    else:  # steger, auto
        fw = np.where(c.ok_width, c.width, 2.0)
        thin = (fw < p.auto_fwhm_px) if method == "auto" else np.zeros(m.shape, bool)
        x = np.empty(m.shape)
        t, w = np.flatnonzero(thin), np.flatnonzero(~thin)
        x[t] = m[t] + _three_point(P[t], m[t], noise[t])
        sigma = fast_clip(p.steger_sigma * fw[w] / FWHM_PER_SIGMA, p.steger_min_sigma_px,
                      max(p.steger_min_sigma_px, p.max_width_px / 2))
        x[w], ridge = _steger(P[w], m[w], sigma, p.steger_iterations)
        # Not a ridge where Newton ended (r'' >= 0: a flat or noisy top): the 3-point estimate.
        nr = w[~ridge]
        x[nr] = m[nr] + _three_point(P[nr], m[nr], noise[nr])
    sat = np.flatnonzero(c.is_sat)
    if sat.size:
        if method == "argmax":
            x[sat] = 0.5 * (c.plat_lo[sat] + c.plat_hi[sat])
        else:
            x[sat] = _saturated_centre(c, sat, noise)
    return x
