"""The objective view's joint model: the parameter vector, the observations, the residuals,
and the result type.

Parameters (camera 1's frame, mm and radians)::

    x = [theta_x, theta_y, distance_mm,   # the wall (see markers.wall)
         rotvec (3),                      # rotation of cam1_from_cam2
         t_mm (3)]                        # camera 2's centre
"""


from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from laserkit.camera import CameraModel
from laserkit.errors import InputError
from laserkit.geometry import Plane, Pose, left_jacobian
from laserkit.laser.spots import Spot
from laserkit.markers._batch import BatchModel
from laserkit.markers.rig import BeamRig
from laserkit.markers.subject import AssignedSpot, SubjectView
from laserkit.markers.wall import (
    params_from_plane,
)

__all__ = [
    "small_rotation_std_rad","ObjectiveView", "Observations", "joint_residuals", "pose_from_params", "params_from_pose"]

_STEPS = np.array([1e-7, 1e-7, 1e-4, 1e-7, 1e-7, 1e-7, 1e-4, 1e-4, 1e-4])

def small_rotation_std_rad(cov: NDArray, rotvec: NDArray) -> NDArray[np.float64]:
    """Standard deviations (3,) of small rotations about the reference axes, from the
    covariance (9, 9) of the joint parameters whose entries 3:6 are the rotation vector
    ``rotvec``: the rotation vector's own components differ from them by the SO(3) left
    Jacobian (20 % at 60 deg for the axes across the rotation). An unobservable component
    (infinite variance) stays infinite."""
    c = np.asarray(cov, float)[3:6, 3:6]
    if not np.all(np.isfinite(c)):
        return np.sqrt(np.maximum(np.diag(c), 0.0))
    Jl = left_jacobian(rotvec)
    return np.sqrt(np.maximum(np.diag(Jl @ c @ Jl.T), 0.0))


def pose_from_params(x: NDArray) -> Pose:
    """``cam1_from_cam2`` from the parameter vector."""
    return Pose.from_rotvec(x[3:6], x[6:9], "cam1", "cam2")


def params_from_pose(plane: Plane, cam1_from_cam2: Pose) -> NDArray[np.float64]:
    """The parameter vector of a wall plane (camera 1 frame) and a pose."""
    return np.concatenate([params_from_plane(plane), cam1_from_cam2.rotvec, cam1_from_cam2.t_mm])


@dataclass(frozen=True)
class Observations:
    """Assigned spot pixels for the joint model.

    Each group is (beam indices into its rig, pixels (K, 2), sigmas (K,)):

    - ``c1_own``: camera 1's beams seen by camera 1;
    - ``c1_other``: camera 2's beams seen by camera 1;
    - ``c2_own``: camera 2's beams seen by camera 2 (fusion);
    - ``c2_other``: camera 1's beams seen by camera 2 (fusion).
    """

    c1_own: tuple[NDArray, NDArray, NDArray]
    c1_other: tuple[NDArray, NDArray, NDArray]
    c2_own: tuple[NDArray, NDArray, NDArray] | None = None
    c2_other: tuple[NDArray, NDArray, NDArray] | None = None

    def count(self) -> int:
        return sum(len(g[0]) for g in (self.c1_own, self.c1_other, self.c2_own, self.c2_other) if g is not None)


def _empty() -> tuple[NDArray, NDArray, NDArray]:
    return np.zeros(0, int), np.zeros((0, 2)), np.zeros(0)


def _hits(o: NDArray, b: NDArray, n: NDArray, d: float) -> NDArray | None:
    nb = b @ n
    if np.any(nb <= 1e-9):
        return None
    t = (d - o @ n) / nb
    if np.any(t <= 0):
        return None
    return o + t[:, None] * b


def _rotvec_matrix(r: NDArray) -> NDArray:
    """Rodrigues for one rotation vector with scalar maths (the solver's hot path)."""
    x, y, z = float(r[0]), float(r[1]), float(r[2])
    th2 = x * x + y * y + z * z
    if th2 < 1e-16:
        s, c = 1.0, 0.5
    else:
        th = th2**0.5
        s, c = np.sin(th) / th, (1.0 - np.cos(th)) / th2
    return np.array([
        [1.0 - c * (y * y + z * z), c * x * y - s * z, c * x * z + s * y],
        [c * x * y + s * z, 1.0 - c * (x * x + z * z), c * y * z - s * x],
        [c * x * z - s * y, c * y * z + s * x, 1.0 - c * (x * x + y * y)],
    ])


