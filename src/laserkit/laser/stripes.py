"""Subpixel centre of a laser stripe in every image column (or row).

A laser sheet draws a line across the image; along each *profile* (an image column when the
line runs left to right, ``axis=0``; an image row when it runs top to bottom, ``axis=1``) the
line is a narrow peak whose subpixel centre is what triangulation needs.

Pixel convention (DESIGN.md): ``(u, v)`` = (column, row), the centre of the top-left pixel is
(0, 0), so a position along a profile is the row (or column) coordinate of pixel centres.

Pipeline (all steps vectorised over profiles and frames; no Python loop over columns):

1. **Layout**: the image (or a stack of frames) becomes a float32 array whose columns are the
   profiles, minus the laser-off background frame when one is given.
2. **Noise**: the pixel noise sigma is estimated robustly from first differences along the
   profiles (:func:`estimate_noise`), unless given.
3. **Detection**: the profiles are smoothed by a small Gaussian (``detect_sigma_px``); every
   local maximum that is the largest within ``+-nms_radius_px`` and stands above the lower of its
   two flanks by ``min_snr`` times the noise of that difference (and by ``min_contrast``) is a
   candidate. Several candidates per profile are normal (reflections, a second surface).
4. **Measurement** on a window of the raw profile around each candidate: local background
   (flanks just outside the stripe), peak height, full width at half maximum, saturated plateau.
5. **Subpixel centre** by the chosen method (:data:`METHODS`).
6. **Selection**: one candidate per profile, by continuity with the neighbouring profiles and by
   intensity; the others are kept as rejected candidates with a reason. Runs of accepted
   profiles shorter than ``min_run`` are rejected too (isolated glints).

Methods (``method=``):

``argmax``
    The brightest raw sample (integer position; the plateau centre when saturated).
``parabola``
    Vertex of the parabola through the brightest raw sample and its two neighbours.
``gaussian``
    The same on the logarithm of the background-subtracted samples (exact for Gaussian
    stripes, the profile of a laser sheet); a neighbour below the noise level (the far side of a
    one-pixel stripe) is raised to it.
``cog``
    Centre of gravity of the background-subtracted profile in a window of half-width
    ``cog_window`` times the measured FWHM, re-centred on its own estimate until it stops moving
    (with fractional weights at the window's edges). A symmetric window around the estimate
    makes the fixed point unbiased for any symmetric stripe, whatever the residual background.
``steger``
    Steger's ridge detector along the profile: the profile convolved with the first and second
    derivatives of a Gaussian (sigma adapted to each stripe's width, ``steger_sigma``), ridge
    where the second derivative is negative, subpixel offset ``-r'/r''``. The derivatives are
    evaluated with the continuous Gaussian kernels at the current subpixel estimate and the step
    is iterated (``steger_iterations``): Steger's single step from the pixel centre leaves a
    peak-locking bias of about ``x**3 / s**2`` (x the offset from the pixel centre, s the smoothed
    stripe's sigma; up to 0.07 px for typical stripes), which Newton's iteration removes.
    On stripes of about one pixel (FWHM < 1.8 px) the samples alias and ``gaussian`` is better.
``auto`` (the default)
    Per stripe: ``gaussian`` below ``auto_fwhm_px`` of measured width, ``steger`` above (the
    crossover of their errors under noise); the best of both at every width.

Saturated stripes (a plateau at the sensor's full scale): every method but ``argmax`` starts at
the plateau's centre and refines it on the unsaturated edges: a Gaussian (a parabola in the
logarithm) fitted to the samples on both flanks of the plateau; with too few usable flank
samples the plateau centre stays.

Invalid profiles (no stripe, or the stripe was rejected) have ``valid`` False and NaN in every
float field: a value is never made up.
"""

from __future__ import annotations

from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import ArrayLike, NDArray

from laserkit.errors import InputError
from laserkit.laser.stripe_peaks import Peaks, fast_clip, measure_peaks, subpixel_centres

__all__ = [
    "METHODS",
    "REASONS",
    "StripeParams",
    "StripeCandidates",
    "StripeResult",
    "estimate_noise",
    "extract_stripe",
    "extract_stripe_batch",
]

METHODS = ("argmax", "parabola", "gaussian", "cog", "steger", "auto")
"""Subpixel methods, from the crudest to the most accurate (see the module docstring)."""

REASONS = ("weaker", "off_track", "short_run", "too_wide")
"""Why a candidate was rejected:

``weaker``: another, brighter candidate of the same profile was kept; ``off_track``: it was
brighter than the kept one but away from the line through the neighbouring profiles;
``short_run``: it was kept but belongs to a run of fewer than ``min_run`` consecutive profiles;
``too_wide``: its width at half maximum exceeds ``max_width_px`` (or it has no half-maximum
crossing inside the search window), e.g. glare or a lit surface rather than a stripe.
"""

