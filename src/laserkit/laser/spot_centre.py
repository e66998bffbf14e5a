"""Subpixel centres of laser spots and their predicted standard deviations: the iterated
Gaussian-weighted centroid, a 2D Gaussian fit, and for saturated spots a fit to the unclipped
pixels."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from laserkit.errors import EstimationError
from laserkit.laser.colour import (
    _CH,
    COLOURS,
    _LazyContrast,
    _LazyExcess,
    colour_excess,
    contrast_weights,
    excess_weights,
)


def _moments(w: NDArray, uu: NDArray, vv: NDArray) -> tuple[float, float, float, float, float, float]:
    s = float(w.sum())
    cu = float((w * uu).sum() / s)
    cv = float((w * vv).sum() / s)
    duu = float((w * (uu - cu) ** 2).sum() / s)
    dvv = float((w * (vv - cv) ** 2).sum() / s)
    duv = float((w * (uu - cu) * (vv - cv)).sum() / s)
    return s, cu, cv, duu, dvv, duv


def _half_max_window(cmap: NDArray | _LazyContrast, u: float, v: float, ri: int, *, exact_median: bool
                     ) -> tuple[int, int, NDArray, float, NDArray, float]:
    """The window of half-size ``ri`` around (u, v) with the background (median of its border
    ring) subtracted, and the spot's size in it: (row and column of the window's corner, the
    window w, peak above background of the 3x3-smoothed window, the pixels above half maximum,
    the Gaussian sigma (px, >= 0.6) with that area). ``exact_median``: the ring's median as
    ``np.median`` (mean of the two middle values); otherwise the upper middle value (one
    partition), which the saturated-spot path uses.

    Raises
    ------
    EstimationError
        The window is cut to under 5 px by the image border, or holds nothing above background.
    """
    H, W = cmap.shape
    a0, a1 = max(int(round(v)) - ri, 0), min(int(round(v)) + ri + 1, H)
    b0, b1 = max(int(round(u)) - ri, 0), min(int(round(u)) + ri + 1, W)
    if a1 - a0 < 5 or b1 - b0 < 5:
        raise EstimationError(f"spot at ({u:.1f}, {v:.1f}) too close to the image border")
    win = np.asarray(cmap[a0:a1, b0:b1], np.float64)
    ring = np.concatenate([win[0], win[-1], win[1:-1, 0], win[1:-1, -1]])
    w = win - float(np.median(ring) if exact_median else np.partition(ring, ring.size // 2)[ring.size // 2])
    sm = (w[:-2, :-2] + w[:-2, 1:-1] + w[:-2, 2:] + w[1:-1, :-2] + w[1:-1, 1:-1] + w[1:-1, 2:]
          + w[2:, :-2] + w[2:, 1:-1] + w[2:, 2:]) / 9.0
    peak = float(max(sm.max(), w.max() * 0.5))
    if peak <= 0:
        raise EstimationError(f"spot at ({u:.1f}, {v:.1f}) vanished in refinement")
    above = w >= 0.5 * max(float(w.max()), peak)
    radius = max(float(np.sqrt(max(int(np.count_nonzero(above)), 1) / (2 * np.pi * np.log(2.0)))), 0.6)
    return a0, b0, w, peak, above, radius


def _elongation(au: NDArray, av: NDArray) -> float:
    """Ratio of the principal axes of the second moment of pixel coordinates (au, av) (each
    pixel a unit square: + 1/12 per axis)."""
    duu, dvv = float(au.var()) + 1 / 12, float(av.var()) + 1 / 12
    duv = float(((au - au.mean()) * (av - av.mean())).mean())
    tr, det = duu + dvv, duu * dvv - duv * duv
    disc = np.sqrt(max(tr * tr / 4 - det, 0.0))
    return float(np.sqrt(max(tr / 2 + disc, 1e-9) / max(tr / 2 - disc, 1e-9)))


def refine_centre(
    excess: NDArray,
    u0: float,
    v0: float,
    noise_dn: float,
    *,
    window_radius_px: float | None = None,
    iterations: int = 8,
) -> tuple[float, float, float, float, float, float]:
    """Subpixel centre of a spot: the iteratively Gaussian-weighted centroid.

    The background (median of a ring around the spot) is subtracted, then the centroid is
    taken with a Gaussian weight of the spot's own width centred on the current estimate, and
    iterated. For a symmetric spot the fixed point is the true centre; unlike a thresholded
    window centroid, noise pixels far from the spot get almost no weight, so dim spots are
    measured nearly as well as a Gaussian fit (maximum likelihood) at a fraction of the cost.

    Parameters
    ----------
    excess : ndarray, shape (H, W)
        Colour-excess (or intensity) map.
    u0, v0 : float
        Starting point, px.
    noise_dn : float
        Noise standard deviation of the map.
    window_radius_px : float, optional
        Fixed half-size of the measurement window (default: 3 spot widths + 2 px).

    Returns
    -------
    u, v : float
        Centre, px.
    sigma_px : float
        Predicted standard deviation of each coordinate from the noise (linearised fixed point
        of the weighted centroid).
    peak : float
        Peak above background (of a 3x3-smoothed window, so noise does not inflate it).
    radius_px : float
        Gaussian sigma of the spot, from its area above half maximum.
    elongation : float
        Ratio of the principal axes of the weighted second moment.
    """
    u, v = float(u0), float(v0)
    # Width from the area above half maximum, in a first window.
    ri = int(np.ceil(window_radius_px)) if window_radius_px else 8
    for _ in range(6):  # grow the window until it holds the spot (blooms reach the 60 px cap)
        a0, b0, w, peak, above, radius = _half_max_window(excess, u, v, ri, exact_median=True)
        need = int(np.ceil(3.0 * radius + 2))
        if window_radius_px or need <= ri:
            break
        ri = min(need, 60)
    sg = max(radius, 0.8)
    vv, uu = np.mgrid[a0:a0 + w.shape[0], b0:b0 + w.shape[1]].astype(np.float64)
    wc = np.maximum(w, -3.0 * noise_dn)
    for _ in range(iterations):
        g = np.exp(-((uu - u) ** 2 + (vv - v) ** 2) / (2 * sg * sg))
        gw = g * wc
        s = float(gw.sum())
        if s <= 0:
            raise EstimationError(f"spot at ({u0:.1f}, {v0:.1f}) has no positive weight")
        un = float((gw * uu).sum() / s)
        vn = float((gw * vv).sum() / s)
        step = abs(un - u) + abs(vn - v)
        u, v = un, vn
        if step < 1e-4:
            break
        if abs(u - u0) > ri or abs(v - v0) > ri:
            raise EstimationError(f"spot at ({u0:.1f}, {v0:.1f}) drifted out of its window")
    g = np.exp(-((uu - u) ** 2 + (vv - v) ** 2) / (2 * sg * sg))
    gw = g * wc
    # The estimate is the root of F(u) = sum g(x - u) w (x - u); linearising,
    # var(u) = noise^2 sum g^2 (x - u)^2 / (dF/du)^2 with dF/du = sum g w (1 - (x - u)^2 / s^2).
    du2, dv2 = (uu - u) ** 2, (vv - v) ** 2
    den_u = float(np.sum(gw * (1.0 - du2 / (sg * sg))))
    den_v = float(np.sum(gw * (1.0 - dv2 / (sg * sg))))
    var_u = noise_dn**2 * float(np.sum(g * g * du2)) / max(den_u, 1e-12) ** 2
    var_v = noise_dn**2 * float(np.sum(g * g * dv2)) / max(den_v, 1e-12) ** 2
    sig = float(np.sqrt(0.5 * (var_u + var_v)))
    # Shape from the pixels above half maximum (a Gaussian weight would make streaks look round).
    elong = _elongation(uu[above], vv[above])
    return u, v, sig, peak, radius, elong


def _gaussian_fit(excess: NDArray[np.float32], u0: float, v0: float, radius: float
                  ) -> tuple[float, float, float]:
    """Least-squares fit of a circular 2D Gaussian plus a constant; returns (u, v, sigma_px)."""
    from scipy.optimize import least_squares

    H, W = excess.shape
    ri = int(np.ceil(max(3.0 * radius, 3.0)))
    a0, a1 = max(int(round(v0)) - ri, 0), min(int(round(v0)) + ri + 1, H)
    b0, b1 = max(int(round(u0)) - ri, 0), min(int(round(u0)) + ri + 1, W)
    win = excess[a0:a1, b0:b1].astype(np.float64)
    vv, uu = np.mgrid[a0:a1, b0:b1]
    bg0 = float(np.median(np.concatenate([win[0], win[-1]])))

    def resid(p: NDArray) -> NDArray:
        A, u, v, s, b = p
        return (A * np.exp(-((uu - u) ** 2 + (vv - v) ** 2) / (2 * s * s)) + b - win).ravel()

    p0 = [float(win.max() - bg0), u0, v0, max(radius, 0.5), bg0]
    res = least_squares(resid, p0, method="lm", x_scale="jac")
    if not res.success:
        raise EstimationError(f"Gaussian fit of the spot at ({u0:.1f}, {v0:.1f}) did not converge")
    J = res.jac
    dof = max(res.fun.size - 5, 1)
    s2 = float(res.fun @ res.fun) / dof
    try:
        cov = np.linalg.inv(J.T @ J) * s2
    except np.linalg.LinAlgError:
        raise EstimationError(f"Gaussian fit of the spot at ({u0:.1f}, {v0:.1f}) is degenerate") from None
    return float(res.x[1]), float(res.x[2]), float(np.sqrt(0.5 * (cov[1, 1] + cov[2, 2])))


def _recentre_beside_other_colour(img: NDArray, color: str, u: float, v: float, sig: float, radius: float,
                                  noise_excess: float, window_radius_px: float | None) -> tuple[float, float, float]:
    """The centre of a spot measured on the colour-contrast map when light of the other laser
    colour lies beside it. The colour excess sees the other laser as a deep hole (for green,
    ``G - (R+B)/2`` of a red dot is about -0.46 of its red), which pulls the centroid away: 0.3 px
    for a red and a green spot 3 px apart. The contrast map cancels the other laser (and white
    light), so the spot is measured as if alone. Elsewhere the excess's centre is kept."""
    H, W = img.shape[:2]
    r = int(np.ceil(3.0 * radius)) + 6
    a0, a1, b0, b1 = max(int(v) - r, 0), min(int(v) + r + 1, H), max(int(u) - r, 0), min(int(u) + r + 1, W)
    win = img[a0:a1, b0:b1]
    near = False
    for o in COLOURS:
        if o != color:
            oe = colour_excess(win, o)
            near = near or float(oe.max() - np.median(oe)) > 8.0 * noise_excess
    if not near:
        return u, v, sig
    scale = float(np.linalg.norm(contrast_weights(color)) / np.linalg.norm(excess_weights(color)))
    try:
        uc, vc, sc, *_ = refine_centre(_LazyContrast(img, color), u, v, noise_excess * scale,
                                       window_radius_px=window_radius_px)
    except EstimationError:
        return u, v, sig
    if (uc - u) ** 2 + (vc - v) ** 2 > max(radius, 1.5) ** 2:  # not the same spot: keep the first
        return u, v, sig
    return uc, vc, sc


