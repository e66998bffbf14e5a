"""The scan pipeline: frames and belt travel -> point cloud -> height map -> pieces.

For the pick-and-place cell::

    from laserkit.scan.pipeline import scan_pieces, scan_folder
    res = scan_pieces(frames, travel_mm, camera, sheet, camera_from_belt)   # frames (F, H, W) or iterable
    for p in res.pieces:
        p.center_mm, p.orientation_rad, p.length_mm, p.width_mm, p.height_mm   # belt frame at frame 0
    res = scan_folder("scan_dir")          # scan.yaml + frames; corrupt or missing frames in res.skipped

A point fixed on the belt at ``p`` (belt frame at frame 0) is at ``p + travel_k * y`` when frame k
is taken (DESIGN.md), so the points measured in frame k are mapped back by subtracting
``travel_k`` from their y. Units: mm and radians.
"""

from __future__ import annotations

import os
import time
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from laserkit.camera.model import CameraModel
from laserkit.errors import EstimationError, InputError
from laserkit.geometry import Plane, Pose
from laserkit.scan.cloud import PointCloud
from laserkit.scan.heightmap import HeightMap, build_heightmap, choose_cell_mm, fill_holes
from laserkit.scan.pieces import METHODS, Piece, find_pieces
from laserkit.scan.profiles import SheetLUT, extract_profiles, relative_peak, row_band

__all__ = ["ScanResult", "SkippedFrame", "scan_pieces", "scan_folder", "read_frames", "ScanSetup"]

#: Heights (belt frame, mm) where the stripe is looked for by default: the belt to well above the
#: tallest expected piece (40 mm).
DEFAULT_Z_RANGE_MM = (-5.0, 80.0)


@dataclass(frozen=True)
class SkippedFrame:
    """A frame that was left out, and why."""

    frame: str
    reason: str

    def to_dict(self) -> dict[str, str]:
        return {"frame": self.frame, "reason": self.reason}


@dataclass(frozen=True, eq=False)
class ScanResult:
    """What a scan found.

    Attributes
    ----------
    pieces : tuple of Piece
    cloud : PointCloud
        Belt frame at frame 0, mm.
    heightmap : HeightMap
    labels : ndarray of int32, shape like the height map
        The segmentation (0 belt, k for ``pieces[i].label == k``).
    skipped : tuple of SkippedFrame
    frames : int
        Frames used.
    method : str
    timings_s : dict of str to float
        CPU time of each stage (``profiles``, ``points``, ``heightmap``, ``pieces``; ``decode`` for
        :func:`scan_folder`), seconds.
    """

    pieces: tuple[Piece, ...]
    cloud: PointCloud
    heightmap: HeightMap
    labels: NDArray[np.int32]
    skipped: tuple[SkippedFrame, ...]
    frames: int
    method: str
    timings_s: dict[str, float] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        """The JSON of ``laserkit scan``."""
        hm = self.heightmap
        return {"pieces": [p.to_dict() for p in self.pieces], "frames": self.frames, "points": len(self.cloud),
                "skipped_frames": [s.to_dict() for s in self.skipped], "method": self.method,
                "heightmap": {"cell_mm": hm.cell_mm, "shape": list(hm.shape),
                              "extent_mm": [float(v) for v in hm.extent_mm],
                              "holes": int(hm.holes().sum()), "filled": int(hm.filled.sum())},
                "timings_s": dict(self.timings_s)}


class ScanSetup:
    """The parts of a scan that depend only on the rig: band of rows and triangulation table.

    Build it once and pass it to :func:`scan_pieces` (``setup=``) for repeated scans with the same
    camera, sheet and belt frame.
    """

    def __init__(self, camera: CameraModel, sheet: Plane, camera_from_belt: Pose, *,
                 z_range_mm: tuple[float, float] | None = DEFAULT_Z_RANGE_MM, source: str = "sheet") -> None:
        if not isinstance(camera_from_belt, Pose) or camera_from_belt.dst != "cam":
            raise InputError(f"camera_from_belt: expected a Pose cam <- belt, got {camera_from_belt!r}")
        self.camera, self.sheet, self.camera_from_belt = camera, sheet, camera_from_belt
        self.rows = (row_band(camera, sheet, camera_from_belt, z_range_mm, source=source)
                     if z_range_mm is not None else (0, camera.height))
        self.lut = SheetLUT(camera, sheet, camera_from_belt, self.rows, source=source)
        self.column_spacing_mm = self.lut.column_spacing_mm(0.0)


