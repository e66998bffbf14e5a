"""The scan manifest ``scan.yaml`` (DESIGN.md) of a scan folder.

::

    camera: camera.yaml              # camera_info YAML, relative to the folder
    sheet: sheet.yaml                # or a mapping {normal: [nx, ny, nz], distance_mm: d}
    camera_from_belt: [[...], [...], [...], [0, 0, 0, 1]]   # 4x4, mm, belt frame at frame 0
    step_mm: 0.26                    # belt travel between consecutive frames ...
    positions_mm: [0.0, 0.26, ...]   # ... or the travel of each frame (one of the two)
    frames: "frame_*.png"            # glob (sorted by name) or a list of files
    description: "..."               # optional

Frame numbers: when every file name matched by the glob holds a number (its last run of
digits), frame k is the file numbered ``first + k``; a gap in the numbering is a missing frame,
reported with the name it would have. ``step_mm`` gives frame k the travel ``k * step_mm``;
``positions_mm[k]`` is the travel of frame k (one entry per frame number). With a list of files,
frame k is the k-th entry and a listed file that does not exist is missing.
"""

from __future__ import annotations

import glob
import os
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from laserkit._fileio import atomic_write_text, dump_yaml, load_yaml_mapping
from laserkit.camera import CameraModel, load_camera
from laserkit.errors import InputError
from laserkit.geometry import Plane, Pose
from laserkit.triangulation.sheet import load_sheet, sheet_from_mapping

__all__ = ["ScanManifest", "FrameEntry", "load_manifest", "save_manifest", "MANIFEST_NAME", "MANIFEST_KEYS"]

MANIFEST_NAME = "scan.yaml"
MANIFEST_KEYS = ("camera", "sheet", "camera_from_belt", "step_mm", "positions_mm", "frames", "description")


@dataclass(frozen=True)
class FrameEntry:
    """One frame of a scan: its file (which may be missing), number and belt travel (mm)."""

    path: Path
    index: int
    travel_mm: float
    exists: bool


@dataclass(frozen=True, eq=False)
class ScanManifest:
    """A loaded scan manifest.

    Attributes
    ----------
    path : Path
        The manifest file.
    camera : CameraModel
    sheet : Plane
        Camera frame.
    camera_from_belt : Pose
        ``cam_from_belt`` at frame 0.
    frames : tuple of FrameEntry
        In frame order, including missing ones (``exists`` False).
    step_mm : float or None
    """

    path: Path
    camera: CameraModel
    sheet: Plane
    camera_from_belt: Pose
    frames: tuple[FrameEntry, ...]
    step_mm: float | None

    @property
    def root(self) -> Path:
        return self.path.parent

    @property
    def travel_mm(self) -> NDArray[np.float64]:
        """Travel of every frame (missing ones included), shape (F,), mm."""
        return np.array([f.travel_mm for f in self.frames])


def _number(name: str) -> int | None:
    m = re.findall(r"\d+", name)
    return int(m[-1]) if m else None


def _missing_name(example: Path, number: int) -> Path:
    runs = list(re.finditer(r"\d+", example.name))
    r = runs[-1]
    digits = f"{number:0{len(r.group())}d}"
    return example.with_name(example.name[: r.start()] + digits + example.name[r.end():])


def _frames(spec: Any, root: Path, src: str) -> list[tuple[Path, int, bool]]:
    """(path, frame index, exists) in frame order."""
    if isinstance(spec, str):
        pattern = spec if os.path.isabs(spec) else str(root / spec)
        found = sorted(Path(p) for p in glob.glob(pattern))
        if not found:
            raise InputError(f"{src}: key 'frames': no file matches {spec!r}")
        nums = [_number(p.name) for p in found]
        if all(n is not None for n in nums) and len(set(nums)) == len(nums):
            ints = [int(n) for n in nums if n is not None]
            first = min(ints)
            by_num = dict(zip(ints, found, strict=True))
            out = []
            for n in range(first, max(ints) + 1):
                p = by_num.get(n)
                out.append((p if p is not None else _missing_name(found[0], n), n - first, p is not None))
            return out
        return [(p, k, True) for k, p in enumerate(found)]
    if isinstance(spec, list) and spec and all(isinstance(s, str) for s in spec):
        paths = [Path(s) if os.path.isabs(s) else root / s for s in spec]
        return [(p, k, p.is_file()) for k, p in enumerate(paths)]
    raise InputError(f"{src}: key 'frames' must be a glob string or a non-empty list of file names, got {spec!r}")


def _number_value(v: Any, src: str, key: str) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not np.isfinite(v):
        raise InputError(f"{src}: key '{key}' must be a finite number, got {v!r}")
    return float(v)