_BATCH_PIXELS = 1 << 20
_CHANNELS = {"r": 0, "g": 1, "b": 2, "red": 0, "green": 1, "blue": 2}


# ---------------------------------------------------------------------------------- value objects
@dataclass(frozen=True)
class StripeParams:
    """Tuning of :func:`extract_stripe` (the defaults suit 8-bit 640x480 profiler frames).

    Parameters
    ----------
    min_snr : float
        Detection threshold: a candidate's contrast over its lower flank (on the smoothed
        profile) must exceed ``min_snr`` times the noise standard deviation of that contrast.
    min_contrast : float
        Absolute contrast threshold, input units (DN for integer images), in addition.
    noise : float or None
        Pixel noise standard deviation (input units); None estimates it per frame
        (:func:`estimate_noise`).
    saturation : float or None
        Raw value at and above which a pixel is saturated; None means the dtype's maximum for
        integer images (255, 65535) and no saturation for float images. Set it for 10- or
        12-bit data stored in uint16.
    max_width_px : float
        Widest stripe accepted (full width at half maximum), px; also sets the search window.
    detect_sigma_px : float
        Gaussian smoothing of the profiles for detection only, px.
    nms_radius_px : int or None
        Two candidates of a profile closer than this are one (the brighter); None: half of
        ``max_width_px``, at least 2.
    max_jump_px : float
        Continuity tolerance: largest change of position between neighbouring profiles that is
        still the same line, px.
    track_window : int
        Half-width (in profiles) of the running median that gives the line's expected position.
    min_run : int
        Fewest consecutive accepted profiles of a line segment (1 keeps isolated detections).
    cog_window : float
        Half-width of the ``cog`` window in units of the measured FWHM (at least 1.5 px).
    cog_iterations : int
        Re-centring iterations of ``cog``.
    steger_sigma : float
        Gaussian sigma of ``steger`` as a fraction of each stripe's own sigma (FWHM / 2.355),
        clipped to ``[steger_min_sigma_px, max_width_px / 2]``.
    steger_min_sigma_px : float
        Smallest Gaussian sigma of ``steger``, px.
    steger_iterations : int
        Newton iterations of ``steger`` from the pixel centre (1 is Steger's single step).
    auto_fwhm_px : float
        ``auto`` uses ``gaussian`` for stripes narrower than this (FWHM, px), else ``steger``.
    """

    min_snr: float = 6.0
    min_contrast: float = 0.0
    noise: float | None = None
    saturation: float | None = None
    max_width_px: float = 10.0
    detect_sigma_px: float = 1.0
    nms_radius_px: int | None = None
    max_jump_px: float = 3.0
    track_window: int = 4
    min_run: int = 3
    cog_window: float = 1.0
    cog_iterations: int = 5
    steger_sigma: float = 1.2
    steger_min_sigma_px: float = 1.2
    steger_iterations: int = 2
    auto_fwhm_px: float = 1.8

    def __post_init__(self) -> None:
        def num(key: str, lo: float, lo_open: bool = False, allow_none: bool = False) -> None:
            v = getattr(self, key)
            if v is None and allow_none:
                return
            if isinstance(v, bool) or not isinstance(v, (int, float, np.integer, np.floating)):
                raise InputError(f"StripeParams.{key}: expected a number, got {v!r}")
            fv = float(v)
            if not np.isfinite(fv) or fv < lo or (lo_open and fv == lo):
                raise InputError(f"StripeParams.{key}: expected a finite number {'>' if lo_open else '>='} {lo}, "
                                 f"got {v!r}")
            object.__setattr__(self, key, fv)

        def integer(key: str, lo: int, allow_none: bool = False) -> None:
            v = getattr(self, key)
            if v is None and allow_none:
                return
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
                raise InputError(f"StripeParams.{key}: expected an integer >= {lo}, got {v!r}")
            object.__setattr__(self, key, int(v))

        num("min_snr", 0.0)
        num("min_contrast", 0.0)
        num("noise", 0.0, lo_open=True, allow_none=True)
        num("saturation", 0.0, lo_open=True, allow_none=True)
        num("max_width_px", 1.0)
        num("detect_sigma_px", 0.0)
        integer("nms_radius_px", 1, allow_none=True)
        num("max_jump_px", 0.0, lo_open=True)
        integer("track_window", 1)
        integer("min_run", 1)
        num("cog_window", 0.25)
        integer("cog_iterations", 1)
        num("steger_sigma", 0.0, lo_open=True)
        num("steger_min_sigma_px", 0.3)
        integer("steger_iterations", 1)
        num("auto_fwhm_px", 0.0)

    @property
    def nms_radius(self) -> int:
        """Non-maximum suppression radius, px."""
        if self.nms_radius_px is not None:
            return int(self.nms_radius_px)
        return max(2, int(round(self.max_width_px / 2)))

    @property
    def half_window(self) -> int:
        """Half-size of the raw window measured around each candidate, px."""
        return int(np.ceil(1.5 * self.max_width_px)) + 3


