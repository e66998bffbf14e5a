"""laserkit: laser-aided machine vision on robots.

Subpackages (dependencies point downward)::

    geometry      poses with named frames, rays, planes, fitting
    camera        camera model, camera files, calibration
    laser         laser light in images: spots, stripes
    triangulation ray-plane, two-view, laser-plane calibration
    markers       laser projection markers (inspect)
    scan          profiles -> point cloud -> height map -> pieces (pickcell)
    robot         kinematics, gripper, hand-eye
    devices       serial transports, Dynamixel, ABB link, cameras
    sim           scenes, renderer, emulated devices
    apps          the three systems wired end to end
    cli           the ``laserkit`` command
"""

from laserkit.errors import (
    CalibrationError,
    DeviceError,
    DeviceTimeoutError,
    EstimationError,
    InputError,
    LaserkitError,
    ProtocolError,
)

__version__ = "0.1.0"

__all__ = [
    "__version__",
    "LaserkitError",
    "InputError",
    "CalibrationError",
    "EstimationError",
    "DeviceError",
    "DeviceTimeoutError",
    "ProtocolError",
]
