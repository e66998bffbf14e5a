"""Candidate search of the tracking detectors: HSV thresholds adapted to the image, and
template matching (``TM_CCOEFF_NORMED``) with a synthesised or given template."""

from __future__ import annotations

from functools import cache

import numpy as np
from numpy.typing import NDArray

from laserkit.errors import InputError
from laserkit.laser.colour import HSV_HUES, _check_rgb, _LazyContrast, _max_dn, colour_contrast
from laserkit.laser.spot_noise import _noise_sparse

# The published tracking detectors, made robust for a white board under changing light:
#
# * Both look for the dot in a *colour-contrast* map whose channel weights are orthogonal to
#   white light (so the board, its shading and its glare cancel at every brightness) and to
#   the other laser colour (so the robot's own red dot, even on top of the green one, neither
#   makes a candidate nor pulls the centre): ``w = white x rgb(other laser)``. For green that is
#   about ``G - B``; the colour excess ``G - (R + B) / 2`` would see a nearby red dot as a deep
#   hole and shift the centre away from it.
# * HSV thresholds adapt to the image: saturation and value must stand out from the image's own
#   statistics (a white board is dim grey in dim light and near white in bright light, where a
#   fixed ``S > 80`` misses the dot); the green hue window reaches yellow because a red dot on
#   top of a green one makes yellow pixels.
# * Template matching (TM_CCOEFF_NORMED) searches a 2x area-downsampled contrast map first, then
#   scores each candidate with the full-resolution template; both stages refuse windows without
#   contrast above the noise, where the normalised score is undefined.


def synthesize_template(radius_px: float = 2.0, size: int | None = None) -> NDArray[np.float32]:
    """A Gaussian spot template (float32, square, odd size) for template matching."""
    if radius_px <= 0:
        raise InputError(f"template radius_px must be > 0, got {radius_px}")
    n = size or int(2 * np.ceil(4 * radius_px) + 1)
    if n < 3 or n % 2 == 0:
        raise InputError(f"template size must be odd and >= 3, got {n}")
    c = (n - 1) / 2
    yy, xx = np.mgrid[0:n, 0:n]
    return np.exp(-((xx - c) ** 2 + (yy - c) ** 2) / (2 * radius_px**2)).astype(np.float32)

_COARSE_MIN_SIDE = 240  # images at least this large are searched at reduced resolution first
_MAX_CANDIDATES = 16  # per colour, strongest first (a real dot dominates its matched filter)


