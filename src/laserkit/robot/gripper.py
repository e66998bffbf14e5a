"""The pickcell's parallel gripper: finger angle and gripper height for a piece of length L.

Published geometry (issue 7): the gripper's part 1 stays parallel to the piece, which imposes the
angle ``beta`` of the links of length ``D3``; closing on a piece of length ``L`` sets the angle
``gamma`` of the links of length ``D2``::

    cos(gamma) = (D1 - 2 D3 cos(beta) - L) / D2
    H          = D2 sin(gamma) + D3 sin(beta) + l

``H`` is the height of the gripper for that piece (used for the pick height). ``cos`` decreases on
[0, pi], so ``L = D1 - 2 D3 cos(beta) - D2 cos(gamma)`` grows with ``gamma``: the feasible
lengths are the image of the mechanical range ``[gamma_min, gamma_max]`` (within [0, pi], which
is where ``|cos(gamma)| <= 1``). The cell rejects a piece outside that range before the robot moves.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from laserkit.errors import InputError

__all__ = ["ParallelGripper", "GripperRangeError"]


class GripperRangeError(InputError):
    """A piece length the gripper cannot grasp.

    Attributes
    ----------
    length_mm : float
        The first offending length.
    range_mm : tuple of float
        ``(L_min, L_max)`` of the gripper, mm.
    """

    def __init__(self, message: str, length_mm: float, range_mm: tuple[float, float]) -> None:
        super().__init__(message)
        self.length_mm = length_mm
        self.range_mm = range_mm


@dataclass(frozen=True)
class ParallelGripper:
    """Gripper geometry (mm, rad) and the mechanical limits of ``gamma``.

    The defaults are an **assumption** for a small parallel gripper driven by AX-12 servos, not
    measured from the published cell: D1 = 120 mm, D2 = 60 mm, D3 = 20 mm, beta = 60 deg,
    l = 30 mm, gamma in [20, 160] deg. They give lengths 43.6 to 156.4 mm and heights 67.8 mm (at
    both ends) to 107.3 mm (at gamma = 90 deg). Replace them with the real gripper's dimensions.

    Parameters
    ----------
    d1_mm : float
        ``D1``, mm (> 0).
    d2_mm : float
        ``D2``, length of the gamma links, mm (> 0).
    d3_mm : float
        ``D3``, length of the beta links, mm (>= 0).
    beta_rad : float
        ``beta``, imposed by the structure, radians, in [0, pi].
    l_mm : float
        ``l``, the constant part of the height, mm.
    gamma_min_rad, gamma_max_rad : float
        Mechanical range of ``gamma``, radians, ``0 <= min < max <= pi``.
    """

    d1_mm: float = 120.0
    d2_mm: float = 60.0
    d3_mm: float = 20.0
    beta_rad: float = math.radians(60.0)
    l_mm: float = 30.0
    gamma_min_rad: float = math.radians(20.0)
    gamma_max_rad: float = math.radians(160.0)

    def __post_init__(self) -> None:
        for key in ("d1_mm", "d2_mm", "d3_mm", "beta_rad", "l_mm", "gamma_min_rad", "gamma_max_rad"):
            value = getattr(self, key)
            try:
                v = float(value)
            except (TypeError, ValueError):
                raise InputError(f"ParallelGripper {key}: expected a number, got {value!r}") from None
            if not math.isfinite(v):
                raise InputError(f"ParallelGripper {key}: not finite ({v})")
            object.__setattr__(self, key, v)
        if self.d1_mm <= 0 or self.d2_mm <= 0 or self.d3_mm < 0:
            raise InputError(
                f"ParallelGripper: need D1 > 0, D2 > 0, D3 >= 0, got D1={self.d1_mm}, D2={self.d2_mm}, D3={self.d3_mm}"
            )
        if not 0.0 <= self.beta_rad <= math.pi:
            raise InputError(f"ParallelGripper beta_rad must be in [0, pi], got {self.beta_rad}")
        if not 0.0 <= self.gamma_min_rad < self.gamma_max_rad <= math.pi:
            raise InputError(
                "ParallelGripper: need 0 <= gamma_min_rad < gamma_max_rad <= pi, "
                f"got [{self.gamma_min_rad}, {self.gamma_max_rad}]"
            )
        lo, hi = self.length_range_mm
        if hi <= 0.0:
            raise InputError(
                f"ParallelGripper: no positive piece length fits (L range [{lo:.3f}, {hi:.3f}] mm); "
                "check D1, D2, D3 and beta"
            )

    # ------------------------------------------------------------------ range
    @property
    def _offset_mm(self) -> float:
        """``D1 - 2 D3 cos(beta)``: the length at gamma = 90 deg, mm."""
        return self.d1_mm - 2.0 * self.d3_mm * math.cos(self.beta_rad)

    def length_for_gamma(self, gamma_rad: ArrayLike) -> float | NDArray[np.float64]:
        """``L = D1 - 2 D3 cos(beta) - D2 cos(gamma)``, mm (shape of ``gamma_rad``)."""
        g = np.asarray(gamma_rad, dtype=np.float64)
        out = self._offset_mm - self.d2_mm * np.cos(g)
        return float(out) if out.ndim == 0 else out

    @property
    def length_range_mm(self) -> tuple[float, float]:
        """``(L_min, L_max)``, mm: lengths reachable within the gamma limits (L_min clipped at 0)."""
        lo = float(self.length_for_gamma(self.gamma_min_rad))
        hi = float(self.length_for_gamma(self.gamma_max_rad))
        return max(lo, 0.0), hi

    def can_grip(self, length_mm: ArrayLike) -> bool | NDArray[np.bool_]:
        """True where a piece of ``length_mm`` (finite, mm) is inside :attr:`length_range_mm`; NaN is False."""
        L = np.asarray(length_mm, dtype=np.float64)
        lo, hi = self.length_range_mm
        ok = np.isfinite(L) & (L > 0.0) & (L >= lo) & (L <= hi)
        return bool(ok) if ok.ndim == 0 else ok

    # ------------------------------------------------------------------ the published formulas
    def gamma_for_length(self, length_mm: ArrayLike) -> float | NDArray[np.float64]:
        """``gamma = acos((D1 - 2 D3 cos(beta) - L) / D2)``, radians in [gamma_min, gamma_max].

        Parameters
        ----------
        length_mm : float or array_like, shape (N,)
            Piece length(s) ``L``, mm.

        Returns
        -------
        float or ndarray, shape (N,)
            ``gamma``, radians.

        Raises
        ------
        GripperRangeError
            A length is outside :attr:`length_range_mm` (too short or too long for the fingers).
        InputError
            A length is NaN, infinite or not positive.
        """
        L = self._check(length_mm)
        c = np.clip((self._offset_mm - L) / self.d2_mm, -1.0, 1.0)  # clip: rounding only, range checked
        g = np.clip(np.arccos(c), self.gamma_min_rad, self.gamma_max_rad)
        return float(g) if g.ndim == 0 else g

    def height_for_length(self, length_mm: ArrayLike) -> float | NDArray[np.float64]:
        """``H = D2 sin(gamma) + D3 sin(beta) + l`` for a piece of length ``L``, mm.

        Same parameters and errors as :meth:`gamma_for_length`.
        """
        g = np.asarray(self.gamma_for_length(length_mm), dtype=np.float64)
        h = self.d2_mm * np.sin(g) + self.d3_mm * math.sin(self.beta_rad) + self.l_mm
        return float(h) if h.ndim == 0 else h

    def _check(self, length_mm: ArrayLike) -> NDArray[np.float64]:
        try:
            L = np.asarray(length_mm, dtype=np.float64)
        except (TypeError, ValueError):
            raise InputError(f"piece length: expected a number or an array of numbers, got {length_mm!r}") from None
        if L.ndim > 1:
            raise InputError(f"piece length: expected a scalar or shape (N,), got shape {L.shape}")
        bad = ~np.isfinite(L) | (L <= 0.0)
        if np.any(bad):
            first = float(L[bad][0]) if L.ndim else float(L)
            raise InputError(f"piece length must be finite and > 0 mm, got {first}")
        lo, hi = self.length_range_mm
        # A tolerance of 1e-9 mm so that the ends of the range themselves are accepted after rounding.
        out = (L < lo - 1e-9) | (L > hi + 1e-9)
        if np.any(out):
            first = float(L[out][0]) if L.ndim else float(L)
            side = "short" if first < lo else "long"
            raise GripperRangeError(
                f"piece length {first:.2f} mm is too {side} for the gripper: it grasps {lo:.2f} to {hi:.2f} mm "
                f"(gamma in [{math.degrees(self.gamma_min_rad):.1f}, {math.degrees(self.gamma_max_rad):.1f}] deg)",
                first,
                (lo, hi),
            )
        return L
