"""Camera files: ROS ``camera_info`` YAML as written by ROS camera_calibration.

::

    image_width: 640
    image_height: 480
    camera_name: left
    camera_matrix: {rows: 3, cols: 3, data: [fx, 0, cx, 0, fy, cy, 0, 0, 1]}
    distortion_model: plumb_bob
    distortion_coefficients: {rows: 1, cols: 5, data: [k1, k2, p1, p2, k3]}
    rectification_matrix: {rows: 3, cols: 3, data: [1, 0, 0, 0, 1, 0, 0, 0, 1]}
    projection_matrix: {rows: 3, cols: 4, data: [fx, 0, cx, 0, 0, fy, cy, 0, 0, 0, 1, 0]}
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Any

import numpy as np

from laserkit._fileio import atomic_write_text, dump_yaml, load_yaml_mapping
from laserkit.camera.model import CameraModel
from laserkit.errors import InputError

__all__ = ["load_camera", "save_camera", "camera_from_dict", "camera_to_dict"]

_REQUIRED = ("image_width", "image_height", "camera_matrix", "distortion_coefficients")


def _matrix(data: dict[str, Any], key: str, rows: int, cols: int, source: str) -> np.ndarray:
    m = data.get(key)
    if not isinstance(m, dict):
        raise InputError(f"{source}: key '{key}' must be a mapping with rows, cols, data")
    if "data" not in m:
        raise InputError(f"{source}: key '{key}.data' is missing")
    values = m["data"]
    if not isinstance(values, list):
        raise InputError(f"{source}: key '{key}.data' must be a list, got {type(values).__name__}")
    r, c = m.get("rows", rows), m.get("cols", cols)
    if (r, c) != (rows, cols) or len(values) != rows * cols:
        raise InputError(
            f"{source}: key '{key}': expected a {rows}x{cols} matrix ({rows * cols} values), "
            f"got rows={r}, cols={c} with {len(values)} values"
        )
    try:
        a = np.array(values, dtype=np.float64).reshape(rows, cols)
    except (TypeError, ValueError):
        raise InputError(f"{source}: key '{key}.data' holds non-numeric values") from None
    if not np.all(np.isfinite(a)):
        raise InputError(f"{source}: key '{key}.data' holds NaN or infinite values")
    return a


def camera_from_dict(data: dict[str, Any], source: str = "camera") -> CameraModel:
    """Build a :class:`CameraModel` from a camera_info mapping, naming ``source`` in errors."""
    if not isinstance(data, dict):
        raise InputError(f"{source}: expected a camera_info mapping, got {type(data).__name__}")
    for key in _REQUIRED:
        if key not in data:
            raise InputError(f"{source}: missing key '{key}'")
    w, h = data["image_width"], data["image_height"]
    for key, v in (("image_width", w), ("image_height", h)):
        if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
            raise InputError(f"{source}: key '{key}' must be a positive integer, got {v!r}")
    model = data.get("distortion_model", "plumb_bob")
    if model not in ("plumb_bob", "rational_polynomial"):
        raise InputError(f"{source}: key 'distortion_model': only plumb_bob is supported, got {model!r}")
    K = _matrix(data, "camera_matrix", 3, 3, source)
    dc = data["distortion_coefficients"]
    if not isinstance(dc, dict) or not isinstance(dc.get("data"), list):
        raise InputError(f"{source}: key 'distortion_coefficients.data' must be a list")
    n = len(dc["data"])
    if n not in (4, 5) and not (model == "rational_polynomial" and n == 8):
        raise InputError(f"{source}: key 'distortion_coefficients': expected 5 values (k1 k2 p1 p2 k3), got {n}")
    dist = _matrix(data, "distortion_coefficients", 1, n, source).ravel()
    if n == 8:
        if np.any(dist[5:] != 0):
            raise InputError(f"{source}: key 'distortion_coefficients': rational model terms are not supported")
        dist = dist[:5]
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if fx <= 0 or fy <= 0:
        raise InputError(f"{source}: key 'camera_matrix': focal length must be > 0, got fx={fx}, fy={fy}")
    if abs(K[0, 1]) > 1e-9 * fx or np.any(K[2] != [0, 0, 1]) or K[1, 0] != 0:
        raise InputError(f"{source}: key 'camera_matrix': expected [[fx,0,cx],[0,fy,cy],[0,0,1]] (no skew)")
    for key in ("rectification_matrix", "projection_matrix"):
        if key in data:
            _matrix(data, key, 3, 3 if key == "rectification_matrix" else 4, source)
    name = str(data.get("camera_name", "camera"))
    try:
        return CameraModel(w, h, fx, fy, cx, cy, dist, name)
    except InputError as exc:
        raise InputError(f"{source}: {exc}") from None


def camera_to_dict(camera: CameraModel) -> dict[str, Any]:
    """The camera_info mapping of ``camera``."""
    K = camera.K
    P = np.hstack([K, np.zeros((3, 1))])
    return {
        "image_width": camera.width,
        "image_height": camera.height,
        "camera_name": camera.name,
        "camera_matrix": {"rows": 3, "cols": 3, "data": [float(v) for v in K.ravel()]},
        "distortion_model": "plumb_bob",
        "distortion_coefficients": {"rows": 1, "cols": 5, "data": [float(v) for v in camera.dist]},
        "rectification_matrix": {"rows": 3, "cols": 3, "data": [float(v) for v in np.eye(3).ravel()]},
        "projection_matrix": {"rows": 3, "cols": 4, "data": [float(v) for v in P.ravel()]},
    }


def load_camera(path: str | os.PathLike[str]) -> CameraModel:
    """Load a camera_info YAML file.

    Raises
    ------
    InputError
        Naming the file and the key that is missing or wrong.
    """
    data = load_yaml_mapping(path, "camera file")
    return camera_from_dict(data, str(Path(path)))


def save_camera(camera: CameraModel, path: str | os.PathLike[str], extra: dict[str, Any] | None = None) -> Path:
    """Write ``camera`` as camera_info YAML (atomically); ``extra`` keys are appended
    (e.g. calibration statistics, with units in their names)."""
    data = camera_to_dict(camera)
    if extra:
        data.update(extra)
    return atomic_write_text(path, dump_yaml(data))