def _median_u8(x: NDArray[np.uint8]) -> float:
    """Median of uint8 values from their histogram (O(n), no sort)."""
    c = np.cumsum(np.bincount(x.ravel(), minlength=256))
    return float(np.searchsorted(c, (c[-1] + 1) // 2))


def hsv_thresholds(image: NDArray) -> tuple[int, int]:
    """Adaptive (min saturation, min value) for the HSV detector, 8-bit HSV units.

    From a strided sample of the image: saturation must exceed the background's median by 6
    robust standard deviations (at least 20, at most 150: noise makes dim grey pixels look
    saturated), value its median by 6 standard deviations of the pixel noise (at least 10 DN).
    """
    import cv2

    img = _check_rgb(image)
    img8 = img if img.dtype == np.uint8 else np.clip(img / _max_dn(img) * 255, 0, 255).astype(np.uint8)
    H, W = img8.shape[:2]
    step = max(1, int(np.sqrt(H * W / 20_000)))
    hsv = cv2.cvtColor(np.ascontiguousarray(img8[::step, ::step]), cv2.COLOR_RGB2HSV)
    sat, val = hsv[:, :, 1], hsv[:, :, 2]
    s_med = _median_u8(sat)
    s_sd = 1.4826 * _median_u8(np.abs(sat.astype(np.int16) - int(s_med)).astype(np.uint8))
    v_med = _median_u8(val)
    d = np.abs(val[:, 1:].astype(np.int16) - val[:, :-1]).astype(np.uint8)
    v_noise = 1.4826 * _median_u8(d) / np.sqrt(2.0)
    s_min = int(np.clip(np.ceil(s_med + 6.0 * max(s_sd, 1.0)), 20, 150))
    v_min = int(np.clip(np.ceil(v_med + max(6.0 * v_noise, 10.0)), 10, 250))
    return s_min, v_min


@cache
def _template(radius_px: float, size: int | None = None) -> NDArray[np.float32]:
    """:func:`synthesize_template`, cached (read-only): the matcher asks for the same few per spot."""
    t = synthesize_template(radius_px, size)
    t.setflags(write=False)
    return t


def _hsv_candidates(img: NDArray, color: str, cmap: _LazyContrast, s_min: int, v_min: int
                    ) -> list[tuple[int, int]]:
    """Peaks of the contrast map inside the blobs of the HSV mask, as (v, u).

    Blobs are the connected components of the mask any-pooled 4x (labelling the full-size mask
    costs 2 ms; pixels of one spot are never more than 4 px apart); each blob's peak is taken at
    full resolution among its mask pixels.
    """
    import cv2

    img8 = img if img.dtype == np.uint8 else np.clip(img / _max_dn(img) * 255, 0, 255).astype(np.uint8)
    hsv = cv2.cvtColor(img8, cv2.COLOR_RGB2HSV)
    mask = None
    for h0, h1 in HSV_HUES[color]:
        m = cv2.inRange(hsv, (h0, s_min, v_min), (h1, 255, 255))
        mask = m if mask is None else cv2.bitwise_or(mask, m)
    H, W = mask.shape
    pool = 4 if min(H, W) >= 64 else 1
    small = cv2.resize(mask, (W // pool, H // pool), interpolation=cv2.INTER_AREA) if pool > 1 else mask
    n, _, stats, _ = cv2.connectedComponentsWithStats((small > 0).astype(np.uint8), connectivity=8)
    order = (np.argsort(-stats[1:, cv2.CC_STAT_AREA])[:_MAX_CANDIDATES] + 1) if n > 1 else []
    out = []
    for k in order:
        x, y, w, h = (int(v) for v in stats[k, :4])
        y0, y1, x0, x1 = y * pool, min((y + h + 1) * pool, H), x * pool, min((x + w + 1) * pool, W)
        sub = np.where(mask[y0:y1, x0:x1] > 0, cmap[y0:y1, x0:x1], -np.inf)
        j, i = np.unravel_index(int(np.argmax(sub)), sub.shape)
        if np.isfinite(sub[j, i]):
            out.append((y0 + j, x0 + i))
    return out


def _check_template(template: NDArray) -> NDArray[np.float32]:
    t = np.asarray(template, np.float32)
    if t.ndim != 2 or min(t.shape) < 3:
        raise InputError(f"template must be a 2D array of at least 3x3, got shape {t.shape}")
    if not np.all(np.isfinite(t)):
        raise InputError("template holds NaN or infinite values")
    if float(t.std()) < 1e-6 * max(float(np.abs(t).max()), 1e-12):
        # TM_CCOEFF_NORMED divides by the template's deviation: a flat template scores 1.0
        # everywhere, which would report a spot at every pixel.
        raise InputError("template is flat (zero variance): TM_CCOEFF_NORMED is undefined for it")
    return t


def _matched_filter(m: NDArray[np.float32], t: NDArray[np.float32], gaussian: bool = False) -> NDArray[np.float32]:
    """The numerator of TM_CCOEFF_NORMED at every pixel (centred, same size): the correlation of
    ``m`` with the zero-mean template, ``sum (t - mean t) m``.

    A separable template (a synthesised Gaussian, ``gaussian=True``, or any rank-1 template) is a
    separable filter minus the template mean times a box sum: two cheap passes
    (``cv2.matchTemplate`` correlates through a DFT and costs about 8 ms on a 640x480 float map,
    single-threaded). Other templates go through ``cv2.filter2D`` with ``t - mean t``.
    """
    import cv2

    n0, n1 = t.shape
    t_mean = float(t.mean())
    if gaussian:  # outer(k, k) with k = 1 at the centre: the middle row is k
        ky = kx = np.ascontiguousarray(t[n0 // 2], np.float32).reshape(-1, 1)
        separable = True
    else:
        u, sv, vt = np.linalg.svd(t.astype(np.float64))
        separable = sv.size > 1 and sv[1] <= 1e-6 * sv[0]
        ky = (u[:, 0] * np.sqrt(sv[0])).astype(np.float32).reshape(-1, 1)
        kx = (vt[0] * np.sqrt(sv[0])).astype(np.float32).reshape(-1, 1)
    if separable:
        corr = cv2.sepFilter2D(m, cv2.CV_32F, kx, ky, borderType=cv2.BORDER_REPLICATE)
        box = cv2.boxFilter(m, cv2.CV_32F, (n1, n0), normalize=False, borderType=cv2.BORDER_REPLICATE)
        return cv2.scaleAdd(box, -t_mean, corr)
    return cv2.filter2D(m, cv2.CV_32F, (t - np.float32(t_mean)).astype(np.float32), borderType=cv2.BORDER_REPLICATE)


def _template_candidates(img: NDArray, color: str, cmap: NDArray | _LazyContrast, noise: float,
                         template: NDArray | None, radius_px: float, min_score: float, threshold_sigma: float
                         ) -> list[tuple[int, int, float, float, float]]:
    """Template matches above ``min_score``, as full-resolution (v, u, TM_CCOEFF_NORMED score, dv, du):
    the integer position and the subpixel offset of the score's maximum.

    Two stages. Search: on the 2x area-downsampled contrast map (full resolution below 240 px),
    the local maxima of the TM_CCOEFF_NORMED numerator (the matched filter of the zero-mean
    template) that stand ``threshold_sigma`` noise deviations above zero; windows without such
    contrast are where the normalised score is undefined. Decision: the full-resolution
    TM_CCOEFF_NORMED score of the template in a small window around each, kept above
    ``min_score``.
    """
    import cv2

    H, W = img.shape[:2]
    t_full = _check_template(template) if template is not None else _template(radius_px)
    f = 4 if min(H, W) >= 2 * _COARSE_MIN_SIDE else 2 if min(H, W) >= _COARSE_MIN_SIDE else 1
    small = img
    for _ in range(f.bit_length() - 1):  # halvings: one 4x INTER_AREA resize is 4x slower than two 2x
        small = cv2.resize(small, (small.shape[1] // 2, small.shape[0] // 2), interpolation=cv2.INTER_AREA)
    cs = np.ascontiguousarray(colour_contrast(small, color))
    # Averaging in uint8 rounds every level to a whole DN: on a smooth board that makes coherent
    # steps of 1 DN which the MAD of neighbour differences does not see (most differences are 0)
    # but the matched filter does (dozens of false 5-sigma peaks at 0.3 DN). Rounding adds about
    # 0.45 DN (uniform, 1/12 DN^2 per channel) to the contrast: the noise is at least that.
    noise_s = _noise_sparse(cs, floor=0.5 if f > 1 else 0.3)
    if f == 1:
        ts = t_full
    elif template is None:
        rc = max(radius_px / f, 0.5)
        ts = _template(rc, 5 if rc <= 0.7 else None)  # 5x5 reaches 3 sigma of a small coarse spot
    else:
        ts = cv2.resize(t_full, (max(t_full.shape[1] // f, 3), max(t_full.shape[0] // f, 3)),
                        interpolation=cv2.INTER_AREA)
        if float(ts.std()) < 1e-6 * max(float(np.abs(ts).max()), 1e-12):
            ts = t_full  # too small to downsample: search with it as is
    num = _matched_filter(cs, ts, gaussian=template is None)
    thr = threshold_sigma * noise_s * float(np.sqrt(np.sum((ts - ts.mean()) ** 2)))
    is_peak = cv2.bitwise_and(cv2.compare(num, cv2.dilate(num, np.ones((3, 3), np.uint8)), cv2.CMP_GE),
                              cv2.compare(num, float(thr), cv2.CMP_GT))
    nz = cv2.findNonZero(is_peak)
    peaks = np.zeros((0, 2), np.intp) if nz is None else nz.reshape(-1, 2)[:, ::-1]
    if len(peaks) > 1:  # strongest first; one peak per spot (a saturated spot can make two)
        peaks = peaks[np.argsort(-num[peaks[:, 0], peaks[:, 1]])]
        kept: list[NDArray] = []
        for pk in peaks:
            if all(abs(int(pk[0]) - int(q[0])) + abs(int(pk[1]) - int(q[1])) > 2 for q in kept):
                kept.append(pk)
            if len(kept) == _MAX_CANDIDATES:
                break
        peaks = np.array(kept)
    # Spots vary in size with distance, and a saturated spot is wider still and, on a bright
    # background where every channel clips in its core, a ring in the contrast map: synthesised
    # templates are tried at 0.6, 1, 2 and 3 times the radius and the best score counts.
    scales = [_template(radius_px * k) for k in (1.0, 0.6, 2.0, 3.0)] if template is None else [t_full]
    temps = scales
    big = max(max(t.shape) for t in temps)
    m = f + 1  # search margin at full resolution, px
    out = []
    for j, i in peaks:
        vc, uc = int(f * j + (f - 1) / 2 + 0.5), int(f * i + (f - 1) / 2 + 0.5)
        # One contrast window for every scale (the largest template's), clipped at the border.
        R = big // 2 + m
        Y0, X0 = max(vc - R, 0), max(uc - R, 0)
        full = np.ascontiguousarray(cmap[Y0 : min(vc + R + 1, H), X0 : min(uc + R + 1, W)])
        best, at, sub = -1.0, (0, 0), (0.0, 0.0)
        if len(temps) == 4 and (img[max(vc - 2, 0):vc + 3, max(uc - 2, 0):uc + 3] >= _max_dn(img)).any():
            temps = [scales[2], scales[0], scales[3], scales[1]]  # saturated: a wide template first
        else:
            temps = scales
        for t in temps:
            th, tw = t.shape
            y0, x0 = vc - m - th // 2 - Y0, uc - m - tw // 2 - X0
            y1, x1 = y0 + th + 2 * m, x0 + tw + 2 * m
            if y0 < 0 or x0 < 0 or y1 > full.shape[0] or x1 > full.shape[1]:
                continue  # too close to the border for this template
            win = full[y0:y1, x0:x1]
            res = cv2.matchTemplate(win, t, cv2.TM_CCOEFF_NORMED)
            _, sc, _, (bi, bj) = cv2.minMaxLoc(res)
            if float(cv2.meanStdDev(win[bj : bj + th, bi : bi + tw])[1][0, 0]) <= 1.2 * noise:
                continue  # no contrast in this window (a large one dilutes a small spot): score undefined
            if sc > best:
                best, at = sc, (Y0 + y0 + bj + th // 2, X0 + x0 + bi + tw // 2)
                sub = (_vertex(res, bj, bi, 0), _vertex(res, bj, bi, 1))
            if best >= 0.9:
                break  # a good match at this scale already
        if best >= min_score:
            out.append((at[0], at[1], float(min(best, 1.0)), *sub))
    return out


def _vertex(a: NDArray, j: int, i: int, axis: int) -> float:
    """Subpixel offset (within +-0.5) of a maximum of ``a`` at (j, i) along an axis: the vertex of
    the parabola through it and its two neighbours (0 at the border). A start for refine_centre:
    it converges in fewer iterations from there (its steps shrink by about half per iteration)."""
    n = a.shape[axis]
    k = j if axis == 0 else i
    if not 0 < k < n - 1:
        return 0.0
    lo, mid, hi = (float(a[j - 1, i]), float(a[j, i]), float(a[j + 1, i])) if axis == 0 else \
        (float(a[j, i - 1]), float(a[j, i]), float(a[j, i + 1]))
    den = lo - 2.0 * mid + hi
    return float(np.clip(0.5 * (lo - hi) / den, -0.5, 0.5)) if den < 0 else 0.0

