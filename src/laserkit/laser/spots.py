"""Laser spots in colour images: detection, colour classification, subpixel centres.

Three detectors share one candidate analysis and one subpixel refinement:

``excess`` (default)
    The colour-excess map ``E_red = R - (G + B) / 2`` (``E_green = G - (R + B) / 2``) cancels
    grey and white light exactly (walls, white boards, their glare) while a laser of that colour
    stands out. Candidates are found on a 4x max-pooled copy (fast on 5 Mpx frames), then
    measured at full resolution.
``hsv``
    The published colour threshold: hue window, minimum saturation and value in HSV.
``template``
    The published template matching with ``cv2.TM_CCOEFF_NORMED`` against a given template or
    a synthesised Gaussian spot; the correlation score is the confidence.

Each candidate is kept or rejected by size (saturation blooms, highlights), shape (streaks,
reflections off edges) and colour (white glare), and every rejection says why. Centres are the
background-subtracted intensity centroid of the colour-excess map in a window fitted to the
spot (iterated), or a least-squares 2D Gaussian fit (``centre="gaussian"``); each comes with
its standard deviation predicted from the image noise.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from laserkit.errors import EstimationError, InputError

__all__ = [
    "Spot",
    "Rejection",
    "SpotResult",
    "SpotParams",
    "detect_spots",
    "colour_excess",
    "refine_centre",
    "synthesize_template",
]

COLOURS = ("red", "green")
_CH = {"red": 0, "green": 1}


@dataclass(frozen=True)
class Spot:
    """One detected laser spot.

    Attributes
    ----------
    u, v : float
        Subpixel centre (px).
    color : str
        ``"red"`` or ``"green"``.
    sigma_px : float
        Predicted standard deviation of the centre along each axis, from the image noise.
    peak : float
        Peak of the background-subtracted colour excess (DN).
    area_px : int
        Pixels above the detection threshold.
    radius_px : float
        RMS radius of the spot (second moment).
    snr : float
        Peak over the noise standard deviation.
    saturated : bool
        Some pixel of the spot is at the maximum value.
    confidence : float
        In [0, 1]: template score, or a score from SNR and shape.
    """

    u: float
    v: float
    color: str
    sigma_px: float
    peak: float
    area_px: int
    radius_px: float
    snr: float
    saturated: bool
    confidence: float

    @property
    def uv(self) -> NDArray[np.float64]:
        return np.array([self.u, self.v])

    def to_dict(self) -> dict[str, object]:
        return {"u": self.u, "v": self.v, "color": self.color, "sigma_px": self.sigma_px, "peak": self.peak,
                "area_px": self.area_px, "snr": self.snr, "saturated": self.saturated, "confidence": self.confidence}


@dataclass(frozen=True)
class Rejection:
    """A candidate that was not accepted as a laser spot, and why."""

    u: float
    v: float
    color: str
    reason: str

    def to_dict(self) -> dict[str, object]:
        return {"u": self.u, "v": self.v, "color": self.color, "reason": self.reason}


@dataclass(frozen=True)
class SpotResult:
    """Detected spots (brightest first) and rejected candidates."""

    spots: tuple[Spot, ...]
    rejected: tuple[Rejection, ...]
    noise_dn: float

    def of_color(self, color: str) -> tuple[Spot, ...]:
        return tuple(s for s in self.spots if s.color == color)


@dataclass(frozen=True)
class SpotParams:
    """Tuning of the spot detector (defaults suit spots of 1-15 px radius).

    Attributes
    ----------
    threshold_sigma : float
        Detection threshold in noise standard deviations of the 3x3-smoothed colour-excess map.
    min_peak_dn : float
        Minimum peak above background, DN (guards against under-estimated noise).
    max_radius_px : float
        Larger blobs are rejected as blooms or highlights.
    max_elongation : float
        Ratio of the principal axes above which a blob is a streak (reflection, edge glint).
    min_color_ratio : float
        The colour excess must be at least this fraction of the blob's brightness in the
        laser's channel (white glare has none).
    min_snr : float
        Fewest noise standard deviations (at the spot's brightness) of the measured peak.
    window_radius_px : float or None
        Half-size of the centroid window; None adapts it to the spot (3.5 x RMS radius + 2).
    """

    threshold_sigma: float = 6.0
    min_peak_dn: float = 3.0
    max_radius_px: float = 25.0
    max_elongation: float = 3.0
    min_color_ratio: float = 0.25
    min_snr: float = 4.0
    window_radius_px: float | None = None

    def __post_init__(self) -> None:
        if self.threshold_sigma <= 0 or self.max_radius_px <= 0 or self.max_elongation < 1:
            raise InputError("SpotParams: threshold_sigma > 0, max_radius_px > 0, max_elongation >= 1 expected")


def _check_rgb(image: NDArray) -> NDArray:
    img = np.asarray(image)
    if img.ndim != 3 or img.shape[2] != 3:
        raise InputError(f"spot detection needs an RGB image of shape (H, W, 3), got {img.shape}")
    if img.dtype not in (np.uint8, np.uint16, np.float32, np.float64):
        raise InputError(f"spot detection: unsupported image dtype {img.dtype}")
    return img


def colour_excess(image: NDArray, color: str) -> NDArray[np.float32]:
    """``E = C - (other two) / 2`` for the laser colour's channel C, float32 (H, W), signed."""
    if color not in _CH:
        raise InputError(f"unknown laser colour {color!r}; expected one of {COLOURS}")
    img = _check_rgb(image)
    c = _CH[color]
    o = [k for k in range(3) if k != c]
    f = img.astype(np.float32, copy=False)
    return f[:, :, c] - 0.5 * (f[:, :, o[0]] + f[:, :, o[1]])


class _LazyExcess:
    """The colour-excess map computed only where it is sliced (windows around candidates)."""

    def __init__(self, img: NDArray, color: str) -> None:
        self.img = img
        self.c = _CH[color]
        self.o = [k for k in range(3) if k != self.c]
        self.shape = img.shape[:2]

    def __getitem__(self, key: tuple[slice, slice]) -> NDArray[np.float32]:
        f = self.img[key].astype(np.float32)
        return f[:, :, self.c] - 0.5 * (f[:, :, self.o[0]] + f[:, :, self.o[1]])


def _detection_map(channels: list[NDArray], color: str) -> NDArray[np.int16]:
    """Colour excess smoothed by a 3x3 box (a matched filter for spots of 1-2 px radius: about
    1.5x the SNR of single pixels), computed with OpenCV's SIMD kernels (fast on 5 Mpx)."""
    import cv2

    c = _CH[color]
    o = [k for k in range(3) if k != c]
    e16 = cv2.subtract(channels[c], cv2.addWeighted(channels[o[0]], 0.5, channels[o[1]], 0.5, 0.0), dtype=cv2.CV_16S)
    # Unnormalised 3x3 sums (at most 9 * 255 in magnitude) stay in int16: no float pass.
    return cv2.boxFilter(e16, cv2.CV_16S, (3, 3), normalize=False)


def _max_dn(img: NDArray) -> float:
    if img.dtype == np.uint8:
        return 255.0
    if img.dtype == np.uint16:
        return 65535.0
    return float(np.max(img))


def _noise_sigma(excess: NDArray) -> float:
    """Robust noise standard deviation of a (mostly background) map, from a strided subset."""
    H, W = excess.shape[:2]
    step = max(1, int(np.sqrt(H * W / 40_000)))
    sub = np.asarray(excess[0:H:step, 0:W:step], np.float32) if step == 1 else _strided(excess, step)
    # Differences of neighbours remove smooth background; MAD / 0.6745 / sqrt(2).
    d = (sub[:, 1:] - sub[:, :-1]).ravel()
    mad = float(np.median(np.abs(d - np.median(d))))
    return max(mad / 0.6745 / np.sqrt(2.0), 0.3)


def _strided(excess: NDArray | _LazyExcess, step: int) -> NDArray[np.float32]:
    if isinstance(excess, _LazyExcess):
        f = excess.img[::step, ::step].astype(np.float32)
        return f[:, :, excess.c] - 0.5 * (f[:, :, excess.o[0]] + f[:, :, excess.o[1]])
    return np.asarray(excess[::step, ::step], np.float32)


@dataclass(frozen=True)
class _NoiseModel:
    """Noise of a colour-excess map as a function of the local brightness B (mean of the
    channels): ``sigma^2 = a + b B`` (read noise plus photon noise). A single global figure
    fails on high-contrast scenes (a chessboard): dark areas set it and bright areas, with
    several times the photon noise, would then be full of false spots."""

    a: float
    b: float

    def sigma(self, brightness: NDArray | float) -> NDArray | float:
        return np.sqrt(np.maximum(self.a + self.b * np.asarray(brightness, float), 0.09))


def _noise_model(img: NDArray, color: str) -> _NoiseModel:
    """Fit ``sigma^2 = a + b B`` of the colour excess from a strided subsample (neighbour
    differences, robust spread per brightness bin)."""
    H, W = img.shape[:2]
    step = max(1, int(np.sqrt(H * W / 30_000)))
    sub = img[::step, ::step].astype(np.float32)
    c = _CH[color]
    o = [k for k in range(3) if k != c]
    e = sub[:, :, c] - 0.5 * (sub[:, :, o[0]] + sub[:, :, o[1]])
    bright = sub.mean(axis=2)
    d = (e[:, 1:] - e[:, :-1]).ravel() / np.sqrt(2.0)
    bm = 0.5 * (bright[:, 1:] + bright[:, :-1]).ravel()
    # Equal-count brightness bins from one sort; robust spread (MAD) per bin.
    order = np.argsort(bm, kind="stable")
    xs, vs = [], []
    for chunk in np.array_split(order, 12):
        if chunk.size < 50:
            continue
        dd = d[chunk]
        mad = float(np.median(np.abs(dd - np.median(dd))))
        xs.append(float(bm[chunk[chunk.size // 2]]))
        vs.append((mad / 0.6745) ** 2)
    if not xs:
        return _NoiseModel(0.09, 0.0)
    xs_a, vs_a = np.array(xs), np.array(vs)
    # A slope needs a real spread of brightness; over a few DN it is noise on noise.
    if len(xs) >= 3 and np.ptp(xs_a) > 20.0:
        b, a = np.polyfit(xs_a, vs_a, 1)
        b = max(float(b), 0.0)
        a = float(np.median(vs_a - b * xs_a))
    else:
        a, b = float(np.median(vs_a)), 0.0
    return _NoiseModel(max(a, 0.09), b)


def _candidates(dmap: NDArray, thresh: float, pool: int) -> list[tuple[int, int]]:
    """Local maxima of ``dmap`` above ``thresh``, as full-resolution (v, u).

    The threshold mask is any-pooled by ``pool`` (an area resize of the mask, which keeps a
    single hot pixel) so that connected components run on a small image; each component's
    maximum is then found at full resolution.
    """
    import cv2

    H, W = dmap.shape
    # 255, not 1: an area resize rounds the mean of the pooled cell, and one hot pixel in 16
    # must survive (255 / 16 > 0.5).
    mask = (dmap > thresh).astype(np.uint8) * np.uint8(255)
    if pool > 1:
        small = cv2.resize(mask, (W // pool, H // pool), interpolation=cv2.INTER_AREA)
        small = (small > 0).astype(np.uint8)
    else:
        small = mask
    n, labels, stats, _ = cv2.connectedComponentsWithStats(small, connectivity=8)
    out = []
    for k in range(1, n):
        x, y, w, h, _ = stats[k]
        y0, y1 = y * pool, min((y + h) * pool + pool, H)
        x0, x1 = x * pool, min((x + w) * pool + pool, W)
        block = np.where(mask[y0:y1, x0:x1] > 0, dmap[y0:y1, x0:x1], np.iinfo(np.int32).min if
                         np.issubdtype(dmap.dtype, np.integer) else -np.inf)
        j, i = np.unravel_index(int(np.argmax(block)), block.shape)
        out.append((y0 + j, x0 + i))
    return out


def _moments(w: NDArray, uu: NDArray, vv: NDArray) -> tuple[float, float, float, float, float, float]:
    s = float(w.sum())
    cu = float((w * uu).sum() / s)
    cv = float((w * vv).sum() / s)
    duu = float((w * (uu - cu) ** 2).sum() / s)
    dvv = float((w * (vv - cv) ** 2).sum() / s)
    duv = float((w * (uu - cu) * (vv - cv)).sum() / s)
    return s, cu, cv, duu, dvv, duv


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
    H, W = excess.shape
    u, v = float(u0), float(v0)
    # Width from the area above half maximum, in a first window.
    ri = int(np.ceil(window_radius_px)) if window_radius_px else 8
    for _ in range(6):  # grow the window until it holds the spot (blooms reach the 60 px cap)
        a0, a1 = max(int(round(v)) - ri, 0), min(int(round(v)) + ri + 1, H)
        b0, b1 = max(int(round(u)) - ri, 0), min(int(round(u)) + ri + 1, W)
        if a1 - a0 < 5 or b1 - b0 < 5:
            raise EstimationError(f"spot at ({u:.1f}, {v:.1f}) too close to the image border")
        win = np.asarray(excess[a0:a1, b0:b1], np.float64)
        bg = float(np.median(np.concatenate([win[0], win[-1], win[1:-1, 0], win[1:-1, -1]])))
        w = win - bg
        sm = (w[:-2, :-2] + w[:-2, 1:-1] + w[:-2, 2:] + w[1:-1, :-2] + w[1:-1, 1:-1] + w[1:-1, 2:]
              + w[2:, :-2] + w[2:, 1:-1] + w[2:, 2:]) / 9.0
        peak = float(max(sm.max(), w.max() * 0.5))
        if peak <= 0:
            raise EstimationError(f"spot at ({u:.1f}, {v:.1f}) vanished in refinement")
        above = w >= 0.5 * max(float(w.max()), peak)
        half = int(np.count_nonzero(above))
        radius = float(np.sqrt(max(half, 1) / (2 * np.pi * np.log(2.0))))
        radius = max(radius, 0.6)
        need = int(np.ceil(3.0 * radius + 2))
        if window_radius_px or need <= ri:
            break
        ri = min(need, 60)
    sg = max(radius, 0.8)
    vv, uu = np.mgrid[a0:a1, b0:b1].astype(np.float64)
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
    au, av = uu[above], vv[above]
    duu, dvv = float(au.var()) + 1 / 12, float(av.var()) + 1 / 12
    duv = float(((au - au.mean()) * (av - av.mean())).mean())
    tr, det = duu + dvv, duu * dvv - duv * duv
    disc = np.sqrt(max(tr * tr / 4 - det, 0.0))
    elong = float(np.sqrt(max(tr / 2 + disc, 1e-9) / max(tr / 2 - disc, 1e-9)))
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


def _hsv_masks(image: NDArray, colors: tuple[str, ...], s_min: int, v_min: int) -> dict[str, NDArray]:
    import cv2

    img8 = image if image.dtype == np.uint8 else np.clip(image / _max_dn(image) * 255, 0, 255).astype(np.uint8)
    hsv = cv2.cvtColor(img8, cv2.COLOR_RGB2HSV)
    out = {}
    for c in colors:
        if c == "red":  # hue wraps at 0/180 in OpenCV's 8-bit HSV
            m = cv2.inRange(hsv, (0, s_min, v_min), (10, 255, 255)) | cv2.inRange(hsv, (170, s_min, v_min),
                                                                                  (180, 255, 255))
        else:
            m = cv2.inRange(hsv, (45, s_min, v_min), (85, 255, 255))
        out[c] = m
    return out


def _template_peaks(excess: NDArray[np.float32], template: NDArray, min_score: float, noise: float
                    ) -> list[tuple[int, int, float]]:
    import cv2

    t = np.asarray(template, np.float32)
    if t.ndim != 2 or min(t.shape) < 3:
        raise InputError(f"template must be a 2D array of at least 3x3, got shape {t.shape}")
    if float(t.std()) < 1e-6 * max(float(np.abs(t).max()), 1e-12):
        # TM_CCOEFF_NORMED divides by the template's deviation: a flat template scores 1.0
        # everywhere, which would report a spot at every pixel.
        raise InputError("template is flat (zero variance): TM_CCOEFF_NORMED is undefined for it")
    score = cv2.matchTemplate(excess, t, cv2.TM_CCOEFF_NORMED)
    # Flat image windows have an undefined score too (OpenCV returns 1 or large values there):
    # keep only windows whose local deviation is above the noise.
    k = t.shape
    mean = cv2.blur(excess, (k[1], k[0]), borderType=cv2.BORDER_REPLICATE)
    sq = cv2.blur(excess * excess, (k[1], k[0]), borderType=cv2.BORDER_REPLICATE)
    dev = np.sqrt(np.maximum(sq - mean * mean, 0))
    oy, ox = k[0] // 2, k[1] // 2
    dev = dev[oy : oy + score.shape[0], ox : ox + score.shape[1]]
    score = np.where(dev > 2.0 * noise, np.clip(score, -1, 1), 0.0).astype(np.float32)
    dil = cv2.dilate(score, np.ones((k[0], k[1]), np.uint8))
    peaks = np.argwhere((score >= dil) & (score > min_score))
    return [(int(j + oy), int(i + ox), float(score[j, i])) for j, i in peaks]


def detect_spots(
    image: NDArray,
    colors: tuple[str, ...] | list[str] = COLOURS,
    *,
    method: str = "excess",
    centre: str = "centroid",
    params: SpotParams | None = None,
    template: NDArray | None = None,
    template_radius_px: float = 2.0,
    min_score: float = 0.6,
    hsv_min_saturation: int = 80,
    hsv_min_value: int = 80,
    max_spots: int | None = None,
) -> SpotResult:
    """Find laser spots in an RGB image.

    Parameters
    ----------
    image : ndarray, shape (H, W, 3)
        RGB, uint8/uint16/float.
    colors : sequence of {"red", "green"}
        Laser colours to look for.
    method : {"excess", "hsv", "template"}
        Candidate detector (module docstring).
    centre : {"centroid", "gaussian"}
        Subpixel estimator.
    params : SpotParams
        Thresholds and rejection rules.
    template : ndarray, optional
        For ``method="template"``: a spot template (2D, in colour-excess units or any scale);
        synthesised from ``template_radius_px`` when not given.
    min_score : float
        Minimum TM_CCOEFF_NORMED score for ``method="template"``.
    max_spots : int, optional
        Keep at most this many spots per colour (brightest first); the others are reported as
        rejected ("weaker than the N brightest").

    Returns
    -------
    SpotResult
    """
    import cv2

    img = _check_rgb(image)
    p = params or SpotParams()
    colors = tuple(colors)
    for c in colors:
        if c not in _CH:
            raise InputError(f"unknown laser colour {c!r}; expected one of {COLOURS}")
    if method not in ("excess", "hsv", "template"):
        raise InputError(f"unknown spot detection method {method!r} (excess, hsv, template)")
    if centre not in ("centroid", "gaussian"):
        raise InputError(f"unknown centre estimator {centre!r} (centroid, gaussian)")
    maxdn = _max_dn(img)
    fast = img.dtype == np.uint8 and method == "excess"
    excess: dict[str, NDArray | _LazyExcess] = (
        {c: _LazyExcess(img, c) for c in colors} if fast else {c: colour_excess(img, c) for c in colors}
    )
    noise_model = {c: _noise_model(img, c) for c in colors}
    noise = {c: _noise_sigma(excess[c]) for c in colors}
    H, W = img.shape[:2]
    spots: list[Spot] = []
    rejected: list[Rejection] = []
    cands: list[tuple[str, int, int, float | None]] = []
    if method == "excess":
        pool = 4 if H * W > 1_000_000 else 1
        channels = list(cv2.split(img)) if fast else []
        for c in colors:
            if fast:
                dmap = _detection_map(channels, c)
            else:
                dmap = cv2.boxFilter(np.asarray(excess[c], np.float32), cv2.CV_32F, (3, 3), normalize=False)
            # Noise of 3x3 sums of the map: three times the pixel noise (independent pixels);
            # the first cut uses the quietest (darkest) level, then each candidate is held
            # against the noise at its own brightness.
            nm = noise_model[c]
            thr = max(p.threshold_sigma * 3.0 * float(nm.sigma(0.0)), 3.0 * p.min_peak_dn)
            for v, u in _candidates(dmap, thr, pool):
                win = img[max(v - 1, 0):v + 2, max(u - 1, 0):u + 2].astype(np.float32)
                b_loc = float(win.mean())
                if float(dmap[v, u]) > p.threshold_sigma * 3.0 * float(nm.sigma(b_loc)):
                    cands.append((c, v, u, None))
    elif method == "hsv":
        masks = _hsv_masks(img, colors, hsv_min_saturation, hsv_min_value)
        for c in colors:
            n, labels, stats, cent = cv2.connectedComponentsWithStats(masks[c], connectivity=8)
            for k in range(1, n):
                x, y, w, h, _ = stats[k]
                sub = np.where(labels[y : y + h, x : x + w] == k, excess[c][y : y + h, x : x + w], -np.inf)
                j, i = np.unravel_index(int(np.argmax(sub)), sub.shape)
                cands.append((c, y + j, x + i, None))
    else:
        t = template if template is not None else synthesize_template(template_radius_px)
        for c in colors:
            cands += [(c, v, u, sc) for v, u, sc in _template_peaks(excess[c], t, min_score, noise[c])]

    seen: list[tuple[str, float, float]] = []
    for c, v0, u0, score in cands:
        ex = excess[c]
        try:
            r0_, c0_ = max(int(v0) - 3, 0), max(int(u0) - 3, 0)
            local_noise = float(noise_model[c].sigma(float(img[r0_:int(v0) + 4, c0_:int(u0) + 4].mean())))
            u, v, sig, peak, radius, elong = refine_centre(ex, u0, v0, local_noise,
                                                           window_radius_px=p.window_radius_px)
        except EstimationError as exc:
            rejected.append(Rejection(float(u0), float(v0), c, str(exc)))
            continue
        if any(cc == c and (u - uu) ** 2 + (v - vv) ** 2 < max(radius, 1.5) ** 2 for cc, uu, vv in seen):
            continue  # the same spot found twice (template maxima, split components)
        seen.append((c, u, v))
        snr = peak / local_noise
        r0, r1 = max(int(v) - int(3 * radius) - 1, 0), min(int(v) + int(3 * radius) + 2, H)
        c0, c1 = max(int(u) - int(3 * radius) - 1, 0), min(int(u) + int(3 * radius) + 2, W)
        patch = img[r0:r1, c0:c1]
        saturated = bool((patch >= maxdn).any())
        chan = patch[:, :, _CH[c]].astype(np.float64)
        brightness = float(chan.max() - np.median(chan))
        color_ratio = peak / max(brightness, 1e-9)
        # A saturated spot of the other colour can show this colour's excess in its core (its
        # own channel clips while ours keeps rising): the stronger excess names the colour.
        others = [o for o in COLOURS if o != c]
        pf = patch.astype(np.float32)
        own_ex = float((pf[:, :, _CH[c]] - 0.5 * (pf.sum(axis=2) - pf[:, :, _CH[c]])).max())
        other_ex = max(float((pf[:, :, _CH[o]] - 0.5 * (pf.sum(axis=2) - pf[:, :, _CH[o]])).max()) for o in others)
        reason = None
        if peak < p.min_peak_dn:
            reason = f"peak {peak:.1f} DN below {p.min_peak_dn:g} DN"
        elif snr < p.min_snr:
            reason = f"too faint (peak {snr:.1f} noise sigmas < {p.min_snr:g})"
        elif radius > p.max_radius_px:
            reason = f"too large (radius {radius:.1f} px > {p.max_radius_px:g}): bloom or highlight"
        elif elong > p.max_elongation:
            reason = f"elongated (axis ratio {elong:.1f} > {p.max_elongation:g}): streak or reflection"
        elif color_ratio < p.min_color_ratio and not saturated:
            reason = f"not {c} enough (colour excess {color_ratio:.2f} of brightness): white light or glare"
        elif other_ex > own_ex:
            reason = f"part of a {others[0]} spot (its {others[0]} excess is stronger)"
        if reason:
            rejected.append(Rejection(u, v, c, reason))
            continue
        if centre == "gaussian":
            try:
                u, v, sig = _gaussian_fit(ex, u, v, radius)
            except EstimationError as exc:
                rejected.append(Rejection(u, v, c, str(exc)))
                continue
        if score is not None:
            conf = float(np.clip(score, 0.0, 1.0))
        else:
            conf = float(np.clip(1.0 - np.exp(-snr / 10.0), 0, 1) * np.clip(2.0 - elong, 0.0, 1.0) ** 0.5)
        spots.append(Spot(float(u), float(v), c, float(sig), peak, int(np.pi * (2 * radius) ** 2), radius,
                          float(snr), saturated, conf))
    spots.sort(key=lambda s: -s.peak)
    if max_spots is not None:
        kept: list[Spot] = []
        for c in colors:
            of_c = [s for s in spots if s.color == c]
            kept += of_c[:max_spots]
            rejected += [Rejection(s.u, s.v, c, f"weaker than the {max_spots} brightest {c} spots")
                         for s in of_c[max_spots:]]
        spots = sorted(kept, key=lambda s: -s.peak)
    return SpotResult(tuple(spots), tuple(rejected), float(np.mean([noise[c] for c in colors])))
