"""Image noise for spot detection: robust noise levels of excess and contrast maps, the
brightness-dependent noise model, and the photon-noise factors of a spot's own light."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from laserkit.laser.colour import _CH, LASER_RGB, _channels, _LazyContrast, _LazyExcess, colour_excess


def _level_median(counts: NDArray[np.int64], values: NDArray) -> NDArray:
    """``np.median`` of samples given by their counts per level, for each row (group).

    ``values`` (rows, levels) are the levels' sample values in ascending order along each row
    (the dtype of the samples). The two middle order statistics come from the cumulative
    counts and are averaged in that dtype as ``np.median`` does, so the result is the same
    to the bit. Used for integer images, whose neighbour differences take a few thousand
    values: a count per value costs O(n) instead of the two partitions of each median.
    """
    n = counts.sum(axis=1)
    cum = np.cumsum(counts, axis=1)
    k = n // 2
    rows = np.arange(counts.shape[0])
    hi = values[rows, np.argmax(cum > k[:, None], axis=1)]
    lo = values[rows, np.argmax(cum > (k - 1)[:, None], axis=1)]
    # np.median of an even count: the mean of the two middle values, (lo + hi) / 2.
    mean2 = np.true_divide(lo + hi, np.intp(2), dtype=np.float64).astype(values.dtype)
    return np.where(n % 2 == 1, hi, mean2)


def _level_mad(counts: NDArray[np.int64], values: NDArray) -> NDArray:
    """``np.median(np.abs(x - np.median(x)))`` per row of samples given by their counts per
    level (:func:`_level_median`)."""
    med = _level_median(counts, values)
    dev = np.abs(values - med[:, None])
    order = np.argsort(dev, axis=1, kind="stable")
    return _level_median(np.take_along_axis(counts, order, axis=1), np.take_along_axis(dev, order, axis=1))


def _noise_sigma(excess: NDArray | _LazyExcess) -> float:
    """Robust noise standard deviation of a (mostly background) map, from a strided subset
    (:func:`_noise_sigmas`: the same figures for uint8 images, several colours at once)."""
    H, W = excess.shape[:2]
    step = max(1, int(np.sqrt(H * W / 40_000)))
    sub = np.asarray(excess[0:H:step, 0:W:step], np.float32)
    # Differences of neighbours remove smooth background; MAD / 0.6745 / sqrt(2).
    d = (sub[:, 1:] - sub[:, :-1]).ravel()
    mad = float(np.median(np.abs(d - np.median(d))))
    return max(mad / 0.6745 / np.sqrt(2.0), 0.3)


def _noise_sigmas(img: NDArray[np.uint8], colors: tuple[str, ...] | list[str]) -> dict[str, float]:
    """:func:`_noise_sigma` of the colour excess of a uint8 image for each colour, from one
    strided subsample (its gather from the full frame is the costly part) and counts of the
    differences' levels (:func:`_level_median`): the same figures to the bit."""
    H, W = img.shape[:2]
    step = max(1, int(np.sqrt(H * W / 40_000)))
    if len(range(0, W, step)) < 2:  # no neighbours: the float path's answer (NaN)
        return {c: _noise_sigma(colour_excess(img, c)) for c in colors}
    sub = _int16_channels(img, step)
    out = {}
    for color in colors:
        d2 = _twice_excess_steps(sub, color)
        lo = int(d2.min())
        counts = np.bincount(d2 - lo)
        halves = (np.arange(lo, lo + counts.size) / 2.0).astype(np.float32)
        mad = float(_level_mad(counts[None, :], halves[None, :])[0])
        out[color] = max(mad / 0.6745 / np.sqrt(2.0), 0.3)
    return out


def _int16_channels(img: NDArray[np.uint8], step: int) -> list[NDArray[np.int16]]:
    """The three channels of a strided subsample (every ``step``-th row and column), int16."""
    return [np.ascontiguousarray(img[::step, ::step, k]).astype(np.int16) for k in range(3)]


def _twice_excess_steps(sub16: list[NDArray[np.int16]], color: str) -> NDArray[np.int16]:
    """Neighbour differences along rows (flattened) of twice the colour excess, 2C - O1 - O2,
    of int16 channels: integers, so their medians can come from counts per level."""
    c, o1, o2 = _channels(color)
    e2 = 2 * sub16[c] - sub16[o1] - sub16[o2]
    return (e2[:, 1:] - e2[:, :-1]).ravel()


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
    """Fit ``sigma^2 = a + b B`` of the colour excess of one colour (:func:`_noise_models`)."""
    return _noise_models(img, (color,))[color]


