"""Array validators that say what shape they expected and what they got."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from laserkit.errors import InputError

__all__ = ["as_array", "as_points", "as_vector", "require_finite", "shape_str"]


def shape_str(shape: Sequence[int | str | None]) -> str:
    """Format an expected shape, ``None`` meaning any length: ``(N, 3)``."""
    parts = ["N" if s is None else str(s) for s in shape]
    return "(" + ", ".join(parts) + ("," if len(parts) == 1 else "") + ")"


def require_finite(a: NDArray[np.float64], name: str) -> NDArray[np.float64]:
    """Raise :class:`InputError` if ``a`` holds NaN or infinity."""
    if not np.all(np.isfinite(a)):
        bad = int(np.count_nonzero(~np.isfinite(a)))
        raise InputError(f"{name}: {bad} value(s) are NaN or infinite")
    return a


def as_array(
    x: ArrayLike,
    shape: Sequence[int | None],
    name: str,
    *,
    finite: bool = True,
) -> NDArray[np.float64]:
    """Convert ``x`` to a float64 array of the given shape.

    Parameters
    ----------
    x : array_like
        The input.
    shape : sequence of int or None
        Expected shape; ``None`` matches any length on that axis.
    name : str
        Name used in the error message.
    finite : bool
        Reject NaN and infinity.

    Raises
    ------
    InputError
        Naming ``name``, the shape expected and the shape got.
    """
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name}: expected a numeric array of shape {shape_str(shape)}: {exc}") from None
    if a.ndim != len(shape) or any(s is not None and s != n for s, n in zip(shape, a.shape, strict=True)):
        raise InputError(f"{name}: expected shape {shape_str(shape)}, got {tuple(a.shape)}")
    if finite:
        require_finite(a, name)
    return a


def as_points(x: ArrayLike, name: str = "points", dim: int = 3) -> NDArray[np.float64]:
    """Points as an (N, dim) float64 array; a single point of shape (dim,) becomes (1, dim)."""
    a = np.asarray(x, dtype=np.float64) if not isinstance(x, np.ndarray) else x.astype(np.float64, copy=False)
    if a.ndim == 1 and a.shape[0] == dim:
        a = a[None, :]
    return as_array(a, (None, dim), name)


def as_vector(x: ArrayLike, n: int, name: str) -> NDArray[np.float64]:
    """A length-``n`` float64 vector."""
    return as_array(x, (n,), name)