@dataclass(frozen=True, eq=False)  # holds arrays: identity equality
class StripeCandidates:
    """Peaks that were found but not used, one entry per peak.

    Attributes
    ----------
    frame : ndarray of int64, shape (K,)
        Frame index in the batch (0 for a single image).
    profile : ndarray of int64, shape (K,)
        Profile index: the image column u (``axis=0``) or row v (``axis=1``).
    position_px : ndarray, shape (K,)
        Subpixel position along the profile (row v for ``axis=0``, column u for ``axis=1``), px.
    peak : ndarray, shape (K,)
        Peak height above the local background, input units.
    reason : ndarray of str, shape (K,)
        One of :data:`REASONS`.
    """

    frame: NDArray[np.int64]
    profile: NDArray[np.int64]
    position_px: NDArray[np.float64]
    peak: NDArray[np.float64]
    reason: NDArray[np.str_]

    def __post_init__(self) -> None:
        n = np.shape(self.profile)
        for key in ("frame", "profile", "position_px", "peak", "reason"):
            a = np.asarray(getattr(self, key))
            if a.shape != n or a.ndim != 1:
                raise InputError(f"StripeCandidates.{key}: expected shape {(len(self.profile),)}, got {a.shape}")
            object.__setattr__(self, key, a)
        bad = sorted(set(self.reason.tolist()) - set(REASONS))
        if bad:
            raise InputError(f"StripeCandidates.reason: unknown reason(s) {bad}; known: {list(REASONS)}")

    def __len__(self) -> int:
        return int(self.profile.shape[0])


@dataclass(frozen=True, eq=False)  # holds arrays: identity equality
class StripeResult:
    """Stripe centre of every profile of an image (shape (N,)) or a stack of frames (shape (F, N)).

    ``N`` is the image width W for ``axis=0`` (one row per column) and the height H for
    ``axis=1`` (one column per row).

    Attributes
    ----------
    position_px : ndarray, shape (N,) or (F, N)
        Subpixel stripe centre along each profile, px: the row v (``axis=0``) or the column u
        (``axis=1``); NaN where not ``valid``. See :attr:`u_px` and :attr:`v_px`.
    valid : ndarray of bool, shape (N,) or (F, N)
        A stripe was found and kept.
    peak : ndarray, shape (N,) or (F, N)
        Peak height above the local background, input units (DN for integer images); NaN where
        not valid. Saturated stripes report the clipped height.
    width_px : ndarray, shape (N,) or (F, N)
        Full width at half maximum along the profile, px; NaN where not valid.
    saturated : ndarray of bool, shape (N,) or (F, N)
        The stripe's peak reached ``saturation`` (a plateau; False where not valid).
    background : ndarray, shape (N,) or (F, N)
        Local background level beside the stripe, input units (after subtracting a background
        frame, if one was given); NaN where not valid.
    candidates : StripeCandidates
        Rejected peaks (reflections, secondary surfaces, glints), with the reason.
    noise : ndarray, shape () or (F,)
        Pixel noise standard deviation used for the threshold, input units.
    threshold : ndarray, shape () or (F,)
        Smallest contrast (on the smoothed profile) that was accepted, input units.
    method : str
    axis : int
        0: profiles are columns; 1: profiles are rows.
    """

    position_px: NDArray[np.float64]
    valid: NDArray[np.bool_]
    peak: NDArray[np.float64]
    width_px: NDArray[np.float64]
    saturated: NDArray[np.bool_]
    background: NDArray[np.float64]
    candidates: StripeCandidates
    noise: NDArray[np.float64]
    threshold: NDArray[np.float64]
    method: str
    axis: int

    def __post_init__(self) -> None:
        if self.method not in METHODS:
            raise InputError(f"StripeResult.method: expected one of {list(METHODS)}, got {self.method!r}")
        if self.axis not in (0, 1):
            raise InputError(f"StripeResult.axis: expected 0 or 1, got {self.axis!r}")
        shape = np.shape(self.position_px)
        if len(shape) not in (1, 2):
            raise InputError(f"StripeResult.position_px: expected shape (N,) or (F, N), got {shape}")
        for key in ("valid", "peak", "width_px", "saturated", "background"):
            if np.shape(getattr(self, key)) != shape:
                raise InputError(f"StripeResult.{key}: expected shape {shape}, got {np.shape(getattr(self, key))}")
        bad = self.valid & ~np.isfinite(self.position_px)
        if np.any(bad):
            raise InputError(f"StripeResult: {int(np.count_nonzero(bad))} valid profile(s) without a finite position")

    @property
    def n_profiles(self) -> int:
        """Profiles per frame, N."""
        return int(self.position_px.shape[-1])

    @property
    def u_px(self) -> NDArray[np.float64]:
        """Column u of the stripe point of each profile, px, shape like ``position_px``."""
        if self.axis == 1:
            return self.position_px
        return np.broadcast_to(np.arange(self.n_profiles, dtype=np.float64), self.position_px.shape)

    @property
    def v_px(self) -> NDArray[np.float64]:
        """Row v of the stripe point of each profile, px, shape like ``position_px``."""
        if self.axis == 0:
            return self.position_px
        return np.broadcast_to(np.arange(self.n_profiles, dtype=np.float64), self.position_px.shape)

    def points_px(self) -> NDArray[np.float64]:
        """Pixels ``(u, v)`` of the valid stripe points, shape (M, 2), px; for a batch, in frame
        order (use ``np.nonzero(valid)[0]`` for each point's frame)."""
        return np.column_stack([self.u_px[self.valid], self.v_px[self.valid]])