def _centre_sigma(cmap: NDArray | _LazyContrast | _LazyExcess, img: NDArray, color: str, u: float, v: float,
                  radius: float, noise_dn: float, shot_per_dn: float, maxdn: float) -> float:
    """:func:`refine_centre`'s predicted sigma with the spot's own photon noise added.

    The same linearisation of the weighted-centroid fixed point, with the variance of each pixel
    ``noise^2 + shot_per_dn * max(w, 0)`` instead of the background's ``noise^2`` alone (bright
    spots are several times noisier than the board around them); clipped pixels carry no photon
    noise.
    """
    H, W = cmap.shape
    ri = min(max(8, int(np.ceil(3.0 * radius + 2))), 60)
    a0, a1 = max(int(round(v)) - ri, 0), min(int(round(v)) + ri + 1, H)
    b0, b1 = max(int(round(u)) - ri, 0), min(int(round(u)) + ri + 1, W)
    win = np.asarray(cmap[a0:a1, b0:b1], np.float64)
    w = win - float(np.median(np.concatenate([win[0], win[-1], win[1:-1, 0], win[1:-1, -1]])))
    sg = max(radius, 0.8)
    vv, uu = np.mgrid[a0:a1, b0:b1].astype(np.float64)
    du2, dv2 = (uu - u) ** 2, (vv - v) ** 2
    g = np.exp(-(du2 + dv2) / (2 * sg * sg))
    gw = g * np.maximum(w, -3.0 * noise_dn)
    var = noise_dn**2 + shot_per_dn * np.maximum(w, 0.0)
    clipped = img[a0:a1, b0:b1, _CH[color]] >= maxdn
    var[clipped] = noise_dn**2
    den_u = float(np.sum(gw * (1.0 - du2 / (sg * sg))))
    den_v = float(np.sum(gw * (1.0 - dv2 / (sg * sg))))
    var_u = float(np.sum(g * g * du2 * var)) / max(den_u, 1e-12) ** 2
    var_v = float(np.sum(g * g * dv2 * var)) / max(den_v, 1e-12) ** 2
    return float(np.sqrt(0.5 * (var_u + var_v)))


