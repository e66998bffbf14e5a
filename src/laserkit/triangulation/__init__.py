"""Triangulation: ray-plane (laser sheet), two-view (stereo), laser-plane calibration."""

from laserkit.triangulation.sheet import (
    SheetCalibration,
    calibrate_sheet,
    load_sheet,
    save_sheet,
    triangulate_pixels,
)

__all__ = [
    "SheetCalibration",
    "calibrate_sheet",
    "load_sheet",
    "save_sheet",
    "triangulate_pixels",
]