def _stack(frames: ArrayLike | Iterable[ArrayLike], camera: CameraModel) -> NDArray:
    """Frames as one (F, H, W) array (a sequence or iterator of (H, W) frames is stacked)."""
    a = frames if isinstance(frames, np.ndarray) else np.stack([np.asarray(f) for f in frames])
    if a.ndim == 2:
        a = a[None]
    if a.ndim != 3:
        raise InputError(f"frames: expected mono frames of shape (F, H, W), got {a.shape}")
    if a.shape[1:] != (camera.height, camera.width):
        raise InputError(f"frames: expected frames of {camera.width}x{camera.height} px (the camera), got "
                         f"{a.shape[2]}x{a.shape[1]}")
    return a


def _check_setup(setup: ScanSetup, camera: CameraModel, sheet: Plane, camera_from_belt: Pose) -> None:
    same = (setup.camera == camera and np.allclose(setup.sheet.normal, sheet.normal)
            and np.isclose(setup.sheet.distance_mm, sheet.distance_mm)
            and np.allclose(setup.camera_from_belt.matrix, camera_from_belt.matrix))
    if not same:
        raise InputError("setup: the ScanSetup was built for another camera, sheet or camera_from_belt")


def _check_side(p: Piece, lut: SheetLUT, margin_mm: float = 1.0) -> Piece:
    """Mark a piece whose top reaches the side of the field of view at its height."""
    if p.at_border:
        return p
    lo, hi = lut.x_range_mm(p.height_mm)
    xs = p.corners_mm[:, 0]
    if not (np.isfinite(lo) and np.isfinite(hi)) or xs.min() < lo + margin_mm or xs.max() > hi - margin_mm:
        from dataclasses import replace

        return replace(p, at_border=True)
    return p


def scan_pieces(
    frames: ArrayLike | Sequence[ArrayLike],
    travel_mm: ArrayLike,
    camera: CameraModel,
    sheet: Plane,
    camera_from_belt: Pose,
    *,
    method: str = "better",
    cell_mm: float | None = None,
    z_range_mm: tuple[float, float] | None = DEFAULT_Z_RANGE_MM,
    min_height_mm: float = 2.0,
    min_area_mm2: float = 60.0,
    profile_method: str = "fast",
    min_relative_peak: float = 0.75,
    fill_holes_mm2: float | None = None,
    skipped: Sequence[SkippedFrame] = (),
    setup: ScanSetup | None = None,
) -> ScanResult:
    """Measure the pieces of a scan.

    Parameters
    ----------
    frames : array_like, shape (F, H, W), or a sequence of (H, W) frames
        Mono frames of the laser line (uint8 or uint16).
    travel_mm : array_like, shape (F,)
        Belt travel of each frame since the first, mm (``k * step_mm`` for a constant step).
    camera : CameraModel
    sheet : Plane
        The laser sheet, camera frame (``laserkit calibrate sheet``).
    camera_from_belt : Pose
        ``cam_from_belt`` at the first frame (belt frame: x across, y along the travel, z up,
        origin on the belt).
    method : str
        ``"better"`` or ``"paper"`` (:mod:`laserkit.scan.pieces`).
    cell_mm : float, optional
        Height-map cell; default :func:`~laserkit.scan.heightmap.choose_cell_mm` (the largest
        column spacing on the belt and the largest step).
    z_range_mm : (float, float) or None
        Belt heights where the stripe is looked for (rows outside are not read); None: all rows.
    min_height_mm, min_area_mm2 : float
        A piece stands higher than this above the belt and covers at least this area.
    profile_method : str
        ``"fast"`` or ``"stripes"`` (:func:`~laserkit.scan.profiles.extract_profiles`).
    min_relative_peak : float
        Drop points whose stripe peak is below this fraction of their same-surface neighbours'
        (:func:`~laserkit.scan.profiles.relative_peak`): at an edge the sheet or the pixel then
        lies mostly off the surface; 0 keeps every point.
    fill_holes_mm2 : float, optional
        Inpaint holes of the height map up to this area before segmenting (default: none).
    skipped : sequence of SkippedFrame
        Frames the caller already left out (reported in the result).
    setup : ScanSetup, optional
        Precomputed rig tables (must match camera, sheet and camera_from_belt).

    Returns
    -------
    ScanResult

    Raises
    ------
    InputError
        Frames of another size than the camera's, travel of another length, bad options, a sheet
        that does not cross the camera's view.
    EstimationError
        No stripe in any frame.
    """
    if method not in METHODS:
        raise InputError(f"method: expected one of {list(METHODS)}, got {method!r}")
    t_all = time.process_time()
    a = _stack(frames, camera)
    t = np.asarray(travel_mm, np.float64).ravel()
    if t.shape != (a.shape[0],):
        raise InputError(f"travel_mm: expected {a.shape[0]} values (one per frame), got {t.shape[0]}")
    if not np.all(np.isfinite(t)):
        raise InputError("travel_mm: holds NaN or infinite values")
    timings: dict[str, float] = {}
    t0 = time.process_time()
    if setup is None:
        setup = ScanSetup(camera, sheet, camera_from_belt, z_range_mm=z_range_mm)
    else:
        _check_setup(setup, camera, sheet, camera_from_belt)
    timings["setup"] = time.process_time() - t0
    t0 = time.process_time()
    prof = extract_profiles(a, rows=setup.rows, method=profile_method)
    timings["profiles"] = time.process_time() - t0
    t0 = time.process_time()
    P = setup.lut.points(prof.v_px, prof.valid)
    ok = np.isfinite(P[..., 0])
    if min_relative_peak > 0:
        # Points where the sheet or the pixel only partly covers a surface (at its edges).
        rel = relative_peak(np.where(ok, P[..., 2], np.nan), prof.peak)
        ok &= ~(rel < min_relative_peak)
        P[~ok] = np.nan
    if not ok.any():
        raise EstimationError(f"no laser line found in any of the {a.shape[0]} frames")
    P[..., 1] -= t[:, None]
    cloud = PointCloud.from_grid(P, ok, prof.peak)
    timings["points"] = time.process_time() - t0
    t0 = time.process_time()
    cell = cell_mm if cell_mm is not None else choose_cell_mm(setup.column_spacing_mm, t)
    hm: HeightMap = build_heightmap(cloud.points_mm, cell)
    if fill_holes_mm2 is not None:
        hm = fill_holes(hm, fill_holes_mm2)
    timings["heightmap"] = time.process_time() - t0
    t0 = time.process_time()
    pieces, labels = find_pieces(hm, method, min_height_mm=min_height_mm, min_area_mm2=min_area_mm2)
    pieces = [_check_side(p, setup.lut) for p in pieces]
    timings["pieces"] = time.process_time() - t0
    timings["total"] = time.process_time() - t_all
    return ScanResult(tuple(pieces), cloud, hm, labels, tuple(skipped), int(a.shape[0]), method, timings)


