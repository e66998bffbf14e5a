"""Where a rig's beams put their spots, and how a camera sees them (the forward model shared
by the estimators, the bounds and the simulator)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from laserkit.camera import CameraModel
from laserkit.errors import EstimationError, InputError
from laserkit.geometry import Plane, closest_points_between_lines
from laserkit.markers.rig import BeamRig
from laserkit.markers.wall import beam_hits_plane, normal_from_angles, normal_jacobian

__all__ = ["spot_points", "predict_pixels", "predict_pixels_jacobian", "ray_beam_points"]


def spot_points(rig: BeamRig, plane: Plane) -> NDArray[np.float64]:
    """3D spots (M, 3) of the rig's beams on a plane, both in the rig's camera frame."""
    pts, _ = beam_hits_plane(rig.origins, rig.directions, plane.normal, plane.distance_mm, names=rig.names)
    return pts


def predict_pixels(camera: CameraModel, rig: BeamRig, plane: Plane) -> NDArray[np.float64]:
    """Image positions (M, 2) px of the rig's spots on ``plane`` (the camera's frame)."""
    pts = spot_points(rig, plane)
    if np.any(pts[:, 2] <= 0):
        k = int(np.flatnonzero(pts[:, 2] <= 0)[0])
        raise EstimationError(f"beam {rig.names[k]} meets the wall behind the camera")
    return camera.project(pts)


def predict_pixels_jacobian(camera: CameraModel, origins: NDArray, directions: NDArray, params: NDArray
                            ) -> tuple[NDArray, NDArray]:
    """Pixels (M, 2) and their Jacobian (M, 2, 3) w.r.t. (theta_x, theta_y, distance_mm).

    With ``t = (d - n.o) / (n.b)``: ``dt/dd = 1 / (n.b)`` and ``dt/dn = -X / (n.b)``.
    """
    n = normal_from_angles(params[0], params[1])
    dn = normal_jacobian(params[0], params[1])
    nb = directions @ n
    if np.any(nb <= 1e-12):
        raise EstimationError("a beam is parallel to the wall or points away from it")
    t = (params[2] - origins @ n) / nb
    if np.any(t <= 0):
        raise EstimationError("a beam meets the wall behind its origin")
    X = origins + t[:, None] * directions
    if np.any(X[:, 2] <= 0):
        raise EstimationError("a beam meets the wall behind the camera")
    uv, Jp = camera.project_jacobian_raw(X)
    dt = np.empty((X.shape[0], 1, 3))
    dt[:, 0, :2] = -(X @ dn) / nb[:, None]
    dt[:, 0, 2] = 1.0 / nb
    # dX/dparams = b dt^T (rank one per beam), so d(uv)/dparams = (Jp b) dt^T.
    return uv, (Jp @ directions[:, :, None]) * dt


def ray_beam_points(camera: CameraModel, origins: NDArray, directions: NDArray, pixels: NDArray
                    ) -> tuple[NDArray, NDArray]:
    """For each beam and its observed spot pixel, the point on the beam closest to the pixel's
    ray, and that distance reprojected to pixels (how far the spot is from the beam's image).

    Returns
    -------
    points : ndarray, shape (M, 3)
        On the beams, camera frame, mm.
    off_beam_px : ndarray, shape (M,)
        Distance in the image between the observed spot and the projection of that point.
    """
    rays = camera.unproject(pixels)
    try:
        _, pts, _ = closest_points_between_lines(np.zeros(3), rays, origins, directions)
    except InputError:
        raise EstimationError("a beam is seen along a camera ray (its spot gives no depth)") from None
    if np.any(pts[:, 2] <= 0):
        return pts, np.full(pts.shape[0], np.inf)
    off = np.linalg.norm(camera.project(pts) - pixels, axis=1)
    return pts, off
