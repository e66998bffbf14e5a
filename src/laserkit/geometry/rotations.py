"""Rotation helpers on :class:`scipy.spatial.transform.Rotation` (radians throughout)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from laserkit.geometry._validate import as_array, as_vector

__all__ = [
    "rot_x",
    "rot_y",
    "rot_z",
    "matrix_from_rotvec",
    "rodrigues",
    "rotvec_from_matrix",
    "matrix_from_euler",
    "euler_from_matrix",
    "rotation_angle",
    "orthonormalize",
    "rotation_between",
    "skew",
    "left_jacobian",
]


def rot_x(angle_rad: float) -> NDArray[np.float64]:
    """3x3 rotation about x by ``angle_rad`` (right hand)."""
    return Rotation.from_rotvec([angle_rad, 0.0, 0.0]).as_matrix()


def rot_y(angle_rad: float) -> NDArray[np.float64]:
    """3x3 rotation about y by ``angle_rad`` (right hand)."""
    return Rotation.from_rotvec([0.0, angle_rad, 0.0]).as_matrix()


def rot_z(angle_rad: float) -> NDArray[np.float64]:
    """3x3 rotation about z by ``angle_rad`` (right hand)."""
    return Rotation.from_rotvec([0.0, 0.0, angle_rad]).as_matrix()


def matrix_from_rotvec(rotvec: ArrayLike) -> NDArray[np.float64]:
    """3x3 matrix from a rotation vector (axis times angle in radians), shape (3,)."""
    return Rotation.from_rotvec(as_vector(rotvec, 3, "rotvec")).as_matrix()


def rodrigues(rotvec: NDArray[np.float64]) -> NDArray[np.float64]:
    """3x3 matrix of a rotation vector (3,) or a batch (N, 3) -> (N, 3, 3), without validation
    (non-finite vectors give NaN matrices), for the inner loops of small solvers.

    scipy's ``Rotation`` costs about 27 us per batch call (scipy 1.17 on the benchmark
    machine), half of Rodrigues' formula written in numpy (about 20 array operations).
    """
    return Rotation.from_rotvec(rotvec).as_matrix()


def rotvec_from_matrix(R: ArrayLike) -> NDArray[np.float64]:
    """Rotation vector, shape (3,), of a 3x3 rotation matrix."""
    return Rotation.from_matrix(as_array(R, (3, 3), "R")).as_rotvec()


def matrix_from_euler(seq: str, angles_rad: ArrayLike) -> NDArray[np.float64]:
    """3x3 matrix from Euler angles (scipy ``seq``: lower case extrinsic, upper case intrinsic)."""
    return Rotation.from_euler(seq, np.asarray(angles_rad, dtype=float)).as_matrix()


def euler_from_matrix(seq: str, R: ArrayLike) -> NDArray[np.float64]:
    """Euler angles (radians) of a 3x3 rotation matrix for scipy's ``seq``."""
    return Rotation.from_matrix(as_array(R, (3, 3), "R")).as_euler(seq)


def rotation_angle(R: ArrayLike) -> float:
    """Angle (radians, in [0, pi]) of the rotation ``R``; the angle between two rotations is
    ``rotation_angle(R1.T @ R2)``."""
    R = as_array(R, (3, 3), "R")
    c = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    return float(np.arccos(c))


def orthonormalize(R: ArrayLike) -> NDArray[np.float64]:
    """Nearest rotation matrix (Frobenius norm) to a 3x3 matrix, by SVD."""
    R = as_array(R, (3, 3), "R")
    U, _, Vt = np.linalg.svd(R)
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def rotation_between(a: ArrayLike, b: ArrayLike) -> NDArray[np.float64]:
    """Smallest rotation taking direction ``a`` to direction ``b`` (both shape (3,))."""
    a = as_vector(a, 3, "a")
    b = as_vector(b, 3, "b")
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    rot, _ = Rotation.align_vectors(b[None, :], a[None, :])
    return rot.as_matrix()


def skew(v: ArrayLike) -> NDArray[np.float64]:
    """Cross-product matrix ``[v]x`` with ``skew(v) @ w == cross(v, w)``."""
    x, y, z = as_vector(v, 3, "v")
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def left_jacobian(rotvec: ArrayLike) -> NDArray[np.float64]:
    """SO(3) left Jacobian (3, 3) at ``rotvec``: a small change ``d`` of the rotation vector
    turns the rotation by ``left_jacobian(rotvec) @ d`` about the fixed axes, that is
    ``Exp(rotvec + d) ~ Exp(J d) Exp(rotvec)``. Maps a rotation vector's covariance to that of
    small rotations about the reference frame's axes (``J C J^T``); the identity at zero.
    scipy's ``Rotation`` has no Jacobians."""
    phi = as_vector(rotvec, 3, "rotvec")
    th = float(np.linalg.norm(phi))
    K = skew(phi)
    if th < 1e-6:  # series: I + K/2 + K^2/6
        return np.eye(3) + 0.5 * K + K @ K / 6.0
    return np.eye(3) + (1.0 - np.cos(th)) / th**2 * K + (th - np.sin(th)) / th**3 * (K @ K)
