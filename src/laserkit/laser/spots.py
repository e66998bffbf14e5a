"""Laser spots in colour images: detection, colour classification, subpixel centres.

Three detectors share one candidate analysis and one subpixel refinement:

``excess`` (default)
    The colour-excess map ``E_red = R - (G + B) / 2`` (``E_green = G - (R + B) / 2``) cancels
    grey and white light exactly (walls, white boards, their glare) while a laser of that colour
    stands out. Candidates are found on a 4x max-pooled copy (fast on 5 Mpx frames), then
    measured at full resolution.
``hsv``
    The published colour threshold: hue window, minimum saturation and value in HSV, the
    thresholds adapted to the image (:func:`hsv_thresholds`; fixed ones still accepted).
``template``
    The published template matching with ``cv2.TM_CCOEFF_NORMED`` against a given template or
    a synthesised Gaussian spot (tried at several sizes); the correlation score is the confidence.

``hsv`` and ``template`` (the tracking detectors, robust to lighting, glare and a second laser
colour: see the section comment below) measure on the colour-contrast map
(:func:`colour_contrast`), which cancels white light *and* the other laser colour.

Each candidate is kept or rejected by size (saturation blooms, highlights), shape (streaks,
reflections off edges) and colour (white glare), and every rejection says why. Centres are the
background-subtracted intensity centroid of the colour-excess map in a window fitted to the
spot (iterated), or a least-squares 2D Gaussian fit (``centre="gaussian"``); each comes with
its standard deviation predicted from the image noise (with the spot's own photon noise when
``electrons_per_dn`` is given). Saturated spots found by ``hsv`` or ``template`` are measured by
a Gaussian fit to their unclipped pixels (the clipped top biases a centroid by the pixel grid).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cache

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
        Detection threshold of the ``excess`` method, in noise standard deviations (at the
        local brightness) of the 3x3-smoothed colour-excess map.
    search_sigma : float
        Detection threshold of the ``template`` search, in noise standard deviations of the
        matched filter's output on the contrast map (white light cancels there, so one noise
        level holds and a lower threshold is safe).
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
    search_sigma: float = 5.0
    min_peak_dn: float = 3.0
    max_radius_px: float = 25.0
    max_elongation: float = 3.0
    min_color_ratio: float = 0.25
    min_snr: float = 4.0
    window_radius_px: float | None = None

    def __post_init__(self) -> None:
        if min(self.threshold_sigma, self.search_sigma, self.max_radius_px) <= 0 or self.max_elongation < 1:
            raise InputError("SpotParams: threshold_sigma > 0, search_sigma > 0, max_radius_px > 0, "
                             f"max_elongation >= 1 expected, got {self}")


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


def _candidates(dmap: NDArray, thresh: float | NDArray, pool: int) -> list[tuple[int, int]]:
    """Local maxima of ``dmap`` above ``thresh`` (a number, or one per pixel, shaped like
    ``dmap``), as full-resolution (v, u).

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


# ---------------------------------------------------------------------------------- HSV and template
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

#: RGB response to each laser colour, normalised to its main channel: a typical CMOS sensor behind
#: an IR-cut filter (the simulated sensor's model, ``sim.spectrum``); measure them for another camera.
LASER_RGB: dict[str, tuple[float, float, float]] = {"red": (1.0, 0.037, 0.0), "green": (0.154, 1.0, 0.078)}

#: OpenCV 8-bit hue windows (0..180). Green reaches yellow (30): red light on a green dot.
HSV_HUES: dict[str, tuple[tuple[int, int], ...]] = {"green": ((25, 95),), "red": ((0, 12), (165, 180))}

_COARSE_MIN_SIDE = 240  # images at least this large are searched at reduced resolution first
_MAX_CANDIDATES = 16  # per colour, strongest first (a real dot dominates its matched filter)


@cache
def _weights(color: str) -> tuple[float, float, float]:
    other = "green" if color == "red" else "red"
    w = np.cross(np.ones(3), np.asarray(LASER_RGB[other], np.float64))
    w = w / w[_CH[color]]
    return float(w[0]), float(w[1]), float(w[2])