class _Problem:
    """The joint model's observations packed into arrays once, so that a residual evaluation
    is a handful of vectorised operations (it runs thousands of times per frame)."""

    def __init__(self, cam1: CameraModel, rig1: BeamRig, rig2: BeamRig, obs: Observations,
                 cam2: CameraModel | None = None) -> None:
        self.cam1, self.cam2 = cam1, cam2
        i1, uv1, s1 = obs.c1_own
        i2, uv2, s2 = obs.c1_other
        self.o_own, self.b_own = rig1.origins[i1], rig1.directions[i1]
        self.o_oth, self.b_oth = rig2.origins[i2], rig2.directions[i2]
        self.uv_c1 = np.vstack([uv1.reshape(-1, 2), uv2.reshape(-1, 2)])
        self.w_c1 = 1.0 / np.concatenate([s1, s2])[:, None]
        self.n1 = len(i1)
        self.fused = obs.c2_own is not None or obs.c2_other is not None
        if self.fused:
            if cam2 is None:
                raise InputError("fused observations need camera 2's model")
            j1, vv1, t1 = obs.c2_own if obs.c2_own is not None else _empty()
            j2, vv2, t2 = obs.c2_other if obs.c2_other is not None else _empty()
            self.o_c2own, self.b_c2own = rig2.origins[j1], rig2.directions[j1]
            self.o_c2oth, self.b_c2oth = rig1.origins[j2], rig1.directions[j2]
            self.uv_c2 = np.vstack([vv1.reshape(-1, 2), vv2.reshape(-1, 2)])
            self.w_c2 = 1.0 / np.concatenate([t1, t2])[:, None]
            self.m1 = len(j1)
        self.size = 2 * (self.uv_c1.shape[0] + (self.uv_c2.shape[0] if self.fused else 0))

    def residuals(self, x: NDArray) -> NDArray:
        bad = np.full(self.size, np.inf)
        if not np.all(np.isfinite(x)):
            return bad
        cx_, sx_, cy_, sy_ = np.cos(x[0]), np.sin(x[0]), np.cos(x[1]), np.sin(x[1])
        n = np.array([sy_, -sx_ * cy_, cx_ * cy_])
        d = float(x[2])
        R = _rotvec_matrix(x[3:6])
        T = x[6:9]
        O = np.vstack([self.o_own, self.o_oth @ R.T + T])
        B = np.vstack([self.b_own, self.b_oth @ R.T])
        nb = B @ n
        if nb.min() <= 1e-9:
            return bad
        t = (d - O @ n) / nb
        X = O + t[:, None] * B
        if t.min() <= 0 or X[:, 2].min() <= 0:
            return bad
        r1 = ((self.cam1.project_raw(X) - self.uv_c1) * self.w_c1).ravel()
        if not self.fused:
            return r1
        n2 = R.T @ n
        d2 = d - float(n @ T)
        if d2 <= 0:
            return bad
        parts = []
        if self.m1:
            nb2 = self.b_c2own @ n2
            if nb2.min() <= 1e-9:
                return bad
            t2 = (d2 - self.o_c2own @ n2) / nb2
            if t2.min() <= 0:
                return bad
            parts.append(self.o_c2own + t2[:, None] * self.b_c2own)
        if len(self.o_c2oth):
            nb3 = self.b_c2oth @ n
            if nb3.min() <= 1e-9:
                return bad
            t3 = (d - self.o_c2oth @ n) / nb3
            if t3.min() <= 0:
                return bad
            parts.append((self.o_c2oth + t3[:, None] * self.b_c2oth - T) @ R)
        X2 = np.vstack(parts)
        if X2[:, 2].min() <= 0:
            return bad
        r2 = ((self.cam2.project_raw(X2) - self.uv_c2) * self.w_c2).ravel()  # type: ignore[union-attr]
        return np.concatenate([r1, r2])


def joint_residuals(
    x: NDArray, cam1: CameraModel, rig1: BeamRig, rig2: BeamRig, obs: Observations, cam2: CameraModel | None = None,
) -> NDArray[np.float64]:
    """Normalised reprojection residuals of all observations for parameters ``x`` (9,):
    camera 1's image first (its own beams, then camera 2's), then camera 2's (fused).

    Returns an array of infinities when a beam would miss the wall or a spot fall behind a
    camera (the solver rejects such steps).
    """
    return _Problem(cam1, rig1, rig2, obs, cam2).residuals(x)


