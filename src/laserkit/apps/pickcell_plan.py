"""Planning a pick on the moving belt: the earliest time the robot can close the gripper on a
measured piece inside the pick window (:func:`plan_intercept`), from the conveyor tracker, the
cell layout and the robot's motion-time model (the conveyor-tracking rule of
:mod:`laserkit.apps.pickcell`)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from laserkit.apps.conveyor import CellLayout, ConveyorTracker, MotionModel
from laserkit.apps.pickcell_sensor import MeasuredPiece
from laserkit.devices.abb_link import TargetPose

__all__ = ["Intercept", "plan_intercept"]


@dataclass(frozen=True)
class Intercept:
    """A planned pick.

    Attributes
    ----------
    t_close_s : float
        Cell time at which the jaws should close on the piece.
    center_belt_mm : ndarray, shape (3,)
        Predicted piece centre at ``t_close_s``, belt frame, mm.
    pick, hover : TargetPose
        Pick pose and the approach pose above it (base frame).
    approach_s, descent_s : float
        Predicted motion times (robot model), s.
    """

    t_close_s: float
    center_belt_mm: NDArray[np.float64]
    pick: TargetPose
    hover: TargetPose
    approach_s: float
    descent_s: float


def plan_intercept(
    piece: MeasuredPiece,
    *,
    tracker: ConveyorTracker,
    layout: CellLayout,
    motion: MotionModel,
    robot: TargetPose,
    now_s: float,
    overhead_s: float,
    slack_s: float,
    gripper_height_mm: float,
) -> Intercept | None:
    """The earliest feasible pick of a piece, or None if it would lie past the pick window.

    Solves ``t = max(t_window_start, now + overhead + T(robot -> hover(t)) + slack + overhead +
    T(hover(t) -> pick(t)))`` by fixed-point iteration (a contraction: the belt is much slower than
    the robot), where ``pick(t)`` is the pick pose at the piece's predicted position at ``t`` and
    ``T`` the motion model.
    """
    y0, y1 = layout.pick_window_mm
    t_ws = tracker.time_at(piece.encoder_mm + (y0 - piece.center_mm[1]))

    def poses(t: float) -> tuple[NDArray[np.float64], TargetPose, TargetPose]:
        c = piece.center_at(tracker.travel_at(t))
        pick = layout.pick_pose(c, piece.orientation_rad, piece.height_mm, gripper_height_mm, robot.rz_rad)
        return c, pick, layout.hover(pick)

    t = max(now_s, t_ws)
    ta = td = 0.0
    for _ in range(50):
        _, pick, hover = poses(t)
        ta = motion.duration_s(robot, hover, layout.approach_speed_mm_s)
        td = motion.duration_s(hover, pick, layout.descent_speed_mm_s)
        t_new = max(t_ws, now_s + overhead_s + ta + slack_s + overhead_s + td)
        if abs(t_new - t) < 1e-4:
            t = t_new
            break
        t = t_new
    c, pick, hover = poses(t)
    if c[1] > y1:
        return None
    return Intercept(t, c, pick, hover, ta, td)
