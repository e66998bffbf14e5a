"""Laser colours in RGB images: the sensor's response to each laser, the colour-excess map
(cancels grey and white light) and the colour-contrast map (cancels white light and the other
laser colour)."""

from __future__ import annotations

from functools import cache

import numpy as np
from numpy.typing import NDArray

from laserkit.errors import InputError

COLOURS = ("red", "green")
_CH = {"red": 0, "green": 1}


def _channels(color: str) -> tuple[int, int, int]:
    """The laser colour's channel and the other two (RGB indices)."""
    c = _CH[color]
    o1, o2 = (k for k in range(3) if k != c)
    return c, o1, o2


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
    c, o1, o2 = _channels(color)
    f = img.astype(np.float32, copy=False)
    return f[:, :, c] - 0.5 * (f[:, :, o1] + f[:, :, o2])


def excess_weights(color: str) -> NDArray[np.float64]:
    """Channel weights (R, G, B) of the colour-excess map: 1 for the laser's channel, -1/2 for
    the other two."""
    if color not in _CH:
        raise InputError(f"unknown laser colour {color!r}; expected one of {COLOURS}")
    return np.where(np.arange(3) == _CH[color], 1.0, -0.5)


class _LazyExcess:
    """The colour-excess map computed only where it is sliced (windows around candidates)."""

    def __init__(self, img: NDArray, color: str) -> None:
        self.img = img
        self.color = color
        self.shape = img.shape[:2]

    def __getitem__(self, key: tuple[slice, slice]) -> NDArray[np.float32]:
        return colour_excess(self.img[key], self.color)


def _max_dn(img: NDArray) -> float:
    if img.dtype == np.uint8:
        return 255.0
    if img.dtype == np.uint16:
        return 65535.0
    return float(np.max(img))


#: RGB response to each laser colour, normalised to its main channel: a typical CMOS sensor behind
#: an IR-cut filter (the simulated sensor's model, ``sim.spectrum``); measure them for another camera.
LASER_RGB: dict[str, tuple[float, float, float]] = {"red": (1.0, 0.037, 0.0), "green": (0.154, 1.0, 0.078)}

#: OpenCV 8-bit hue windows (0..180). Green reaches yellow (30): red light on a green dot.
HSV_HUES: dict[str, tuple[tuple[int, int], ...]] = {"green": ((25, 95),), "red": ((0, 12), (165, 180))}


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