@dataclass(frozen=True)
class ObjectiveView:
    """Camera 2's pose in camera 1's frame, and the wall.

    Attributes
    ----------
    cam1_from_cam2 : Pose
    plane : Plane
        The wall in camera 1's frame.
    params : ndarray, shape (9,)
    covariance : ndarray, shape (9, 9)
        Of ``params`` (inverse Fisher information for ``ml``).
    spots : tuple of AssignedSpot
    method : str
    fused : bool
        Camera 2's own image was used.
    chi2 : float
    dof : int
    """

    cam1_from_cam2: Pose
    plane: Plane
    params: NDArray[np.float64]
    covariance: NDArray[np.float64] = field(repr=False)
    spots: tuple[AssignedSpot, ...]
    method: str
    fused: bool
    chi2: float
    dof: int

    @property
    def position_mm(self) -> NDArray[np.float64]:
        return self.cam1_from_cam2.t_mm

    def position_std_mm(self) -> NDArray[np.float64]:
        return np.sqrt(np.maximum(np.diag(self.covariance)[6:9], 0.0))

    def rotation_std_rad(self) -> NDArray[np.float64]:
        """Standard deviations (3,) of small rotations of camera 2 about camera 1's axes."""
        return small_rotation_std_rad(self.covariance, self.params[3:6])

    def to_dict(self) -> dict[str, Any]:
        rx, ry, rz = Rotation.from_matrix(self.cam1_from_cam2.R).as_euler("xyz")
        return {
            "cam1_from_cam2": self.cam1_from_cam2.to_list(),
            "position_mm": [float(v) for v in self.position_mm],
            "rotation_xyz_deg": [float(np.degrees(a)) for a in (rx, ry, rz)],
            "plane": self.plane.to_dict(),
            # An unobservable component (camera 1 alone, camera 2 parallel to the wall) is None.
            "std": {"position_mm": [float(v) if np.isfinite(v) else None for v in self.position_std_mm()],
                    "rotation_deg": [float(np.degrees(v)) if np.isfinite(v) else None
                                     for v in self.rotation_std_rad()]},
            "spots": [s.to_dict() for s in self.spots],
            "method": self.method,
            "fused": self.fused,
            "chi2": self.chi2,
            "dof": self.dof,
        }


def _model(cam1: CameraModel, rig1: BeamRig, rig2: BeamRig, obs: Observations, cam2: CameraModel | None = None
           ) -> BatchModel:
    """The batched joint model of one set of observations."""
    i1, uv1, s1 = obs.c1_own
    i2, uv2, s2 = obs.c1_other
    m = BatchModel(cam1, rig1.origins[i1], rig1.directions[i1], uv1, 1.0 / s1,
                   rig2.origins[i2], rig2.directions[i2], uv2, 1.0 / s2)
    if cam2 is not None and (obs.c2_own is not None or obs.c2_other is not None):
        m.cam2 = cam2
        if obs.c2_own is not None:
            j, uv, sg = obs.c2_own
            m.o_c2own, m.b_c2own, m.uv_c2own, m.w_c2own = rig2.origins[j], rig2.directions[j], uv, 1.0 / sg
        if obs.c2_other is not None:
            j, uv, sg = obs.c2_other
            m.o_c2oth, m.b_c2oth, m.uv_c2oth, m.w_c2oth = rig1.origins[j], rig1.directions[j], uv, 1.0 / sg
    return m


def _spot_wall_points(cam1: CameraModel, spots: Sequence[Spot], plane: Plane) -> tuple[NDArray, NDArray]:
    """Where every spot's ray from camera 1 meets the wall, (N, 3) mm, and whether it does
    (N,) bool: once per frame, picked per assignment (undistortion is iterative)."""
    rays = cam1.unproject(np.array([[s.u, s.v] for s in spots]).reshape(-1, 2))
    nd = rays @ plane.normal
    meets = nd > 1e-9
    return rays * (plane.distance_mm / np.where(meets, nd, 1.0))[:, None], meets


def _own_group(sv: SubjectView, rig: BeamRig) -> tuple[NDArray, NDArray, NDArray]:
    idx = np.array([rig.names.index(s.beam) for s in sv.spots])
    uv = np.array([[s.u, s.v] for s in sv.spots])
    sig = np.array([s.sigma_px for s in sv.spots])
    return idx, uv, sig


def _spot_group(a: dict[int, int], spots: Sequence[Spot], floor: float) -> tuple[NDArray, NDArray, NDArray]:
    idx = np.array(sorted(a))
    uv = np.array([[spots[a[i]].u, spots[a[i]].v] for i in idx]).reshape(-1, 2)
    sig = np.sqrt(np.array([spots[a[i]].sigma_px for i in idx]) ** 2 + floor**2)
    return idx, uv, sig