def read_frames(paths: Sequence[str | os.PathLike[str]], camera: CameraModel
                ) -> tuple[list[NDArray], list[int], list[SkippedFrame]]:
    """Decode mono frames; corrupt or missing files are skipped and reported.

    Returns
    -------
    frames : list of ndarray (H, W)
    used : list of int
        Index into ``paths`` of each decoded frame.
    skipped : list of SkippedFrame

    Raises
    ------
    InputError
        A frame of another size than the camera's (names the file).
    """
    from laserkit.images import read_image

    frames, used, skipped = [], [], []
    for i, p in enumerate(paths):
        if not Path(p).is_file():
            skipped.append(SkippedFrame(str(p), "missing"))
            continue
        try:
            img = read_image(p, gray=True)
        except InputError as exc:
            skipped.append(SkippedFrame(str(p), str(exc).split(": ", 1)[-1]))
            continue
        if img.shape != (camera.height, camera.width):
            raise InputError(f"{p}: frame is {img.shape[1]}x{img.shape[0]} px, the camera is "
                             f"{camera.width}x{camera.height}")
        frames.append(img)
        used.append(i)
    return frames, used, skipped


def scan_folder(path: str | os.PathLike[str], **kwargs: Any) -> ScanResult:
    """:func:`scan_pieces` on a scan folder (``scan.yaml``, see :mod:`laserkit.scan.manifest`).

    Missing and corrupt frames are skipped and listed in ``skipped``; ``timings_s["decode"]`` is
    the CPU time spent decoding images.

    Raises
    ------
    InputError
        Manifest errors (file and key named), a frame of the wrong size.
    EstimationError
        No frame could be read, or no laser line in any.
    """
    from laserkit.scan.manifest import load_manifest

    man = load_manifest(path)
    t0 = time.process_time()
    entries = list(man.frames)
    skipped = [SkippedFrame(str(e.path), "missing") for e in entries if not e.exists]
    present = [e for e in entries if e.exists]
    frames, used, bad = read_frames([e.path for e in present], man.camera)
    skipped += bad
    decode = time.process_time() - t0
    if not frames:
        raise EstimationError(f"{man.path}: none of the {len(entries)} frames could be read")
    travel = np.array([present[i].travel_mm for i in used])
    src = str(man.path)
    setup = kwargs.pop("setup", None) or ScanSetup(man.camera, man.sheet, man.camera_from_belt,
                                                   z_range_mm=kwargs.pop("z_range_mm", DEFAULT_Z_RANGE_MM),
                                                   source=f"{src}: key 'sheet'")
    skipped.sort(key=lambda s: s.frame)
    res = scan_pieces(np.stack(frames), travel, man.camera, man.sheet, man.camera_from_belt, skipped=skipped,
                      setup=setup, **kwargs)
    res.timings_s["decode"] = decode
    return res