# ---------------------------------------------------------------------------------- input layout
def _channel_index(channel: int | str | None, shape: tuple[int, ...], name: str) -> int | None:
    if channel is None:
        return None
    if isinstance(channel, str):
        key = channel.lower()
        if key not in _CHANNELS:
            raise InputError(f"{name}: channel {channel!r} unknown; use 0, 1, 2 or one of {sorted(_CHANNELS)}")
        return _CHANNELS[key]
    if isinstance(channel, (int, np.integer)) and not isinstance(channel, bool) and 0 <= channel < shape[-1]:
        return int(channel)
    raise InputError(f"{name}: channel must be 0..{shape[-1] - 1} or 'r'/'g'/'b', got {channel!r}")


def _mono(img: ArrayLike, name: str, channel: int | str | None, ndim: int) -> NDArray:
    """The single-channel view of an image (ndim 2) or a stack (ndim 3), checked."""
    a = np.asarray(img)
    expected = "(H, W)" if ndim == 2 else "(F, H, W)"
    if a.dtype.kind not in "uif" or a.dtype.itemsize > 8:
        raise InputError(f"{name}: expected a numeric (uint8, uint16 or float) image, got dtype {a.dtype}")
    if a.ndim == ndim + 1 and a.shape[-1] in (3, 4):
        idx = _channel_index(channel, a.shape, name)
        if idx is None:
            raise InputError(f"{name}: colour image of shape {a.shape}: choose channel=0, 1, 2 or 'r', 'g', 'b'")
        a = a[..., idx]
    elif a.ndim == ndim + 1 and a.shape[-1] == 1:
        a = a[..., 0]
    elif a.ndim == ndim and channel is not None:
        raise InputError(f"{name}: channel={channel!r} given for a single-channel image of shape {a.shape}")
    if a.ndim != ndim:
        raise InputError(f"{name}: expected shape {expected} or {expected[:-1]}, 3), got {a.shape}")
    if min(a.shape[-2:]) < 3:
        raise InputError(f"{name}: image too small: shape {a.shape}, need at least 3 x 3")
    if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
        raise InputError(f"{name}: {int(np.count_nonzero(~np.isfinite(a)))} value(s) are NaN or infinite")
    return a


def _profiles(frames: NDArray, axis: int, background: NDArray | None) -> NDArray[np.float32]:
    """(F, H, W) frames as a float32 array (L, F * N) whose columns are the profiles."""
    F, H, W = frames.shape
    if axis == 0:
        out = np.empty((H, F, W), np.float32)
        np.copyto(out, frames.transpose(1, 0, 2), casting="unsafe")
        if background is not None:
            out -= background.transpose(1, 0, 2).astype(np.float32, copy=False)
        return out.reshape(H, F * W)
    out = np.empty((W, F, H), np.float32)
    np.copyto(out, frames.transpose(2, 0, 1), casting="unsafe")
    if background is not None:
        out -= background.transpose(2, 0, 1).astype(np.float32, copy=False)
    return out.reshape(W, F * H)


