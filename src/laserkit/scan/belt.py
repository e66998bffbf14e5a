"""Calibration of the belt: its frame in the camera and its travel per encoder count.

Together with the camera's intrinsics (``laserkit calibrate camera``) and the sheet
(``laserkit calibrate sheet``) this completes the calibration of the laser-triangulation
profiler.

Belt frame (DESIGN.md): x across the belt, y the direction of travel, z up out of the belt
surface, origin on the belt surface. From a chessboard lying flat on the belt, seen before and
after the belt moved by a known number of encoder counts (:func:`calibrate_belt`):

* z = the board's normal turned up (the board frame's z points into the board, away from the
  camera, so ``z_belt = -R[:, 2]`` of ``cam_from_board``);
* y = the board's displacement between the two views, projected onto the belt plane;
* x = y x z (right-handed);
* origin = the board's first inner corner in the first view, lowered by the board's thickness;
* travel per count = the displacement's length / counts.

The board must not turn between the two views (checked: ``rotation_deg``).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from laserkit.camera.boards import Board, detect_board
from laserkit.camera.model import CameraModel
from laserkit.errors import EstimationError, InputError
from laserkit.geometry import Pose
from laserkit.triangulation.sheet import board_pose

__all__ = ["BeltCalibration", "belt_frame_from_board", "calibrate_belt", "MAX_BOARD_ROTATION_DEG"]

#: The board may turn by at most this much between the two views (it rides on the belt).
MAX_BOARD_ROTATION_DEG = 1.0


@dataclass(frozen=True)
class BeltCalibration:
    """Result of :func:`calibrate_belt`.

    Attributes
    ----------
    camera_from_belt : Pose
        ``cam_from_belt`` (belt frame at the first view).
    mm_per_count : float
        Belt travel per encoder count, mm.
    displacement_mm : float
        Board displacement between the views, mm.
    out_of_plane_mm : float
        Component of the displacement along the belt normal (should be ~0), mm.
    rotation_deg : float
        Rotation of the board between the views, degrees.
    """

    camera_from_belt: Pose
    mm_per_count: float
    displacement_mm: float
    out_of_plane_mm: float
    rotation_deg: float

    def to_dict(self) -> dict[str, Any]:
        return {"camera_from_belt": self.camera_from_belt.to_list(), "mm_per_count": self.mm_per_count,
                "displacement_mm": self.displacement_mm, "out_of_plane_mm": self.out_of_plane_mm,
                "rotation_deg": self.rotation_deg}


def belt_frame_from_board(cam_from_board: Pose, travel_cam: ArrayLike, *, board_thickness_mm: float = 0.0
                          ) -> Pose:
    """``cam_from_belt`` from a board lying on the belt and the travel direction.

    Parameters
    ----------
    cam_from_board : Pose
        The board's pose (``cv2.solvePnP``), mm.
    travel_cam : array_like, shape (3,)
        Direction of the belt's travel in the camera frame (projected onto the belt plane).
    board_thickness_mm : float
        The board's surface lies this far above the belt.

    Raises
    ------
    EstimationError
        The travel direction is (nearly) along the belt's normal.
    """
    z = -cam_from_board.R[:, 2]
    d = np.asarray(travel_cam, np.float64).reshape(3)
    y = d - (d @ z) * z
    if np.linalg.norm(y) < 1e-6 * max(np.linalg.norm(d), 1e-12):
        raise EstimationError("belt travel direction is along the belt normal: the board did not move along the belt")
    y /= np.linalg.norm(y)
    x = np.cross(y, z)
    origin = cam_from_board.t_mm - board_thickness_mm * z
    return Pose.from_rt(np.column_stack([x, y, z]), origin, "cam", "belt")


def calibrate_belt(
    image_before: str | os.PathLike[str] | ArrayLike,
    image_after: str | os.PathLike[str] | ArrayLike,
    camera: CameraModel,
    board: Board,
    counts: float,
    *,
    board_thickness_mm: float = 0.0,
) -> BeltCalibration:
    """Belt frame and travel per encoder count from two views of a board riding on the belt.

    Parameters
    ----------
    image_before, image_after : path or ndarray
        The board on the belt before and after the belt moved by ``counts`` encoder counts (the
        camera fixed).
    camera : CameraModel
    board : Chessboard or CharucoBoard
    counts : float
        Encoder counts between the views (> 0); 1 gives the displacement in mm.
    board_thickness_mm : float
        Height of the board's surface above the belt.

    Raises
    ------
    InputError
        Bad counts; unreadable images (named); no board (named).
    EstimationError
        The board turned between the views, or did not move.
    """
    if not counts > 0:
        raise InputError(f"counts: expected a positive number of encoder counts, got {counts!r}")
    views = ((image_before, _label(image_before, "before")), (image_after, _label(image_after, "after")))
    a, b = (board_pose(detect_board(img, board, label=lab), camera) for img, lab in views)
    rot = float(np.degrees(a.distance_to(b)[1]))
    if rot > MAX_BOARD_ROTATION_DEG:
        raise EstimationError(f"the board turned by {rot:.2f} deg between the views (at most "
                              f"{MAX_BOARD_ROTATION_DEG} deg): it must ride on the belt untouched")
    d = b.t_mm - a.t_mm
    if np.linalg.norm(d) < 1.0:
        raise EstimationError(f"the board moved by only {np.linalg.norm(d):.3f} mm between the views")
    pose = belt_frame_from_board(a, d, board_thickness_mm=board_thickness_mm)
    z = pose.R[:, 2]
    along = float(np.linalg.norm(d - (d @ z) * z))
    return BeltCalibration(pose, along / float(counts), float(np.linalg.norm(d)), float(d @ z), rot)


def _label(img: Any, default: str) -> str:
    return str(img) if isinstance(img, (str, os.PathLike)) else default
