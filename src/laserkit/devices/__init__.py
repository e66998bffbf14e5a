"""Devices: serial transports, the Dynamixel servo driver, the AX-12 gripper, the ABB robot link."""

from laserkit.devices.abb_link import (
    AbbCommandError,
    AbbLink,
    LinkTiming,
    TargetPose,
)
from laserkit.devices.dynamixel import (
    DynamixelBus,
    Servo,
    ServoError,
    ServoStatus,
)
from laserkit.devices.gripper import (
    AxGripper,
    GripperConfig,
    GripperError,
)
from laserkit.devices.transport import (
    open_serial,
)

__all__ = [
    "open_serial",
    "DynamixelBus",
    "Servo",
    "ServoStatus",
    "ServoError",
    "AxGripper",
    "GripperConfig",
    "GripperError",
    "AbbLink",
    "TargetPose",
    "LinkTiming",
    "AbbCommandError",
]
