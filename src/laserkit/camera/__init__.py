"""Cameras: the pinhole + Brown-Conrady model, camera files, presets and calibration."""

from laserkit.camera.boards import (
    BoardNotFoundError,
    CharucoBoard,
    Chessboard,
    Detection,
    board_pose,
    detect_board,
    detect_boards,
)
from laserkit.camera.calibration import CalibrationResult, calibrate_camera, calibrate_camera_images, save_calibration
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
from laserkit.camera.stereo import (
    StereoCalibrationResult,
    StereoRig,
    calibrate_stereo,
    calibrate_stereo_images,
    epipolar_distances,
    load_stereo,
    rectify,
    save_stereo,
)

__all__ = [
    "CameraModel",
    "Chessboard",
    "CharucoBoard",
    "Detection",
    "BoardNotFoundError",
    "detect_board",
    "detect_boards",
    "board_pose",
    "CalibrationResult",
    "calibrate_camera",
    "calibrate_camera_images",
    "save_calibration",
    "StereoRig",
    "StereoCalibrationResult",
    "load_stereo",
    "save_stereo",
    "calibrate_stereo",
    "calibrate_stereo_images",
    "epipolar_distances",
    "rectify",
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
