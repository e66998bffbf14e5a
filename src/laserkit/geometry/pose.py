"""Rigid transforms between named frames.

A :class:`Pose` named ``cam1_from_cam2`` maps points from frame ``cam2`` to frame ``cam1``:
``p_cam1 = cam1_from_cam2.apply(p_cam2)``. Composition reads right to left and refuses
mismatched frames: ``base_from_cam = base_from_tool @ tool_from_cam``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from laserkit.errors import InputError
from laserkit.geometry._validate import as_array, as_points, as_vector

__all__ = ["Pose", "FrameMismatchError"]

_ORTHO_TOL = 1e-6


class FrameMismatchError(InputError):
    """Two poses were composed whose frames do not chain."""


@dataclass(frozen=True)
class Pose:
    """A rigid transform ``dst_from_src`` as a 4x4 homogeneous matrix (mm).

    Parameters
    ----------
    matrix : ndarray, shape (4, 4)
        ``[[R, t], [0, 0, 0, 1]]`` with ``R`` a rotation and ``t`` in mm.
    dst : str
        Name of the frame points are mapped to.
    src : str
        Name of the frame points are mapped from.
    """

    matrix: NDArray[np.float64] = field(repr=False)
    dst: str
    src: str

    def __post_init__(self) -> None:
        m = as_array(self.matrix, (4, 4), f"Pose {self.dst}_from_{self.src}")
        if not np.allclose(m[3], [0.0, 0.0, 0.0, 1.0], atol=1e-12):
            raise InputError(f"Pose {self.dst}_from_{self.src}: last row must be [0, 0, 0, 1], got {m[3]}")
        R = m[:3, :3]
        err = np.abs(R.T @ R - np.eye(3)).max()
        if err > _ORTHO_TOL or np.linalg.det(R) < 0:
            raise InputError(
                f"Pose {self.dst}_from_{self.src}: rotation block is not a rotation "
                f"(|R^T R - I| = {err:.2g}, det = {np.linalg.det(R):.6f})"
            )
        if not self.dst or not self.src:
            raise InputError("Pose: frame names must be non-empty strings")
        m = m.copy()
        m.setflags(write=False)
        object.__setattr__(self, "matrix", m)

    # ------------------------------------------------------------------ constructors
    @classmethod
    def identity(cls, dst: str, src: str) -> Pose:
        """The identity transform between two frames that coincide."""
        return cls(np.eye(4), dst, src)

    @classmethod
    def from_rt(cls, R: ArrayLike, t_mm: ArrayLike, dst: str, src: str) -> Pose:
        """From a 3x3 rotation and a translation (mm), ``p_dst = R p_src + t``."""
        m = np.eye(4)
        m[:3, :3] = as_array(R, (3, 3), "R")
        m[:3, 3] = as_vector(t_mm, 3, "t_mm")
        return cls(m, dst, src)

    @classmethod
    def from_rotvec(cls, rotvec: ArrayLike, t_mm: ArrayLike, dst: str, src: str) -> Pose:
        """From a rotation vector (radians) and a translation (mm), e.g. OpenCV's rvec, tvec."""
        R = Rotation.from_rotvec(as_vector(np.ravel(rotvec), 3, "rotvec")).as_matrix()
        return cls.from_rt(R, np.ravel(t_mm), dst, src)

    # ------------------------------------------------------------------ parts
    @property
    def R(self) -> NDArray[np.float64]:
        """Rotation block, shape (3, 3)."""
        return self.matrix[:3, :3]

    @property
    def t_mm(self) -> NDArray[np.float64]:
        """Translation, shape (3,), mm: the origin of ``src`` expressed in ``dst``."""
        return self.matrix[:3, 3]

    @property
    def rotvec(self) -> NDArray[np.float64]:
        """Rotation vector (radians), shape (3,)."""
        return Rotation.from_matrix(self.R).as_rotvec()

    @property
    def name(self) -> str:
        """``"<dst>_from_<src>"``."""
        return f"{self.dst}_from_{self.src}"

    # ------------------------------------------------------------------ algebra
    def inverse(self) -> Pose:
        """``src_from_dst``."""
        R = self.R
        m = np.eye(4)
        m[:3, :3] = R.T
        m[:3, 3] = -R.T @ self.t_mm
        return Pose(m, self.src, self.dst)

    def __matmul__(self, other: Pose) -> Pose:
        if not isinstance(other, Pose):
            return NotImplemented
        if self.src != other.dst:
            raise FrameMismatchError(
                f"cannot compose {self.name} @ {other.name}: '{self.src}' != '{other.dst}'"
            )
        return Pose(self.matrix @ other.matrix, self.dst, other.src)

    def apply(self, points_src: ArrayLike) -> NDArray[np.float64]:
        """Map points from ``src`` to ``dst``.

        Parameters
        ----------
        points_src : array_like, shape (N, 3) or (3,)
            mm, frame ``src``.

        Returns
        -------
        ndarray, shape (N, 3)
            mm, frame ``dst``.
        """
        p = as_points(points_src, f"points_{self.src}")
        return p @ self.R.T + self.t_mm

    def rotate(self, vectors_src: ArrayLike) -> NDArray[np.float64]:
        """Rotate directions (no translation) from ``src`` to ``dst``, shape (N, 3)."""
        v = as_points(vectors_src, f"vectors_{self.src}")
        return v @ self.R.T

    def renamed(self, dst: str | None = None, src: str | None = None) -> Pose:
        """The same matrix with other frame names."""
        return Pose(self.matrix, dst or self.dst, src or self.src)

    def distance_to(self, other: Pose) -> tuple[float, float]:
        """(translation difference in mm, rotation difference in radians) to a pose between the
        same frames."""
        if (self.dst, self.src) != (other.dst, other.src):
            raise FrameMismatchError(f"cannot compare {self.name} with {other.name}")
        dt = float(np.linalg.norm(self.t_mm - other.t_mm))
        c = np.clip((np.trace(self.R.T @ other.R) - 1.0) / 2.0, -1.0, 1.0)
        return dt, float(np.arccos(c))

    def to_list(self) -> list[list[float]]:
        """The 4x4 matrix as nested lists (for JSON and YAML)."""
        return [[float(v) for v in row] for row in self.matrix]

    @classmethod
    def from_list(cls, rows: ArrayLike, dst: str, src: str, *, name: str | None = None) -> Pose:
        """From a 4x4 nested list, naming ``name`` in errors."""
        label = name or f"{dst}_from_{src}"
        m = as_array(rows, (4, 4), label)
        try:
            return cls(m, dst, src)
        except InputError as exc:
            raise InputError(f"{label}: {exc}") from None
