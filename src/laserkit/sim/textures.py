"""Surface textures: albedo as a function of a surface's 2D coordinates (mm).

A texture maps local surface coordinates ``(a, b)`` in mm, shape (N, 2), to RGB albedo in
[0, 1], shape (N, 3).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from laserkit.errors import InputError

__all__ = ["Texture", "Constant", "Checker", "Noise"]


class Texture:
    """Base class: ``albedo(ab_mm, footprint_mm=None) -> (N, 3)``.

    ``footprint_mm`` (N, 2), when given, is the extent along a and b of the surface area a
    sample stands for; textures with sharp edges (``sharp = True``) return the albedo averaged
    over that box, so that edges land where they are with sub-pixel accuracy instead of at
    the nearest sample.
    """

    sharp = False

    def albedo(self, ab_mm: NDArray[np.float64], footprint_mm: NDArray | None = None
               ) -> NDArray[np.float32]:  # pragma: no cover - abstract
        raise NotImplementedError


def _rgb(value: object, what: str) -> NDArray[np.float32]:
    a = np.asarray(value, dtype=np.float32).ravel()
    if a.shape == (1,):
        a = np.repeat(a, 3)
    if a.shape != (3,) or not np.all(np.isfinite(a)) or np.any(a < 0) or np.any(a > 1):
        raise InputError(f"{what}: expected an albedo in [0, 1] (one value or [r, g, b]), got {value!r}")
    return a


@dataclass(frozen=True)
class Constant(Texture):
    """Uniform albedo."""

    rgb: NDArray[np.float32] = field(default_factory=lambda: np.full(3, 0.7, np.float32))

    def __post_init__(self) -> None:
        object.__setattr__(self, "rgb", _rgb(self.rgb, "albedo"))

    def albedo(self, ab_mm: NDArray[np.float64], footprint_mm: NDArray | None = None) -> NDArray[np.float32]:
        return np.broadcast_to(self.rgb, (ab_mm.shape[0], 3))


@dataclass(frozen=True)
class Checker(Texture):
    """A chessboard: ``squares`` = (columns, rows) of squares of ``square_mm``, the first inner
    corner at ``(a, b) = (0, 0)``, outside the squares a margin of ``margin_rgb``.

    The square touching the first inner corner toward negative (a, b) is dark, as on OpenCV's
    pattern images.
    """

    squares: tuple[int, int] = (10, 7)
    square_mm: float = 25.0
    dark_rgb: NDArray[np.float32] = field(default_factory=lambda: np.full(3, 0.05, np.float32))
    light_rgb: NDArray[np.float32] = field(default_factory=lambda: np.full(3, 0.85, np.float32))
    margin_rgb: NDArray[np.float32] = field(default_factory=lambda: np.full(3, 0.85, np.float32))

    def __post_init__(self) -> None:
        if self.square_mm <= 0:
            raise InputError(f"checker square_mm must be > 0, got {self.square_mm}")
        for name in ("dark_rgb", "light_rgb", "margin_rgb"):
            object.__setattr__(self, name, _rgb(getattr(self, name), name))

    sharp = True

    def albedo(self, ab_mm: NDArray[np.float64], footprint_mm: NDArray | None = None) -> NDArray[np.float32]:
        s = self.square_mm
        # In units of squares, with the squares spanning [0, nx) x [0, ny).
        x = ab_mm[:, 0] / s + 1.0
        y = ab_mm[:, 1] / s + 1.0
        nx, ny = self.squares
        if footprint_mm is None:
            i, j = np.floor(x), np.floor(y)
            inside = ((i >= 0) & (i < nx) & (j >= 0) & (j < ny)).astype(np.float32)
            dark = (((i + j) % 2) == 0).astype(np.float32)
        else:
            wx = np.maximum(footprint_mm[:, 0] / s, 1e-6)
            wy = np.maximum(footprint_mm[:, 1] / s, 1e-6)
            # Box-filtered square wave: the difference of its integral (a triangle wave) over
            # the box, separable in a and b; sq = +1 on even squares.
            fx = (_tri(x + wx / 2) - _tri(x - wx / 2)) / wx
            fy = (_tri(y + wy / 2) - _tri(y - wy / 2)) / wy
            dark = 0.5 + 0.5 * fx * fy  # fraction of the box on dark squares, inside the board
            inside = _coverage(x, wx, nx) * _coverage(y, wy, ny)
        albedo = dark[:, None] * self.dark_rgb + (1 - dark[:, None]) * self.light_rgb
        return (inside[:, None] * albedo + (1 - inside[:, None]) * self.margin_rgb).astype(np.float32)


def _tri(x: NDArray) -> NDArray:
    """Integral of the square wave that is +1 on [0, 1) and -1 on [1, 2) (period 2)."""
    return 1.0 - np.abs(np.mod(x, 2.0) - 1.0)


def _coverage(x: NDArray, w: NDArray, n: int) -> NDArray:
    """Fraction of the interval [x - w/2, x + w/2] inside [0, n]."""
    return np.clip(np.minimum(x + w / 2, n) - np.maximum(x - w / 2, 0.0), 0.0, None) / w


@dataclass(frozen=True)
class Noise(Texture):
    """Smooth random albedo variation around a base colour (concrete, cork, paper).

    A tile of band-limited noise (sum of octaves of bicubic-interpolated lattice noise) is
    made once from the seed and sampled bilinearly with OpenCV's ``remap``, which is much
    faster than evaluating lattice noise per pixel for multi-megapixel frames.

    Parameters
    ----------
    base_rgb : array_like, shape (3,)
        Mean albedo.
    amplitude : float
        Relative standard deviation of the albedo (0.1 = 10 %).
    scale_mm : float
        Feature size of the coarsest octave, mm.
    octaves : int
        Number of octaves (each half the size of the previous).
    seed : int
        Makes the pattern reproducible.
    """

    base_rgb: NDArray[np.float32] = field(default_factory=lambda: np.full(3, 0.6, np.float32))
    amplitude: float = 0.1
    scale_mm: float = 20.0
    octaves: int = 3
    seed: int = 0
    tile_px: int = 512

    def __post_init__(self) -> None:
        object.__setattr__(self, "base_rgb", _rgb(self.base_rgb, "base_rgb"))
        if self.scale_mm <= 0 or self.amplitude < 0 or self.octaves < 1:
            raise InputError(
                f"noise texture: scale_mm > 0, amplitude >= 0, octaves >= 1 expected, got "
                f"{self.scale_mm}, {self.amplitude}, {self.octaves}"
            )
        object.__setattr__(self, "_tile", None)

    def _make_tile(self) -> NDArray[np.float32]:
        import cv2

        rng = np.random.default_rng(self.seed)
        n = self.tile_px
        tile = np.zeros((n, n), np.float32)
        # The coarsest octave has 8 lattice cells over the tile: the tile spans 8 * scale_mm.
        for k in range(self.octaves):
            cells = 8 * 2**k
            lattice = rng.standard_normal((cells, cells)).astype(np.float32)
            wrapped = np.pad(lattice, 2, mode="wrap")
            big = cv2.resize(wrapped, None, fx=n / cells, fy=n / cells, interpolation=cv2.INTER_CUBIC)
            off = int(round(2 * n / cells))
            tile += big[off : off + n, off : off + n] * (0.5**k)
        tile -= tile.mean()
        tile /= max(float(tile.std()), 1e-6)
        return tile

    def albedo(self, ab_mm: NDArray[np.float64], footprint_mm: NDArray | None = None) -> NDArray[np.float32]:
        import cv2

        tile = self._tile
        if tile is None:
            tile = self._make_tile()
            object.__setattr__(self, "_tile", tile)
        n = self.tile_px
        px_per_mm = n / (8.0 * self.scale_mm)
        m = ab_mm.shape[0]
        # remap wants 2D maps of fewer than SHRT_MAX columns: lay the points out in rows of 4096.
        cols = 4096
        rows = max(1, -(-m // cols))
        mx = np.zeros(rows * cols, np.float32)
        my = np.zeros(rows * cols, np.float32)
        mx[:m] = np.mod(ab_mm[:, 0] * px_per_mm, n)
        my[:m] = np.mod(ab_mm[:, 1] * px_per_mm, n)
        out = cv2.remap(
            tile, mx.reshape(rows, cols), my.reshape(rows, cols), cv2.INTER_LINEAR, borderMode=cv2.BORDER_WRAP
        ).ravel()[:m]
        factor = np.maximum(np.float32(1.0) + np.float32(self.amplitude) * out, 0.0)
        rgb = self.base_rgb[None, :] * factor[:, None]
        return np.minimum(rgb, 1.0, out=rgb)
