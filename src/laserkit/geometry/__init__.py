"""Geometry: poses with named frames, rays, planes, intersections and fitting.

Depends on nothing else in laserkit (only numpy and scipy); never imports cv2 or matplotlib.
"""

from laserkit.geometry._validate import as_array, as_points, as_vector
from laserkit.geometry.fitting import PlaneFit, fit_plane, fit_plane_ransac
from laserkit.geometry.planes import Plane, intersect_rays_plane
from laserkit.geometry.pose import FrameMismatchError, Pose
from laserkit.geometry.rays import Rays, closest_points_between_lines, normalize
from laserkit.geometry.rotations import (
    euler_from_matrix,
    left_jacobian,
    matrix_from_euler,
    matrix_from_rotvec,
    orthonormalize,
    rodrigues,
    rot_x,
    rot_y,
    rot_z,
    rotation_angle,
    rotation_between,
    rotvec_from_matrix,
    skew,
)

__all__ = [
    "as_array",
    "as_points",
    "as_vector",
    "Pose",
    "FrameMismatchError",
    "Plane",
    "intersect_rays_plane",
    "PlaneFit",
    "fit_plane",
    "fit_plane_ransac",
    "Rays",
    "normalize",
    "closest_points_between_lines",
    "rot_x",
    "rot_y",
    "rot_z",
    "matrix_from_rotvec",
    "rotvec_from_matrix",
    "matrix_from_euler",
    "euler_from_matrix",
    "rotation_angle",
    "orthonormalize",
    "rodrigues",
    "rotation_between",
    "skew",
    "left_jacobian",
]