def contrast_weights(color: str) -> NDArray[np.float64]:
    """Channel weights (R, G, B) of the colour-contrast map of a laser colour.

    Orthogonal to white light ``(1, 1, 1)`` and to the other laser colour's response
    (:data:`LASER_RGB`), scaled so that the laser's own channel has weight 1. Green: about
    ``(-0.04, 1, -0.96)``; red: about ``(1, -0.08, -0.92)``.
    """
    if color not in _CH:
        raise InputError(f"unknown laser colour {color!r}; expected one of {COLOURS}")
    return np.array(_weights(color))


def colour_contrast(image: NDArray, color: str) -> NDArray[np.float32]:
    """The colour-contrast map ``image @ contrast_weights(color)``, float32 (H, W), signed, DN."""
    img = _check_rgb(image)
    w = _weights(color) if color in _CH else contrast_weights(color)
    if img.dtype == np.uint8:
        import cv2

        # Two OpenCV passes instead of a float copy of the image and a matrix product (2x faster).
        ch = cv2.split(img)
        main = _CH[color]
        big = 2 if main != 2 and abs(w[2]) >= abs(w[0 if main == 1 else 1]) else (1 if main == 0 else 0)
        small = 3 - main - big
        out = cv2.addWeighted(ch[main], 1.0, ch[big], float(w[big]), 0.0, dtype=cv2.CV_32F)
        return cv2.scaleAdd(ch[small].astype(np.float32), float(w[small]), out)
    return img.astype(np.float32, copy=False) @ np.asarray(w, np.float32)


class _LazyContrast:
    """The colour-contrast map computed only where it is sliced (windows around candidates)."""

    def __init__(self, img: NDArray, color: str) -> None:
        self.img = img
        self.w = contrast_weights(color).astype(np.float32)
        self.shape = img.shape[:2]

    def __getitem__(self, key: tuple[slice, slice]) -> NDArray[np.float32]:
        return self.img[key].astype(np.float32) @ self.w


def _noise_sparse(cmap: NDArray | _LazyContrast, samples: int = 6_000, floor: float = 0.3) -> float:
    """Robust noise standard deviation of a (mostly background) map from differences of pixels
    a few px apart: like :func:`_noise_sigma` but on ~6 000 samples instead of ~40 000 and with
    the differences' median taken as 0 (they are symmetric on a smooth background), one
    partition instead of two; the MAD of 6 000 differences is still good to about 2 %."""
    H, W = cmap.shape[:2]
    step = max(2, int(np.sqrt(H * W / samples)))
    sub = np.asarray(cmap[0:H:step, 0:W:step], np.float32)
    d = np.abs(sub[:, 1:] - sub[:, :-1]).ravel()
    k = d.size // 2
    mad = float(np.partition(d, k)[k]) if d.size else 0.0
    return max(1.4826 * mad / np.sqrt(2.0), floor)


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
    win = img[a0:a1, b0:b1].astype(np.float32)
    tot = win.sum(axis=2)
    near = False
    for o in COLOURS:
        if o == color:
            continue
        oe = win[:, :, _CH[o]] - 0.5 * (tot - win[:, :, _CH[o]])
        near = near or float(oe.max() - np.median(oe)) > 8.0 * noise_excess
    if not near:
        return u, v, sig
    e_w = np.where(np.arange(3) == _CH[color], 1.0, -0.5)
    scale = float(np.linalg.norm(contrast_weights(color)) / np.linalg.norm(e_w))
    try:
        uc, vc, sc, *_ = refine_centre(_LazyContrast(img, color), u, v, noise_excess * scale,
                                       window_radius_px=window_radius_px)
    except EstimationError:
        return u, v, sig
    if (uc - u) ** 2 + (vc - v) ** 2 > max(radius, 1.5) ** 2:  # not the same spot: keep the first
        return u, v, sig
    return uc, vc, sc


def _shot_factor(weights: NDArray, color: str) -> float:
    """Photon-noise variance of a map ``weights . RGB`` per DN of laser signal in the map, times
    the electrons per DN: ``sum_k w_k^2 d_k / (w . d)`` for the laser's response ``d``."""
    d = np.asarray(LASER_RGB[color], np.float64)
    return float(np.sum(weights**2 * d) / max(float(weights @ d), 1e-9))


