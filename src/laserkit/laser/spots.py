"""Laser spots in colour images: detection, colour classification, subpixel centres.

Three detectors share one candidate analysis and one subpixel refinement:

``excess`` (default)
    The colour-excess map ``E_red = R - (G + B) / 2`` (``E_green = G - (R + B) / 2``) cancels
    grey and white light exactly (walls, white boards, their glare) while a laser of that colour
    stands out. Candidates are the maxima of the 3x3-smoothed map above a noise threshold,
    one per component of the threshold mask 4x max-pooled; on large frames a 2x-binned copy
    flags where to look and the full-resolution rule decides there only (fast on 5 Mpx
    frames). Centres are measured at full resolution.
``hsv``
    The published colour threshold: hue window, minimum saturation and value in HSV, the
    thresholds adapted to the image (:func:`hsv_thresholds`; fixed ones still accepted).
``template``
    The published template matching with ``cv2.TM_CCOEFF_NORMED`` against a given template or
    a synthesised Gaussian spot (tried at several sizes); the correlation score is the confidence.

``hsv`` and ``template`` (the tracking detectors, robust to lighting, glare and a second laser
colour: see ``laser/dot_search.py``) measure on the colour-contrast map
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

import numpy as np
from numpy.typing import NDArray

from laserkit.errors import EstimationError, InputError
from laserkit.laser.colour import (
    _CH,
    COLOURS,
    HSV_HUES,
    LASER_RGB,
    _check_rgb,
    _LazyContrast,
    _LazyExcess,
    _max_dn,
    colour_contrast,
    colour_excess,
    contrast_weights,
    excess_weights,
)
from laserkit.laser.dot_search import (
    _check_template,
    _hsv_candidates,
    _template_candidates,
    hsv_thresholds,
    synthesize_template,
)
from laserkit.laser.excess_search import _excess_candidates
from laserkit.laser.spot_centre import (
    _censored_fit,
    _centre_sigma,
    _gaussian_fit,
    _recentre_beside_other_colour,
    _spot_features,
    refine_centre,
)
from laserkit.laser.spot_noise import (
    _electrons_per_dn,
    _noise_models,
    _noise_sigma,
    _noise_sigmas,
    _noise_sparse,
    _shot_factor,
)

__all__ = [
    "Spot",
    "Rejection",
    "SpotResult",
    "SpotParams",
    "detect_spots",
    "colour_excess",
    "colour_contrast",
    "contrast_weights",
    "refine_centre",
    "synthesize_template",
    "hsv_thresholds",
    "COLOURS",
    "LASER_RGB",
    "HSV_HUES",
]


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


def _median(x: NDArray[np.float64]) -> float:
    """``np.median`` of a small float64 array without NaNs, from one sort: the same value (the
    two middle values' mean for an even count), at a fifth of np.median's overhead."""
    s = np.sort(x, axis=None)
    k = s.size // 2
    return float(s[k]) if s.size % 2 else float((s[k - 1] + s[k]) / 2.0)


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
    if fast:
        noise = _noise_sigmas(img, colors)
    else:
        noise = {c: _noise_sigma(excess[c]) if method == "excess" else _noise_sparse(excess[c])  # type: ignore[arg-type]
                 for c in colors}
    # The colour excess's noise grows with brightness (photon noise of three channels); the
    # contrast map cancels white light, so one level serves it.
    noise_model = _noise_models(img, colors) if method == "excess" else {}
    H, W = img.shape[:2]
    spots: list[Spot] = []
    rejected: list[Rejection] = []
    cands: list[tuple[str, int, int, float | None, float, float]] = []  # colour, v, u, score, dv, du
    if method == "excess":
        cands += [(c, v, u, None, 0.0, 0.0) for c, v, u in _excess_candidates(img, colors, excess, noise_model, p)]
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
            wts = contrast_weights(c) if method != "excess" else excess_weights(c)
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
        brightness = float(chan.max() - _median(chan))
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
            own_ex = float(colour_excess(patch, c).max())
            for o in others:
                oe = colour_excess(patch, o)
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
