"""Cameras of the three published systems, and lens/working-distance helpers."""

from __future__ import annotations

import math

import numpy as np

from laserkit.camera.model import CameraModel
from laserkit.errors import InputError

__all__ = [
    "inspect_camera",
    "webcam_camera",
    "mono_camera",
    "camera_preset",
    "PRESETS",
    "working_distance_mm",
    "pixel_footprint_mm",
    "focal_px",
]


def focal_px(focal_length_mm: float, pixel_pitch_um: float) -> float:
    """Focal length in pixels from the lens focal length and the pixel pitch."""
    if focal_length_mm <= 0 or pixel_pitch_um <= 0:
        raise InputError(f"focal length and pixel pitch must be > 0, got {focal_length_mm}, {pixel_pitch_um}")
    return focal_length_mm / (pixel_pitch_um * 1e-3)


def inspect_camera(name: str = "inspect") -> CameraModel:
    """The projection-marker camera: 2592x1944, f = 12 mm, 40.8 x 31.2 deg field of view.

    The focal length in pixels follows from the published field of view (1296 / tan 20.4 deg =
    3485 px horizontally, 972 / tan 15.6 deg = 3479 px vertically; a 2/3 inch sensor with about
    3.45 um pixels gives 12 mm / 3.45 um = 3478 px, consistent). Square pixels are assumed with
    the mean, and a machine-vision lens's small barrel distortion.
    """
    fx = 0.5 * (1296.0 / math.tan(math.radians(20.4)) + 972.0 / math.tan(math.radians(15.6)))
    return CameraModel(2592, 1944, fx, fx, 1295.5, 971.5, np.array([-0.05, 0.08, 0.0, 0.0, 0.0]), name)


def webcam_camera(name: str = "webcam") -> CameraModel:
    """A 640x480 webcam of the Microsoft LifeCam HD-3000 class (about 68.5 deg diagonal FOV)."""
    # Diagonal 800 px over 68.5 deg: f = 400 / tan(34.25 deg) = 587 px.
    f = 400.0 / math.tan(math.radians(34.25))
    return CameraModel(640, 480, f, f, 319.5, 239.5, np.array([0.08, -0.20, 0.0, 0.0, 0.0]), name)


def mono_camera(name: str = "mono") -> CameraModel:
    """The 640x480 mono USB camera of the profiler: 5.6 um pixels and a 4 mm lens (f = 714 px),
    with the strong barrel distortion typical of a short lens."""
    f = focal_px(4.0, 5.6)
    return CameraModel(640, 480, f, f, 319.5, 239.5, np.array([-0.25, 0.09, 0.0, 0.0, -0.01]), name)


PRESETS = {
    "inspect-2592": inspect_camera,
    "webcam-640": webcam_camera,
    "mono-640": mono_camera,
}


def camera_preset(name: str) -> CameraModel:
    """A preset camera by name: one of :data:`PRESETS` (``inspect-2592``, ``webcam-640``, ``mono-640``)."""
    try:
        return PRESETS[name]()
    except KeyError:
        raise InputError(f"unknown camera preset {name!r}; choose from {sorted(PRESETS)}") from None


def working_distance_mm(
    focal_length_mm: float,
    object_size_mm: tuple[float, float],
    sensor_size_mm: tuple[float, float],
) -> float:
    """Working distance for an object to fill the sensor (the laser-triangulation design rule).

    ``WD = FL * max((Obj_w + CCD_w) / CCD_w, (Obj_h + CCD_h) / CCD_h)``

    Parameters
    ----------
    focal_length_mm : float
        Lens focal length, mm.
    object_size_mm : (float, float)
        Width and height of the largest object to see, mm.
    sensor_size_mm : (float, float)
        Width and height of the sensor, mm (pixels times pitch).
    """
    ow, oh = object_size_mm
    cw, ch = sensor_size_mm
    if min(focal_length_mm, cw, ch) <= 0 or min(ow, oh) < 0:
        raise InputError(
            f"working_distance_mm: sizes must be positive, got FL={focal_length_mm}, "
            f"object={object_size_mm}, sensor={sensor_size_mm}"
        )
    return float(focal_length_mm * max((ow + cw) / cw, (oh + ch) / ch))


def pixel_footprint_mm(camera: CameraModel, distance_mm: float) -> tuple[float, float]:
    """Size (x, y) in mm that one pixel covers on a fronto-parallel plane at ``distance_mm``,
    at the image centre."""
    if distance_mm <= 0:
        raise InputError(f"distance_mm must be > 0, got {distance_mm}")
    return distance_mm / camera.fx, distance_mm / camera.fy
