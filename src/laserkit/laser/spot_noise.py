"""Image noise for spot detection: robust noise levels of excess and contrast maps, the
brightness-dependent noise model, and the photon-noise factors of a spot's own light."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from laserkit.laser.colour import _CH, LASER_RGB, _LazyContrast, colour_excess


def _noise_sigma(excess: NDArray) -> float:
    """Robust noise standard deviation of a (mostly background) map, from a strided subset."""
    H, W = excess.shape[:2]
    step = max(1, int(np.sqrt(H * W / 40_000)))
    sub = np.asarray(excess[0:H:step, 0:W:step], np.float32)
    # Differences of neighbours remove smooth background; MAD / 0.6745 / sqrt(2).
    d = (sub[:, 1:] - sub[:, :-1]).ravel()
    mad = float(np.median(np.abs(d - np.median(d))))
    return max(mad / 0.6745 / np.sqrt(2.0), 0.3)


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
    e = colour_excess(sub, color)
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