# ---------------------------------------------------------------------------------- noise
def _grouped_median(d: NDArray[np.int64]) -> float:
    """Median of non-negative integers ``|I[k+1] - I[k]|``, interpolated inside its histogram bin
    (bin k covers [k - 1/2, k + 1/2), bin 0 covers [0, 1/2)): the plain median of integer data
    moves in steps of one count, a factor of 2 for noise around 1 DN."""
    hist = np.bincount(d)
    cum = np.cumsum(hist)
    half = d.size / 2.0
    k = int(np.searchsorted(cum, half))
    below = float(cum[k - 1]) if k > 0 else 0.0
    lo, width = (0.0, 0.5) if k == 0 else (k - 0.5, 1.0)
    return lo + width * (half - below) / float(hist[k])


def _noise_of_profiles(X: NDArray[np.float32], F: int, integer: bool) -> NDArray[np.float64]:
    """Robust pixel-noise sigma of each frame of a profile array (L, F * N), shape (F,).

    MAD of first differences along the profiles: ``1.4826 * median|d| / sqrt(2)``. Integer
    data (``integer``, or floats that hold integers) use the grouped median of a histogram
    (also 4 times faster than a partition) and are floored at 0.5 (quantisation).
    """
    L, M = X.shape
    N = M // F
    step = max(1, N // 128)  # about 128 profiles per frame are plenty for a median
    sub = X.reshape(L, F, N)[:, :, ::step]
    d = np.abs(sub[1:] - sub[:-1]).transpose(1, 0, 2).reshape(F, -1)
    integer = integer or bool(np.all(d == np.round(d)) and d.max(initial=0.0) < 2**20)
    if integer:
        med = np.array([_grouped_median(d[f].astype(np.int64)) for f in range(F)])  # a loop over frames only
    else:
        med = np.median(d, axis=1).astype(np.float64)
    sigma = 1.4826 / np.sqrt(2.0) * med
    if integer:
        return np.maximum(sigma, 0.5)
    scale = np.abs(sub).reshape(L, F, -1).max(axis=(0, 2)).astype(np.float64)
    return np.maximum(sigma, 1e-6 * np.maximum(scale, np.finfo(np.float32).tiny))


def estimate_noise(image: ArrayLike, *, axis: int = 0, channel: int | str | None = None) -> float:
    """Robust standard deviation of the pixel noise of an image.

    From the median absolute first difference along the profiles (columns for ``axis=0``):
    ``1.4826 * median|I[k+1] - I[k]| / sqrt(2)``, insensitive to the few pixels on a stripe and
    to slow background gradients. For integer images it is at least 0.5 (quantisation).

    Parameters
    ----------
    image : array_like, shape (H, W) or (H, W, 3)
        uint8, uint16 or float.
    axis : int
        0: differences down the columns; 1: along the rows.
    channel : int or str, optional
        Channel of a colour image (0/1/2 or 'r'/'g'/'b').

    Returns
    -------
    float
        Noise sigma, input units.
    """
    a = _mono(image, "image", channel, 2)
    _check_axis(axis)
    X = _profiles(a[None], axis, None)
    return float(_noise_of_profiles(X, 1, a.dtype.kind in "ui")[0])


def _check_axis(axis: object) -> None:
    if isinstance(axis, bool) or axis not in (0, 1):
        raise InputError(f"axis: expected 0 (stripe across the image, one position per column) or 1 (one per row), "
                         f"got {axis!r}")


# ---------------------------------------------------------------------------------- detection
def _gaussian_kernel(sigma: float) -> NDArray[np.float32]:
    r = max(1, int(np.ceil(4.0 * sigma)))
    x = np.arange(-r, r + 1, dtype=np.float64)
    g = np.exp(-0.5 * (x / sigma) ** 2)
    return (g / g.sum()).astype(np.float32)


def _detect(X: NDArray[np.float32], thr: NDArray[np.float64], p: StripeParams
            ) -> tuple[NDArray[np.intp], NDArray[np.intp], NDArray[np.float32]]:
    """Candidate peaks of the profile array X (L, M): rows, columns and smoothed contrast."""
    import cv2

    L, M = X.shape
    if p.detect_sigma_px > 0:
        g = _gaussian_kernel(p.detect_sigma_px)
        S = cv2.sepFilter2D(X, cv2.CV_32F, np.ones(1, np.float32), g, borderType=cv2.BORDER_REPLICATE)
    else:
        S = X
    r = p.nms_radius
    Mx = cv2.dilate(S, np.ones((2 * r + 1, 1), np.uint8), borderType=cv2.BORDER_REPLICATE)
    # Lower flank d samples away on either side (one side only near the ends of the profile).
    d = min(max(r + 1, int(np.ceil(p.max_width_px))), max(1, (L - 1) // 2))
    lo = np.empty_like(S)
    np.minimum(S[: L - 2 * d], S[2 * d:], out=lo[d: L - d])
    lo[:d] = S[d: 2 * d]
    lo[L - d:] = S[L - 2 * d: L - d]
    np.subtract(S, lo, out=lo)  # contrast
    mask = S >= Mx
    # A plateau gives one candidate, at its first sample.
    mask[1:] &= S[1:] > S[:-1]
    mask[0] = False
    mask[-1] = False
    mask &= lo > thr.astype(np.float32)[None, :]
    # np.flatnonzero: np.nonzero on a 2D mask is 20-40 times slower (numpy 2.x).
    flat = np.flatnonzero(mask)
    rows, cols = np.divmod(flat, M)
    # Drop steps of the background (a brighter surface begins): a peak must also stand above
    # its higher flank.
    hi = np.maximum(S[np.maximum(rows - d, 0), cols], S[np.minimum(rows + d, L - 1), cols])
    peak = S[rows, cols] - hi > 0.5 * thr[cols]
    rows, cols = rows[peak], cols[peak]
    return rows, cols, lo[rows, cols]


# ---------------------------------------------------------------------------------- selection
def _nan_running_median(a: NDArray[np.float64], k: int) -> NDArray[np.float64]:
    """Median of the finite values of a (F, N) in windows of +-k along the last axis (NaN where none)."""
    F, N = a.shape
    pad = np.full((F, N + 2 * k), np.nan)
    pad[:, k: k + N] = a
    win = np.sort(np.lib.stride_tricks.sliding_window_view(pad, 2 * k + 1, axis=1), axis=2)  # NaN last
    cnt = np.isfinite(win).sum(axis=2)
    lo = np.take_along_axis(win, np.maximum((cnt - 1) // 2, 0)[:, :, None], axis=2)[:, :, 0]
    hi = np.take_along_axis(win, np.maximum(cnt // 2, 0)[:, :, None], axis=2)[:, :, 0]
    return np.where(cnt > 0, 0.5 * (lo + hi), np.nan)


def _first_per_group(group: NDArray[np.intp], order: NDArray[np.intp]) -> NDArray[np.intp]:
    """Indices (into the unsorted arrays) of the first element of each group in ``order``."""
    g = group[order]
    first = np.ones(g.shape, bool)
    first[1:] = g[1:] != g[:-1]
    return order[first]


def _select(col: NDArray[np.intp], pos: NDArray[np.float64], score: NDArray[np.float64], width: NDArray[np.float64],
            F: int, N: int, p: StripeParams) -> tuple[NDArray[np.intp], NDArray[np.bool_], NDArray[np.bool_]]:
    """Choose one candidate per profile.

    Returns the chosen candidate indices, a mask (over the chosen) of those in too-short runs,
    and a mask over all candidates of the ones brighter than the chosen one of their profile.
    """
    M = F * N
    n_per = np.bincount(col, minlength=M)
    # Brightest candidate of each profile.
    brightest = _first_per_group(col, np.lexsort((-score, col)))
    if np.all(n_per <= 1):
        chosen = brightest
    else:
        primary = np.full(M, np.nan)
        primary[col[brightest]] = pos[brightest]
        single = np.where(n_per == 1, primary, np.nan)
        # The line's expected position: the running median of the unambiguous profiles, where
        # there are some, else of the brightest candidates.
        both = _nan_running_median(np.concatenate([single.reshape(F, N), primary.reshape(F, N)]), p.track_window)
        ref_single, ref_primary = both[:F].ravel(), both[F:].ravel()
        ref = np.where(np.isfinite(ref_single), ref_single, ref_primary)
        near = np.abs(pos - ref[col]) <= p.max_jump_px
        chosen = _first_per_group(col, np.lexsort((-score, ~near, col)))
    chosen_score = np.zeros(M)
    chosen_score[col[chosen]] = score[chosen]
    brighter = score > chosen_score[col]
    # Runs: consecutive profiles of a frame whose positions connect.
    have = np.zeros(M, bool)
    have[col[chosen]] = True
    P = np.full(M, np.nan)
    P[col[chosen]] = pos[chosen]
    Wd = np.full(M, np.nan)
    Wd[col[chosen]] = width[chosen]
    link = np.zeros(M, bool)
    with np.errstate(invalid="ignore"):
        tol = np.maximum(p.max_jump_px, 0.5 * (Wd[1:] + Wd[:-1]) + 1.0)
        link[1:] = have[1:] & have[:-1] & (np.abs(P[1:] - P[:-1]) <= tol)
    link[::N] = False  # runs never cross frames
    start = have & ~link
    run_id = np.cumsum(start) - 1
    run_len = np.bincount(run_id[have], minlength=int(start.sum()))
    short_prof = np.zeros(M, bool)
    if run_len.size:
        short_prof = have & (run_len[np.maximum(run_id, 0)] < p.min_run)
    short = short_prof[col[chosen]]
    return chosen, short, brighter


# ---------------------------------------------------------------------------------- main entry
def _extract(frames: NDArray, method: str, axis: int, background: NDArray | None, params: StripeParams
             ) -> tuple[dict[str, NDArray], StripeCandidates, NDArray[np.float64], NDArray[np.float64]]:
    if method not in METHODS:
        raise InputError(f"method: expected one of {list(METHODS)}, got {method!r}")
    _check_axis(axis)
    F, H, W = frames.shape
    L, N = (H, W) if axis == 0 else (W, H)
    p = params
    integer = frames.dtype.kind in "ui"
    sat_level = p.saturation
    if sat_level is None and integer:
        sat_level = float(np.iinfo(frames.dtype).max)
    X = _profiles(frames, axis, background)
    int_valued = integer and (background is None or background.dtype.kind in "ui")
    noise = np.full(F, p.noise) if p.noise is not None else _noise_of_profiles(X, F, int_valued)
    # Noise of the detection statistic: a smoothed sample minus another one.
    gain = float(np.sqrt(2.0 * np.sum(_gaussian_kernel(p.detect_sigma_px).astype(np.float64) ** 2))
                 ) if p.detect_sigma_px > 0 else float(np.sqrt(2.0))
    thr = np.maximum(p.min_snr * gain * noise, p.min_contrast)
    rows, cols, score = _detect(X, np.repeat(thr, N), p)
    h = min(p.half_window, L - 1)
    off = np.arange(-h, h + 1)
    ridx = fast_clip(rows[:, None] + off[None, :], 0, L - 1)
    win = X[ridx, cols[:, None]].astype(np.float64)
    if sat_level is not None:
        f, n = cols // N, cols % N
        raw = frames[f[:, None], ridx, n[:, None]] if axis == 0 else frames[f[:, None], n[:, None], ridx]
        sat = raw >= sat_level
    else:
        sat = np.zeros(win.shape, bool)
    c = measure_peaks(win, sat, p, noise[cols // N])
    # Subpixel centres of the stripes that can be kept; the peak sample (plateau centre) of the
    # too wide ones, which are only reported.
    keep = np.flatnonzero(c.ok_width)
    pos = rows + (0.5 * (c.plat_lo + c.plat_hi) - h)
    kc = Peaks(*(getattr(c, f.name)[keep] for f in fields(Peaks)))
    pos[keep] = rows[keep] + (subpixel_centres(kc, method, p, noise[cols[keep] // N]) - h)
    chosen_k, short, brighter_k = _select(cols[keep], pos[keep], score[keep].astype(np.float64),
                                          c.width[keep], F, N, p)
    chosen = keep[chosen_k]
    good = chosen[~short]
    M = F * N
    out = {
        "position_px": np.full(M, np.nan),
        "valid": np.zeros(M, bool),
        "peak": np.full(M, np.nan),
        "width_px": np.full(M, np.nan),
        "saturated": np.zeros(M, bool),
        "background": np.full(M, np.nan),
    }
    gc = cols[good]
    out["position_px"][gc] = pos[good]
    out["valid"][gc] = True
    out["peak"][gc] = c.peak[good]
    out["width_px"][gc] = c.width[good]
    out["saturated"][gc] = c.is_sat[good]
    out["background"][gc] = c.bg[good]
    # Rejected candidates and why.
    reason = np.full(cols.size, "", dtype="<U9")
    reason[~c.ok_width] = "too_wide"
    rej = np.ones(keep.size, bool)
    rej[chosen_k] = False
    reason[keep[rej]] = np.where(brighter_k[rej], "off_track", "weaker")
    reason[chosen[short]] = "short_run"
    r_idx = np.flatnonzero(reason != "")
    r_idx = r_idx[np.lexsort((pos[r_idx], cols[r_idx]))]
    cands = StripeCandidates(
        (cols[r_idx] // N).astype(np.int64), (cols[r_idx] % N).astype(np.int64),
        pos[r_idx].astype(np.float64), c.peak[r_idx].astype(np.float64), reason[r_idx])
    return {k: v.reshape(F, N) for k, v in out.items()}, cands, noise, thr


def extract_stripe(
    image: ArrayLike,
    method: str = "auto",
    *,
    axis: int = 0,
    background: ArrayLike | None = None,
    channel: int | str | None = None,
    params: StripeParams | None = None,
) -> StripeResult:
    """Subpixel centre of a laser stripe in every column (``axis=0``) or row (``axis=1``).

    Parameters
    ----------
    image : array_like, shape (H, W) or (H, W, 3)
        uint8, uint16 or float; a colour image (RGB) needs ``channel``.
    method : str
        One of :data:`METHODS` (see the module docstring); ``auto`` (Steger's, or the
        Gaussian 3-point fit on stripes of about a pixel) is the most accurate.
    axis : int
        0: the stripe runs across the image and each column gets a row ``v``; 1: the stripe
        runs down the image and each row gets a column ``u``.
    background : array_like, optional
        A laser-off frame of the same scene and exposure, shape like ``image``; it is
        subtracted before anything else (ambient light and texture cancel).
    channel : int or str, optional
        Channel of a colour image: 0, 1, 2 or 'r', 'g', 'b' (a red laser: 'r').
    params : StripeParams, optional
        Thresholds and windows (defaults: :class:`StripeParams`).

    Returns
    -------
    StripeResult
        Arrays of shape (W,) for ``axis=0``, (H,) for ``axis=1``.

    Raises
    ------
    InputError
        Bad shape, dtype, channel, method, axis or background shape (names what was expected
        and what was got).
    """
    a = _mono(image, "image", channel, 2)
    bg = None
    if background is not None:
        bg = _mono(background, "background", channel, 2)
        if bg.shape != a.shape:
            raise InputError(f"background: expected shape {a.shape} (like the image), got {bg.shape}")
        bg = bg[None]
    out, cands, noise, thr = _extract(a[None], method, axis, bg, params or StripeParams())
    return StripeResult(**{k: v[0] for k, v in out.items()}, candidates=cands, noise=noise[0], threshold=thr[0],
                        method=method, axis=axis)


def extract_stripe_batch(
    frames: ArrayLike,
    method: str = "auto",
    *,
    axis: int = 0,
    background: ArrayLike | None = None,
    channel: int | str | None = None,
    params: StripeParams | None = None,
) -> StripeResult:
    """:func:`extract_stripe` over a stack of frames at once (faster than a loop over frames).

    Parameters
    ----------
    frames : array_like, shape (F, H, W) or (F, H, W, 3)
        uint8, uint16 or float.
    background : array_like, optional
        One laser-off frame (H, W) for all frames, or one per frame (F, H, W).
    method, axis, channel, params
        As in :func:`extract_stripe`; the noise is estimated per frame, continuity and runs
        never link profiles of different frames.

    Returns
    -------
    StripeResult
        Arrays of shape (F, W) for ``axis=0``, (F, H) for ``axis=1``; ``noise`` and
        ``threshold`` of shape (F,); ``candidates.frame`` says which frame.
    """
    a = _mono(frames, "frames", channel, 3)
    if a.shape[0] == 0:
        raise InputError(f"frames: expected at least one frame, got shape {a.shape}")
    bg = None
    if background is not None:
        b = np.asarray(background)
        single = b.ndim == 2 or (b.ndim == 3 and b.shape[-1] in (1, 3, 4) and b.shape[:2] == a.shape[1:])
        bg = _mono(b, "background", channel, 2)[None] if single else _mono(b, "background", channel, 3)
        if bg.shape[1:] != a.shape[1:] or bg.shape[0] not in (1, a.shape[0]):
            raise InputError(f"background: expected shape {a.shape[1:]} or {a.shape}, got {bg.shape}")
        bg = np.broadcast_to(bg, a.shape)
    # Chunks of about 1 Mpx: the float32 working arrays of a chunk stay in cache (a 16-frame
    # 640x480 stack at once is 20 % slower than chunks of 3 frames).
    F = a.shape[0]
    step = max(1, _BATCH_PIXELS // (a.shape[1] * a.shape[2]))
    parts = [_extract(a[i: i + step], method, axis, None if bg is None else bg[i: i + step],
                      params or StripeParams()) for i in range(0, F, step)]
    out = {k: np.concatenate([q[0][k] for q in parts]) for k in parts[0][0]}
    cs = [q[1] for q in parts]
    cands = StripeCandidates(np.concatenate([c.frame + i * step for i, c in enumerate(cs)]),
                             np.concatenate([c.profile for c in cs]), np.concatenate([c.position_px for c in cs]),
                             np.concatenate([c.peak for c in cs]), np.concatenate([c.reason for c in cs]))
    return StripeResult(**out, candidates=cands, noise=np.concatenate([q[2] for q in parts]),
                        threshold=np.concatenate([q[3] for q in parts]), method=method, axis=axis)