def _stable_order(x: NDArray[np.float32]) -> NDArray[np.intp]:
    """``np.argsort(x, kind="stable")`` of a float32 array with no negative values (or -0.0).

    Non-negative float32 values order like their bit patterns read as integers; each pattern
    shifted up with the element's index below it makes every key distinct, so a plain integer
    sort (SIMD) gives the stable order: about 7x faster than numpy's float timsort on 35 000
    samples."""
    n = x.size
    shift = max(int(n).bit_length(), 1)
    keys = (x.view(np.int32).astype(np.int64) << shift) | np.arange(n, dtype=np.int64)
    keys.sort()
    return (keys & ((1 << shift) - 1)).astype(np.intp)


def _noise_models(img: NDArray, colors: tuple[str, ...] | list[str]) -> dict[str, _NoiseModel]:
    """Fit ``sigma^2 = a + b B`` of the colour excess of each colour from one strided subsample
    (neighbour differences, robust spread per brightness bin).

    The subsample, its brightness and their sort into 12 equal-count bins (those of
    ``np.array_split``: the first ``n % 12`` hold one sample more) are shared by the colours.
    Each bin's MAD comes from counts of the differences' levels for uint8 images
    (:func:`_level_median`), else from a median per group of equal-sized bins; either way the
    same figures as a median per bin.
    """
    H, W = img.shape[:2]
    step = max(1, int(np.sqrt(H * W / 30_000)))
    integer = img.dtype == np.uint8
    if integer:
        # Twice the colour excess and the channel sum in int16: exact, and the float32
        # brightness below comes out the same from the integer sum.
        sub16 = _int16_channels(img, step)
        bright = (sub16[0] + sub16[1] + sub16[2]).astype(np.float32)
    else:
        sub = img[::step, ::step].astype(np.float32)
        bright = sub[:, :, 0] + sub[:, :, 1]
        bright += sub[:, :, 2]
    # sub.mean(axis=2) to the bit (a float32 sum of the three channels in order, divided in
    # float64 and rounded back) without numpy's slow reduction over a length-3 axis.
    np.true_divide(bright, np.intp(3), out=bright, casting="unsafe")
    bm = (0.5 * (bright[:, 1:] + bright[:, :-1])).ravel()
    # Equal-count brightness bins from one sort.
    order = _stable_order(bm) if img.dtype.kind == "u" else np.argsort(bm, kind="stable")
    n = order.size
    q, r = divmod(n, 12)
    groups = [g for g in (order[:r * (q + 1)].reshape(r, q + 1), order[r * (q + 1):].reshape(12 - r, q))
              if g.shape[0] and g.shape[1] >= 50]
    xs = np.concatenate([bm[g[:, g.shape[1] // 2]] for g in groups]).astype(np.float64) if groups else np.empty(0)
    out = {}
    if integer and groups:
        # Each sample's bin, for counts per (bin, level of the difference): the bins' MADs
        # without two medians each (see _level_median).
        chunk = np.empty(n, np.intp)
        chunk[order] = np.repeat(np.arange(12), [q + (k < r) for k in range(12)])
        keep = np.array([k for k in range(12) if q + (k < r) >= 50], np.intp)
    for color in colors:
        if not groups:
            out[color] = _fit_noise_model(xs, np.empty(0))
        elif integer:
            d2 = _twice_excess_steps(sub16, color)
            lo = int(d2.min())
            nl = int(d2.max()) - lo + 1
            counts = np.bincount(chunk * nl + (d2 - lo), minlength=12 * nl).reshape(12, nl)[keep]
            # The differences / sqrt(2) in float64, as the float path divides them.
            values = np.repeat((np.arange(lo, lo + nl) / 2.0 / np.sqrt(2.0))[None, :], keep.size, axis=0)
            out[color] = _fit_noise_model(xs, (_level_mad(counts, values) / 0.6745) ** 2)
        else:
            e = colour_excess(sub, color)
            d = (e[:, 1:] - e[:, :-1]).ravel() / np.sqrt(2.0)
            vs_l = []
            for g in groups:
                dd = d[g]
                mad = np.median(np.abs(dd - np.median(dd, axis=1, keepdims=True)), axis=1)
                vs_l.append((mad / 0.6745) ** 2)
            out[color] = _fit_noise_model(xs, np.concatenate(vs_l))
    return out


def _fit_noise_model(xs_a: NDArray[np.float64], vs_a: NDArray[np.float64]) -> _NoiseModel:
    """``sigma^2 = a + b B`` through the bins' brightness ``xs_a`` and variance ``vs_a``."""
    if not xs_a.size:
        return _NoiseModel(0.09, 0.0)
    # A slope needs a real spread of brightness; over a few DN it is noise on noise.
    if xs_a.size >= 3 and np.ptp(xs_a) > 20.0:
        b, a = np.polyfit(xs_a, vs_a, 1)
        b = max(float(b), 0.0)
        a = float(np.median(vs_a - b * xs_a))
    else:
        a, b = float(np.median(vs_a)), 0.0
    return _NoiseModel(max(a, 0.09), b)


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

