"""The simulated image sensor: optical blur, photon and read noise, quantisation, saturation."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from laserkit.errors import InputError

__all__ = ["Sensor", "expose", "blur"]


@dataclass(frozen=True)
class Sensor:
    """Exposure and noise of a camera.

    Parameters
    ----------
    saturation_mw_mm2 : float
        The exposure setting: the irradiance (mW/mm^2, white light) on a white Lambertian
        surface that fills the full well. Indoor light is about 0.005 mW/mm^2, sunlight 1.
    full_well_e : float
        Electrons at full scale.
    read_noise_e : float
        Read noise standard deviation, electrons.
    blur_sigma_px : float
        Standard deviation of the Gaussian optical blur (lens PSF), px.
    black_level_dn : float
        Offset added before quantisation, DN.
    bits : int
        Output bit depth (8 or 16).
    mono : bool
        Monochrome sensor (one channel) instead of RGB.
    bayer : bool
        Colour through an RGGB Bayer mosaic and OpenCV demosaicing (colour only).
    samples_per_pixel : int
        Rays per pixel along each axis everywhere (anti-aliasing of edges and textures).
    laser_samples : int
        Rays per pixel along each axis where laser light falls (spots and stripes are a few
        pixels wide and need the pixel's area integrated).
    """

    saturation_mw_mm2: float = 0.02
    full_well_e: float = 10000.0
    read_noise_e: float = 8.0
    blur_sigma_px: float = 0.7
    black_level_dn: float = 0.0
    bits: int = 8
    mono: bool = False
    bayer: bool = False
    samples_per_pixel: int = 1
    laser_samples: int = 4

    def __post_init__(self) -> None:
        checks = {
            "saturation_mw_mm2": self.saturation_mw_mm2 > 0,
            "full_well_e": self.full_well_e > 0,
            "read_noise_e": self.read_noise_e >= 0,
            "blur_sigma_px": self.blur_sigma_px >= 0,
            "bits": self.bits in (8, 16),
            "samples_per_pixel": isinstance(self.samples_per_pixel, int) and 1 <= self.samples_per_pixel <= 8,
            "laser_samples": isinstance(self.laser_samples, int) and 1 <= self.laser_samples <= 8,
        }
        bad = [k for k, ok in checks.items() if not ok]
        if bad:
            raise InputError(f"sensor: invalid value for {', '.join(bad)}")
        if self.mono and self.bayer:
            raise InputError("sensor: bayer applies to colour sensors only (mono is true)")

    @property
    def max_dn(self) -> int:
        return 2**self.bits - 1


def _bayer_mosaic(img: NDArray[np.float32]) -> NDArray[np.float32]:
    """RGGB mosaic of an RGB image: one channel, (H, W)."""
    h, w, _ = img.shape
    m = np.empty((h, w), np.float32)
    m[0::2, 0::2] = img[0::2, 0::2, 0]
    m[0::2, 1::2] = img[0::2, 1::2, 1]
    m[1::2, 0::2] = img[1::2, 0::2, 1]
    m[1::2, 1::2] = img[1::2, 1::2, 2]
    return m


def blur(img: NDArray[np.float32], sigma_px: float) -> NDArray[np.float32]:
    """Gaussian optical blur of an (H, W, C) float image (shape kept)."""
    import cv2

    if sigma_px <= 0:
        return img
    out = cv2.GaussianBlur(np.ascontiguousarray(img, np.float32), (0, 0), sigma_px, borderType=cv2.BORDER_REFLECT)
    return out[:, :, None] if out.ndim == 2 else out


def expose(signal: NDArray[np.float32], sensor: Sensor, rng: np.random.Generator) -> NDArray:
    """Turn an expected signal image into a noisy digital image.

    Parameters
    ----------
    signal : ndarray, shape (H, W, C), float32
        Expected fraction of full well per channel (optics blur already applied); C = 3 (RGB)
        or 1 (mono).
    sensor : Sensor
    rng : numpy Generator

    Returns
    -------
    ndarray, shape (H, W, 3) or (H, W), uint8 or uint16
        RGB (channel order R, G, B) or mono image.
    """
    import cv2

    img = np.ascontiguousarray(signal, dtype=np.float32)
    if sensor.bayer and img.shape[2] == 3:
        plane = _bayer_mosaic(img)
    elif img.shape[2] == 1:
        plane = img[:, :, 0]
    else:
        plane = img
    electrons = np.maximum(plane, 0.0) * np.float32(sensor.full_well_e)
    # Shot noise and read noise in one normal draw, sd = sqrt(e + read^2), where the count is
    # large; exact Poisson (plus normal read noise) below 50 e-, where the normal
    # approximation of the Poisson law is poor. One draw instead of two matters on 5 Mpx RGB.
    read2 = np.float32(sensor.read_noise_e**2)
    noisy = electrons + np.sqrt(electrons + read2) * rng.standard_normal(electrons.shape, dtype=np.float32)
    small = electrons < 50.0
    if small.any():
        e_small = electrons[small]
        noisy[small] = rng.poisson(e_small).astype(np.float32) + np.float32(sensor.read_noise_e) * (
            rng.standard_normal(e_small.shape, dtype=np.float32)
        )
    dn = noisy * np.float32(sensor.max_dn / sensor.full_well_e) + np.float32(sensor.black_level_dn)
    dtype = np.uint8 if sensor.bits == 8 else np.uint16
    # In place: np.clip on a fresh array costs more than the noise itself on 5 Mpx frames.
    np.rint(dn, out=dn)
    np.maximum(dn, 0, out=dn)
    np.minimum(dn, sensor.max_dn, out=dn)
    out = dn.astype(dtype)
    if sensor.bayer and signal.shape[2] == 3:
        out = cv2.cvtColor(out, cv2.COLOR_BayerRGGB2RGB)
    return out
