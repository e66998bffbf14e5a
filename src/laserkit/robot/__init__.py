"""Robots: DH chains, forward and inverse kinematics, arm and gripper models, hand-eye."""

from laserkit.robot.arm import (
    Arm,
    load_arm,
    published_arm,
    save_arm,
)
from laserkit.robot.dh import (
    DHChain,
    DHJoint,
    chain_from_rows,
    dh_matrix,
)
from laserkit.robot.gripper import (
    GripperRangeError,
    ParallelGripper,
)
from laserkit.robot.hand_eye import (
    HandEyeResult,
    calibrate_hand_eye,
    measured_hand_eye,
)
from laserkit.robot.pointing import (
    PointingSolution,
    UnreachableError,
    point_beam,
)

__all__ = [
    "DHJoint",
    "DHChain",
    "dh_matrix",
    "chain_from_rows",
    "PointingSolution",
    "UnreachableError",
    "point_beam",
    "Arm",
    "published_arm",
    "load_arm",
    "save_arm",
    "HandEyeResult",
    "calibrate_hand_eye",
    "measured_hand_eye",
    "ParallelGripper",
    "GripperRangeError",
]
