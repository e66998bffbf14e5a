"""Loading the inputs that several commands share: cameras and rigs by file or preset name,
images with clear errors."""

from __future__ import annotations

from pathlib import Path

from laserkit.camera import PRESETS, CameraModel, camera_preset, load_camera
from laserkit.errors import InputError
from laserkit.markers.rig import RIG_PRESETS, BeamRig, load_rig, rig_preset

__all__ = ["camera_arg", "rig_arg"]


def camera_arg(value: str, name: str = "camera") -> CameraModel:
    """A camera from a camera_info YAML file, or a preset name (inspect-2592, webcam-640, mono-640)."""
    if value in PRESETS and not Path(value).exists():
        return camera_preset(value).with_(name=name)
    return load_camera(value)


def rig_arg(value: str, frame: str) -> BeamRig:
    """A beam rig from a YAML file, or a preset name (subject, objective)."""
    if value in RIG_PRESETS and not Path(value).exists():
        r = rig_preset(value)
        return BeamRig(r.beams, frame)
    if not Path(value).exists():
        raise InputError(f"{value}: beam rig file not found (or use a preset: {sorted(RIG_PRESETS)})")
    return load_rig(value, frame)