def _spot_features(cmap: NDArray | _LazyContrast, u0: int, v0: int, noise_dn: float
                   ) -> tuple[float, float, float, float, float, float]:
    """Rough centre and shape of a spot in one pass, as :func:`refine_centre` returns them
    (u, v, sigma_px, peak, radius_px, elongation): the centroid of the pixels above half maximum
    (a start for :func:`_censored_fit`, which measures the centre), and the same peak, radius
    and elongation definitions. sigma_px is a placeholder (0); the fit replaces it."""
    ri = 8
    for _ in range(2):
        a0, b0, w, peak, above, radius = _half_max_window(cmap, u0, v0, ri, exact_median=False)
        need = int(np.ceil(3.0 * radius + 2))
        if need <= ri:
            break
        ri = min(need, 30)
    jj, ii = np.nonzero(above)
    wa = w[jj, ii]
    au, av = ii + float(b0), jj + float(a0)
    u, v = float(wa @ au / wa.sum()), float(wa @ av / wa.sum())
    return u, v, 0.0, peak, radius, _elongation(au, av)


def _censored_fit(cmap: NDArray | _LazyContrast, img: NDArray, u0: float, v0: float, radius: float, noise_dn: float,
                  shot_per_dn: float, maxdn: float, iterations: int = 30) -> tuple[float, float, float]:
    """Centre of a (partly) saturated spot: an elliptical Gaussian plus a constant fitted to the
    pixels where no channel is clipped; returns (u, v, sigma_px).

    Clipping makes a flat top with sharp edges, and the weighted centroid of such a sampled shape
    is biased by the pixel grid (0.03 px on a 4x saturated spot in the simulation, six times its
    noise); clipped pixels carry no information on the centre other than that they are bright, so
    they are left out (censored). Any clipped channel counts: a saturated red dot next to a green
    one no longer cancels in the contrast map. Levenberg-Marquardt on 7 parameters (amplitude,
    centre, inverse covariance, background) with each pixel weighted by its variance
    ``noise^2 + shot_per_dn * signal``; ``sigma_px`` comes from the inverse normal matrix.
    Written out in numpy (a few hundred pixels, a 7x7 system) because ``scipy.optimize`` costs
    about 3 ms per spot in call overhead.

    Raises
    ------
    EstimationError
        Too few unclipped pixels, or the fit did not converge to a spot near the start.
    """
    H, W = cmap.shape
    ri = min(max(5, int(np.ceil(2.5 * radius + 3))), 30)
    a0, a1 = max(int(round(v0)) - ri, 0), min(int(round(v0)) + ri + 1, H)
    b0, b1 = max(int(round(u0)) - ri, 0), min(int(round(u0)) + ri + 1, W)
    win = np.asarray(cmap[a0:a1, b0:b1], np.float64)
    keep = (img[a0:a1, b0:b1] < maxdn).all(axis=2)
    y, x = np.nonzero(keep)
    z = win[y, x]
    if z.size < 12:
        raise EstimationError(f"saturated spot at ({u0:.1f}, {v0:.1f}): only {z.size} unclipped pixels around it")
    x = x + float(b0)
    y = y + float(a0)
    ring = np.concatenate([win[0], win[-1], win[1:-1, 0], win[1:-1, -1]])
    k = ring.size // 2
    bg = float(np.partition(ring, k)[k])
    zb = z - bg
    top = max(float(zb.max()), 1e-6)
    s2 = max(radius, 0.7) ** 2
    amp = 3.0 * top
    # Amplitude and width from the flank: ln(w) = ln(A) - r^2 / (2 s^2) by linear least squares on
    # the unclipped pixels between 15 % and 85 % of the highest. Amplitude and width are strongly
    # correlated in the fit; starting there instead of at a guess halves the iterations.
    fl = (zb > 0.15 * top) & (zb < 0.85 * top)
    if np.count_nonzero(fl) >= 5:
        r2 = (x[fl] - u0) ** 2 + (y[fl] - v0) ** 2
        lw = np.log(zb[fl])
        dr = r2 - r2.mean()
        den = float(dr @ dr)
        if den > 0:
            slope = float(dr @ (lw - lw.mean())) / den
            if slope < -1e-3:
                s2 = float(np.clip(-0.5 / slope, 0.2, 100.0))
                amp = float(np.clip(np.exp(lw.mean() - slope * r2.mean()), top, 1e3 * top))
    p = np.array([amp, u0, v0, 1.0 / s2, 0.0, 1.0 / s2, bg])
    wgt = 1.0 / (noise_dn**2 + shot_per_dn * np.maximum(zb, 0.0))
    # Jacobian rows (7, N): d/dA, d/du, d/dv, d/da11, d/da12, d/da22, d/db; few, large array
    # operations per iteration (the cost here is numpy's per-call overhead, not arithmetic).
    Q = np.empty((7, z.size))
    Q[6] = 1.0
    XY = np.stack([x, y])
    sw, swz = float(wgt.sum()), float(wgt @ z)
    quad = np.array([-0.5, -1.0, -0.5])[:, None]

    def model(p: NDArray) -> NDArray:  # residuals; fills Q; sets p's amplitude and background
        u, v, a11, a12, a22 = p[1:6]
        D = XY - np.array([[u], [v]])
        Q[3:6] = D[[0, 0, 1]] * D[[0, 1, 1]]  # dx^2, dx dy, dy^2
        e = np.exp(np.array([-0.5 * a11, -a12, -0.5 * a22]) @ Q[3:6])
        # Amplitude and background enter linearly: solve them exactly for this shape (variable
        # projection; the amplitude is the slow direction of the fit otherwise).
        we = wgt * e
        s_ee, s_e, s_ez = float(we @ e), float(we.sum()), float(we @ z)
        det = s_ee * sw - s_e * s_e
        if det > 1e-12 * s_ee * sw:
            p[0] = (s_ez * sw - s_e * swz) / det
            p[6] = (s_ee * swz - s_e * s_ez) / det
        Ae = p[0] * e
        Q[0] = e
        Q[1:3] = np.array([[a11, a12], [a12, a22]]) @ D
        Q[1:3] *= Ae
        Q[3:6] *= quad * Ae
        return Ae + (p[6] - z)

    r = model(p)
    Jp = Q.copy()
    cost = float(wgt @ (r * r))
    lam = 1e-3
    for _ in range(iterations):
        JW = Jp * wgt
        N = JW @ Jp.T
        g = JW @ r
        try:
            step = -np.linalg.solve(N + lam * np.diag(np.diag(N)), g)
        except np.linalg.LinAlgError:
            break
        pn = p + step
        if pn[0] <= 0 or pn[3] <= 0 or pn[5] <= 0 or pn[3] * pn[5] <= pn[4] ** 2:
            lam *= 10.0
            continue
        rn = model(pn)
        cn = float(wgt @ (rn * rn))
        if cn < cost:
            done = abs(step[1]) + abs(step[2]) < 2e-3  # px; LM converges fast: the last step is far smaller
            p, r, cost, lam = pn, rn, cn, max(lam / 10.0, 1e-7)
            Jp[:] = Q
            if done:
                break
        else:
            lam *= 10.0
            if lam > 1e6:
                break
    if abs(p[1] - u0) > 2.0 or abs(p[2] - v0) > 2.0:
        raise EstimationError(f"saturated spot at ({u0:.1f}, {v0:.1f}): the fit moved {abs(p[1] - u0):.1f}, "
                              f"{abs(p[2] - v0):.1f} px away")
    try:
        cov = np.linalg.inv((Jp * wgt) @ Jp.T)
    except np.linalg.LinAlgError:
        raise EstimationError(f"saturated spot at ({u0:.1f}, {v0:.1f}): degenerate fit") from None
    var = 0.5 * (cov[1, 1] + cov[2, 2])
    if not (np.isfinite(var) and var > 0):
        raise EstimationError(f"saturated spot at ({u0:.1f}, {v0:.1f}): degenerate fit")
    return float(p[1]), float(p[2]), float(np.sqrt(var))

