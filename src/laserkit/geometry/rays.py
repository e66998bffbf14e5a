"""Rays: origins and unit directions, vectorised over N."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from laserkit.errors import InputError
from laserkit.geometry._validate import as_points

__all__ = ["Rays", "normalize", "closest_points_between_lines"]


def normalize(v: ArrayLike, name: str = "vectors") -> NDArray[np.float64]:
    """Unit vectors along the rows of ``v`` (shape (N, 3) or (3,), returned as given).

    Raises
    ------
    InputError
        If a row has zero length.
    """
    a = np.asarray(v, dtype=np.float64)
    n = np.linalg.norm(a, axis=-1, keepdims=True)
    if np.any(n <= 1e-300) or not np.all(np.isfinite(n)):
        raise InputError(f"{name}: zero-length or non-finite vector cannot be normalised")
    return a / n


@dataclass(frozen=True)
class Rays:
    """A bundle of rays ``X(t) = origin + t * direction``, t >= 0.

    Parameters
    ----------
    origins : ndarray, shape (N, 3)
        mm.
    directions : ndarray, shape (N, 3)
        Normalised on construction.
    """

    origins: NDArray[np.float64]
    directions: NDArray[np.float64]

    def __post_init__(self) -> None:
        o = as_points(self.origins, "origins")
        d = normalize(as_points(self.directions, "directions"), "directions")
        if o.shape[0] == 1 and d.shape[0] > 1:
            o = np.broadcast_to(o, d.shape).copy()
        if o.shape != d.shape:
            raise InputError(f"Rays: origins {o.shape} and directions {d.shape} differ in shape")
        object.__setattr__(self, "origins", o)
        object.__setattr__(self, "directions", d)

    def __len__(self) -> int:
        return self.origins.shape[0]

    def at(self, t: ArrayLike) -> NDArray[np.float64]:
        """Points at parameters ``t`` (shape (N,)), shape (N, 3)."""
        return self.origins + np.asarray(t, dtype=np.float64)[:, None] * self.directions


def closest_points_between_lines(
    p1: ArrayLike, d1: ArrayLike, p2: ArrayLike, d2: ArrayLike, *, parallel_tol: float = 1e-12
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Closest points of pairs of lines ``p1 + s d1`` and ``p2 + t d2`` (vectorised).

    Parameters
    ----------
    p1, d1, p2, d2 : array_like, shape (N, 3) or (3,)
        Points on and directions of the two lines (directions need not be unit).
    parallel_tol : float
        Lines with ``|d1 x d2|^2 / (|d1|^2 |d2|^2)`` below this are reported as parallel.

    Returns
    -------
    q1, q2 : ndarray, shape (N, 3)
        Closest point on each line.
    s_t : ndarray, shape (N, 2)
        Line parameters of ``q1`` and ``q2``.

    Raises
    ------
    InputError
        If a pair of lines is parallel (no unique closest points).
    """
    p1, d1, p2, d2 = (as_points(x, n) for x, n in ((p1, "p1"), (d1, "d1"), (p2, "p2"), (d2, "d2")))
    p1, d1, p2, d2 = np.broadcast_arrays(p1, d1, p2, d2)
    w = p1 - p2
    a = np.einsum("ij,ij->i", d1, d1)
    b = np.einsum("ij,ij->i", d1, d2)
    c = np.einsum("ij,ij->i", d2, d2)
    d = np.einsum("ij,ij->i", d1, w)
    e = np.einsum("ij,ij->i", d2, w)
    den = a * c - b * b
    if np.any(den <= parallel_tol * a * c):
        raise InputError("closest_points_between_lines: lines are parallel, closest points are not unique")
    s = (b * e - c * d) / den
    t = (a * e - b * d) / den
    return p1 + s[:, None] * d1, p2 + t[:, None] * d2, np.stack([s, t], axis=1)