def load_manifest(path: str | os.PathLike[str]) -> ScanManifest:
    """Load ``scan.yaml`` (give the file or its folder).

    Raises
    ------
    InputError
        Naming the file and key: missing or unknown keys, a camera or sheet file that is missing
        or malformed, a ``camera_from_belt`` that is not a 4x4 rigid transform, a bad step or
        positions list, frames that match nothing.
    """
    p = Path(path)
    if p.is_dir():
        p = p / MANIFEST_NAME
    src = str(p)
    data = load_yaml_mapping(p, "scan manifest")
    unknown = sorted(set(data) - set(MANIFEST_KEYS))
    if unknown:
        raise InputError(f"{src}: unknown key(s) {unknown}; a scan manifest has {list(MANIFEST_KEYS)}")
    for key in ("camera", "sheet", "camera_from_belt", "frames"):
        if key not in data:
            raise InputError(f"{src}: missing key '{key}'")
    root = p.parent
    cam_spec = data["camera"]
    if not isinstance(cam_spec, str):
        raise InputError(f"{src}: key 'camera' must be a camera file name, got {cam_spec!r}")
    cam_path = Path(cam_spec) if os.path.isabs(cam_spec) else root / cam_spec
    if not cam_path.is_file():
        raise InputError(f"{src}: key 'camera': camera file {cam_path} not found")
    camera = load_camera(cam_path)
    sh = data["sheet"]
    if isinstance(sh, str):
        sh_path = Path(sh) if os.path.isabs(sh) else root / sh
        if not sh_path.is_file():
            raise InputError(f"{src}: key 'sheet': sheet file {sh_path} not found")
        sheet = load_sheet(sh_path)
    elif isinstance(sh, dict):
        sheet = sheet_from_mapping(sh, f"{src}: key 'sheet'")
    else:
        raise InputError(f"{src}: key 'sheet' must be a sheet file name or a mapping {{normal, distance_mm}}, "
                         f"got {sh!r}")
    m = data["camera_from_belt"]
    try:
        arr = np.asarray(m, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{src}: key 'camera_from_belt' must be a 4x4 matrix of numbers") from None
    if arr.shape != (4, 4) or not np.all(np.isfinite(arr)):
        raise InputError(f"{src}: key 'camera_from_belt' must be a 4x4 matrix of finite numbers, got shape "
                         f"{arr.shape}")
    try:
        cam_from_belt = Pose(arr, "cam", "belt")
    except InputError as exc:
        raise InputError(f"{src}: key 'camera_from_belt': {exc}") from None
    has_step, has_pos = "step_mm" in data, "positions_mm" in data
    if has_step == has_pos:
        raise InputError(f"{src}: give exactly one of 'step_mm' and 'positions_mm'")
    entries = _frames(data["frames"], root, src)
    step = None
    if has_step:
        step = _number_value(data["step_mm"], src, "step_mm")
        if step <= 0:
            raise InputError(f"{src}: key 'step_mm' must be > 0, got {step}")
        travel = [step * k for _, k, _ in entries]
    else:
        pos = data["positions_mm"]
        if not isinstance(pos, list) or not pos:
            raise InputError(f"{src}: key 'positions_mm' must be a non-empty list of numbers")
        vals = [_number_value(v, src, f"positions_mm[{i}]") for i, v in enumerate(pos)]
        need = max(k for _, k, _ in entries) + 1
        if len(vals) < need:
            raise InputError(f"{src}: key 'positions_mm' has {len(vals)} entries but the frames need {need}")
        travel = [vals[k] for _, k, _ in entries]
    frames = tuple(FrameEntry(pth, k, float(t), ok) for (pth, k, ok), t in zip(entries, travel, strict=True))
    return ScanManifest(p, camera, sheet, cam_from_belt, frames, step)


def save_manifest(
    folder: str | os.PathLike[str],
    *,
    camera_file: str,
    sheet: str | Plane,
    camera_from_belt: Pose,
    frames: str = "frame_*.png",
    step_mm: float | None = None,
    positions_mm: Any = None,
    description: str | None = None,
) -> Path:
    """Write ``scan.yaml`` into ``folder`` (atomically); file names are relative to it."""
    if (step_mm is None) == (positions_mm is None):
        raise InputError("save_manifest: give exactly one of step_mm and positions_mm")
    data: dict[str, Any] = {"camera": camera_file,
                            "sheet": sheet if isinstance(sheet, str) else sheet.to_dict(),
                            "camera_from_belt": camera_from_belt.to_list()}
    if step_mm is not None:
        data["step_mm"] = float(step_mm)
    else:
        data["positions_mm"] = [float(v) for v in np.asarray(positions_mm, np.float64).ravel()]
    data["frames"] = frames
    if description:
        data["description"] = description
    return atomic_write_text(Path(folder) / MANIFEST_NAME, dump_yaml(data))
