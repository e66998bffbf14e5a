"""Cameras: the pinhole + Brown-Conrady model, camera files, presets and calibration."""

from laserkit.camera.camera_file import camera_from_dict, camera_to_dict, load_camera, save_camera
from laserkit.camera.model import CameraModel
from laserkit.camera.presets import (
    PRESETS,
    camera_preset,
    focal_px,
    inspect_camera,
    mono_camera,
    pixel_footprint_mm,
    webcam_camera,
    working_distance_mm,
)

__all__ = [
    "CameraModel",
    "load_camera",
    "save_camera",
    "camera_from_dict",
    "camera_to_dict",
    "PRESETS",
    "camera_preset",
    "focal_px",
    "inspect_camera",
    "webcam_camera",
    "mono_camera",
    "working_distance_mm",
    "pixel_footprint_mm",
]
