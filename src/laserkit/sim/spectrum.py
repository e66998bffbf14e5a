"""Spectral response of the simulated sensors.

Channel sensitivities are modelled as Gaussians (peak, width) typical of a CMOS sensor behind
an IR-cut filter; each channel is normalised so that a flat spectrum over 400-700 nm (white
light, white-balanced) gives 1. A monochromatic laser of wavelength lambda therefore gives
``response(lambda)`` per channel per unit irradiance, relative to white light of the same
irradiance: red at 650 nm mostly in R, green at 532 nm mostly in G with some R and B.
"""

from __future__ import annotations

from functools import cache

import numpy as np
from numpy.typing import NDArray

from laserkit.errors import InputError

__all__ = ["LASER_COLORS", "wavelength_of", "rgb_response", "mono_response"]

LASER_COLORS = {"red": 650.0, "green": 532.0, "blue": 450.0}

# (peak nm, sigma nm) per channel.
_RGB = ((610.0, 40.0), (540.0, 40.0), (460.0, 30.0))
_MONO = (560.0, 90.0)


def wavelength_of(color_or_nm: str | float) -> float:
    """Wavelength in nm of a laser colour name (red 650, green 532, blue 450) or a number."""
    if isinstance(color_or_nm, str):
        try:
            return LASER_COLORS[color_or_nm]
        except KeyError:
            raise InputError(f"unknown laser colour {color_or_nm!r}; use one of {sorted(LASER_COLORS)} "
                             "or give wavelength_nm") from None
    nm = float(color_or_nm)
    if not 380.0 <= nm <= 1100.0:
        raise InputError(f"laser wavelength must be in 380..1100 nm, got {nm}")
    return nm


def _gauss(lam: NDArray | float, peak: float, sigma: float) -> NDArray:
    return np.exp(-0.5 * ((np.asarray(lam) - peak) / sigma) ** 2)


@cache
def _white_norm() -> tuple[NDArray[np.float64], float]:
    lam = np.linspace(400.0, 700.0, 301)
    rgb = np.array([_gauss(lam, p, s).mean() for p, s in _RGB])
    mono = float(_gauss(lam, *_MONO).mean())
    return rgb, mono


def rgb_response(wavelength_nm: float) -> NDArray[np.float32]:
    """(R, G, B) response to a monochromatic source, relative to white light, shape (3,)."""
    norm, _ = _white_norm()
    r = np.array([_gauss(wavelength_nm, p, s) for p, s in _RGB]) / norm
    return r.astype(np.float32)


def mono_response(wavelength_nm: float) -> float:
    """Response of a monochrome sensor to a monochromatic source, relative to white light."""
    _, norm = _white_norm()
    return float(_gauss(wavelength_nm, *_MONO) / norm)