def _electrons_per_dn(img: NDArray, color: str, weights: NDArray, noise_dn: float) -> float:
    """Gain estimated from the background, assuming a linear, shot-noise limited sensor with no
    black level: ``level / variance`` of the laser's channel (conservative where read noise
    dominates: the gain comes out low and the spot noise high)."""
    H, W = img.shape[:2]
    step = max(1, int(np.sqrt(H * W / 20_000)))
    level = float(np.median(img[::step, ::step, _CH[color]]))
    var_channel = noise_dn**2 / float(np.sum(weights**2))
    return max(level, 1.0) / max(var_channel, 1e-6)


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
    H, W = cmap.shape
    ri = 8
    for _ in range(2):
        a0, a1 = max(v0 - ri, 0), min(v0 + ri + 1, H)
        b0, b1 = max(u0 - ri, 0), min(u0 + ri + 1, W)
        if a1 - a0 < 5 or b1 - b0 < 5:
            raise EstimationError(f"spot at ({u0:.1f}, {v0:.1f}) too close to the image border")
        win = np.asarray(cmap[a0:a1, b0:b1], np.float64)
        ring = np.concatenate([win[0], win[-1], win[1:-1, 0], win[1:-1, -1]])
        w = win - float(np.partition(ring, ring.size // 2)[ring.size // 2])
        sm = (w[:-2, :-2] + w[:-2, 1:-1] + w[:-2, 2:] + w[1:-1, :-2] + w[1:-1, 1:-1] + w[1:-1, 2:]
              + w[2:, :-2] + w[2:, 1:-1] + w[2:, 2:]) / 9.0
        peak = float(max(sm.max(), w.max() * 0.5))
        if peak <= 0:
            raise EstimationError(f"spot at ({u0:.1f}, {v0:.1f}) vanished in refinement")
        above = w >= 0.5 * max(float(w.max()), peak)
        radius = max(float(np.sqrt(max(int(np.count_nonzero(above)), 1) / (2 * np.pi * np.log(2.0)))), 0.6)
        need = int(np.ceil(3.0 * radius + 2))
        if need <= ri:
            break
        ri = min(need, 30)
    jj, ii = np.nonzero(above)
    wa = w[jj, ii]
    au, av = ii + float(b0), jj + float(a0)
    u, v = float(wa @ au / wa.sum()), float(wa @ av / wa.sum())
    duu, dvv = float(au.var()) + 1 / 12, float(av.var()) + 1 / 12
    duv = float(((au - au.mean()) * (av - av.mean())).mean())
    tr, det = duu + dvv, duu * dvv - duv * duv
    disc = np.sqrt(max(tr * tr / 4 - det, 0.0))
    elong = float(np.sqrt(max(tr / 2 + disc, 1e-9) / max(tr / 2 - disc, 1e-9)))
    return u, v, 0.0, peak, radius, elong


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
    hsv_min_saturation: int | None = None,
    hsv_min_value: int | None = None,
    max_spots: int | None = None,
    electrons_per_dn: float | str | None = None,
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
        For ``method="template"``: a spot template (2D, at least 3x3, not flat; any scale: the
        score is normalised), matched against the colour-contrast map; synthesised as a Gaussian
        of ``template_radius_px`` when not given.
    template_radius_px : float
        Gaussian sigma of the synthesised template, px (about the spot's own).
    min_score : float
        Minimum TM_CCOEFF_NORMED score for ``method="template"`` (the score is the confidence).
    hsv_min_saturation, hsv_min_value : int, optional
        For ``method="hsv"``: thresholds in 8-bit HSV units; None adapts them to the image
        (:func:`hsv_thresholds`).
    max_spots : int, optional
        Keep at most this many spots per colour (brightest first); the others are reported as
        rejected ("weaker than the N brightest").
    electrons_per_dn : float, "auto" or None
        Sensor gain. When given, ``sigma_px`` of centroid centres includes the spot's own photon
        noise (bright spots are noisier than the background the noise is measured on); "auto"
        estimates it from the background level and noise (a linear sensor without black level
        is assumed). None: background noise only (:func:`refine_centre`'s prediction).

    Notes
    -----
    ``hsv`` and ``template`` measure on the colour-contrast map (:func:`colour_contrast`, white
    light and the other laser colour cancel), ``excess`` on the colour excess.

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
    if isinstance(electrons_per_dn, str) and electrons_per_dn != "auto":
        raise InputError(f"electrons_per_dn: expected a number > 0, 'auto' or None, got {electrons_per_dn!r}")
    if isinstance(electrons_per_dn, (int, float)) and not (np.isfinite(electrons_per_dn) and electrons_per_dn > 0):
        raise InputError(f"electrons_per_dn must be > 0, got {electrons_per_dn}")
    maxdn = _max_dn(img)
    fast = img.dtype == np.uint8 and method == "excess"
    excess: dict[str, NDArray | _LazyExcess | _LazyContrast]
    if method == "excess":
        excess = {c: _LazyExcess(img, c) for c in colors} if fast else {c: colour_excess(img, c) for c in colors}
    else:  # the contrast map, computed only around candidates (template: found on a reduced copy)
        excess = {c: _LazyContrast(img, c) for c in colors}
    noise = {c: _noise_sigma(excess[c]) if method == "excess" else _noise_sparse(excess[c])  # type: ignore[arg-type]
             for c in colors}
    # The colour excess's noise grows with brightness (photon noise of three channels); the
    # contrast map cancels white light, so one level serves it.
    noise_model = {c: _noise_model(img, c) for c in colors} if method == "excess" else {}
    H, W = img.shape[:2]
    spots: list[Spot] = []
    rejected: list[Rejection] = []
    cands: list[tuple[str, int, int, float | None, float, float]] = []  # colour, v, u, score, dv, du
    if method == "excess":
        pool = 4 if H * W > 1_000_000 else 1
        channels = list(cv2.split(img)) if fast else []
        for c in colors:
            if fast:
                dmap = _detection_map(channels, c)
            else:
                dmap = cv2.boxFilter(np.asarray(excess[c], np.float32), cv2.CV_32F, (3, 3), normalize=False)
            # Noise of 3x3 sums of the map: three times the pixel noise (independent pixels).
            # The first cut uses the quietest (darkest) level; where that lets through many
            # pixels (a bright scene, whose photon noise is several times the dark level's),
            # every pixel is held against the noise at its own brightness before labelling;
            # each candidate is then checked at its own brightness.
            nm = noise_model[c]
            k3 = p.threshold_sigma * 3.0
            thr: float | NDArray = max(k3 * float(nm.sigma(0.0)), 3.0 * p.min_peak_dn)
            if nm.b > 0 and np.count_nonzero(dmap > thr) > 1e-3 * H * W:
                grey = cv2.transform(img, np.full((1, 3), 1.0 / 3.0)).astype(np.float32)
                bright = cv2.blur(grey, (3, 3))
                thr = np.maximum(k3 * np.sqrt(np.maximum(nm.a + nm.b * bright, 0.09)), 3.0 * p.min_peak_dn)
            for v, u in _candidates(dmap, thr, pool):
                win = img[max(v - 1, 0):v + 2, max(u - 1, 0):u + 2].astype(np.float32)
                b_loc = float(win.mean())
                if float(dmap[v, u]) > k3 * float(nm.sigma(b_loc)):
                    cands.append((c, v, u, None, 0.0, 0.0))
    elif method == "hsv":
        if hsv_min_saturation is None or hsv_min_value is None:
            s_auto, v_auto = hsv_thresholds(img)
        s_min = s_auto if hsv_min_saturation is None else int(hsv_min_saturation)
        v_min = v_auto if hsv_min_value is None else int(hsv_min_value)
        for c in colors:
            cands += [(c, v, u, None, 0.0, 0.0) for v, u in _hsv_candidates(img, c, excess[c], s_min, v_min)]  # type: ignore[arg-type]
    else:
        if template is not None:
            _check_template(template)
        for c in colors:
            cands += [(c, *m) for m in _template_candidates(
                img, c, excess[c], noise[c], template, template_radius_px, min_score, p.search_sigma)]  # type: ignore[arg-type]
    shot: dict[str, float] = {}
    if electrons_per_dn is not None:
        for c in colors:
            wts = contrast_weights(c) if method != "excess" else np.where(np.arange(3) == _CH[c], 1.0, -0.5)
            gain = (_electrons_per_dn(img, c, wts, noise[c]) if electrons_per_dn == "auto"
                    else float(electrons_per_dn))
            shot[c] = _shot_factor(wts, c) / gain

    seen: list[tuple[str, float, float]] = []
    for c, v0, u0, score, dv, du in cands:
        ex = excess[c]
        # Saturated spots (HSV, template) are measured by the censored fit; for them only the
        # features the rejection rules need are taken here, without refine_centre's iterations.
        fit_saturated = (method != "excess" and centre == "centroid"
                         and bool((img[max(v0 - 3, 0):v0 + 4, max(u0 - 3, 0):u0 + 4] >= maxdn).any()))
        try:
            if method == "excess":
                r0_, c0_ = max(int(v0) - 3, 0), max(int(u0) - 3, 0)
                local_noise = float(noise_model[c].sigma(float(img[r0_:int(v0) + 4, c0_:int(u0) + 4].mean())))
            else:
                local_noise = noise[c]
            if fit_saturated:
                u, v, sig, peak, radius, elong = _spot_features(ex, u0, v0, local_noise)
            else:
                u, v, sig, peak, radius, elong = refine_centre(ex, u0 + du, v0 + dv, local_noise,
                                                               window_radius_px=p.window_radius_px)
        except EstimationError as exc:
            rejected.append(Rejection(float(u0), float(v0), c, str(exc)))
            continue
        if method == "excess":
            u, v, sig = _recentre_beside_other_colour(img, c, u, v, sig, radius, local_noise, p.window_radius_px)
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
        # own channel clips while ours keeps rising). Where the other colour's channel clips at
        # the centre and a stronger excess of that colour is centred on this spot (its
        # top-half centroid: a clipped spot's excess is a ring), the spot is part of it. A dot
        # beside a brighter dot of the other colour, even overlapping it, is left alone.
        others = [o for o in COLOURS if o != c]
        part_of = False
        ci, cj = min(max(int(round(v)), 0), H - 1), min(max(int(round(u)), 0), W - 1)
        core = img[max(ci - 1, 0):ci + 2, max(cj - 1, 0):cj + 2]
        if method == "excess" and any(bool((core[:, :, _CH[o]] >= maxdn).any()) for o in others):
            pf = patch.astype(np.float32)
            tot = pf.sum(axis=2)
            own_ex = float((pf[:, :, _CH[c]] - 0.5 * (tot - pf[:, :, _CH[c]])).max())
            for o in others:
                oe = pf[:, :, _CH[o]] - 0.5 * (tot - pf[:, :, _CH[o]])
                if float(oe.max()) <= own_ex:
                    continue
                w = np.clip(oe - 0.5 * float(oe.max()), 0.0, None)
                rr, cc_ = np.mgrid[r0:r1, c0:c1]
                cu, cv = float((w * cc_).sum() / w.sum()), float((w * rr).sum() / w.sum())
                part_of = part_of or (cu - u) ** 2 + (cv - v) ** 2 < max(radius, 1.5) ** 2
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
        elif part_of:
            reason = f"part of a {others[0]} spot (its {others[0]} excess is stronger)"
        if reason:
            rejected.append(Rejection(u, v, c, reason))
            continue
        if centre == "gaussian":
            try:
                u, v, sig = _gaussian_fit(ex, u, v, radius)  # type: ignore[arg-type]
            except EstimationError as exc:
                rejected.append(Rejection(u, v, c, str(exc)))
                continue
        elif fit_saturated:
            try:
                u, v, sig = _censored_fit(ex, img, u, v, radius, noise[c], shot.get(c, 0.0), maxdn)
            except EstimationError:
                try:  # fall back to the weighted centroid rather than lose the spot
                    u, v, sig, *_ = refine_centre(ex, u0, v0, noise[c], window_radius_px=p.window_radius_px)
                except EstimationError as exc:
                    rejected.append(Rejection(u, v, c, str(exc)))
                    continue
        elif c in shot:
            sig = _centre_sigma(ex, img, c, u, v, radius, noise[c], shot[c], maxdn)
        if score is not None:
            conf = float(np.clip(score, 0.0, 1.0))
        elif method == "hsv":
            # Small spots have few pixels above half maximum, so their measured elongation is
            # coarse (two pixels side by side read 2.0): only the approach to the streak limit
            # lowers the confidence.
            shape = np.clip((p.max_elongation - elong) / max(p.max_elongation - 1.0, 1e-9) * 2.0, 0.0, 1.0)
            conf = float(np.clip(1.0 - np.exp(-snr / 10.0), 0, 1) * shape)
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
