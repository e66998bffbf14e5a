"""Reading and writing images with clear errors. Colour images are RGB in memory (OpenCV's
files are BGR on disk); 16-bit PNGs keep their depth."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from laserkit.errors import InputError

__all__ = ["read_image", "write_image", "to_gray"]


def read_image(path: str | os.PathLike[str], *, gray: bool = False) -> NDArray:
    """Read an image file.

    Parameters
    ----------
    path : path
    gray : bool
        Return a single-channel image (converted from colour if needed).

    Returns
    -------
    ndarray, shape (H, W, 3) RGB or (H, W)
        uint8 or uint16 as stored.

    Raises
    ------
    InputError
        The file is missing, unreadable or not an image (names the file).
    """
    import cv2

    p = Path(path)
    if not p.is_file():
        raise InputError(f"{p}: image file not found")
    data = np.fromfile(str(p), dtype=np.uint8)
    img = cv2.imdecode(data, cv2.IMREAD_UNCHANGED) if data.size else None
    if img is None:
        raise InputError(f"{p}: not a readable image (corrupt or unsupported format)")
    if img.ndim == 3 and img.shape[2] == 4:
        img = img[:, :, :3]
    if img.ndim == 3:
        img = cv2.cvtColor(img, cv2.COLOR_BGR2RGB)
    return to_gray(img) if gray else img


def to_gray(img: NDArray) -> NDArray:
    """Single-channel version of an RGB (H, W, 3) or grey (H, W) image."""
    import cv2

    if img.ndim == 2:
        return img
    if img.ndim == 3 and img.shape[2] == 1:
        return img[:, :, 0]
    if img.ndim == 3 and img.shape[2] == 3:
        return cv2.cvtColor(img, cv2.COLOR_RGB2GRAY)
    raise InputError(f"expected an image of shape (H, W) or (H, W, 3), got {img.shape}")


def write_image(path: str | os.PathLike[str], img: NDArray) -> Path:
    """Write an RGB (H, W, 3) or grey (H, W) image; the format follows the extension."""
    import cv2

    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    out = cv2.cvtColor(img, cv2.COLOR_RGB2BGR) if img.ndim == 3 else img
    ok, buf = cv2.imencode(p.suffix or ".png", out)
    if not ok:
        raise InputError(f"{p}: cannot encode an image with this extension")
    tmp = p.with_name(f".{p.name}.tmp")
    buf.tofile(str(tmp))
    os.replace(tmp, p)
    return p
