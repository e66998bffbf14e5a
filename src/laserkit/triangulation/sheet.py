"""Laser-sheet (ray-plane) triangulation and the calibration of the sheet's plane.

Triangulation: a stripe pixel ``(u, v)`` (distorted, as the stripe extractor reports it) is
undistorted and back-projected to a unit ray ``r`` from the camera centre; the 3D point is where
the ray meets the sheet's plane ``n . X = d`` (camera frame, DESIGN.md), ``X = r d / (n . r)``.

Calibration (:func:`calibrate_sheet`) from images of a chessboard crossed by the laser line:

1. the board is found in each image (:func:`laserkit.camera.boards.detect_board`) and its pose
   ``cam_from_board`` is computed with ``cv2.solvePnP`` from the calibrated camera; the board's
   plane in the camera frame is ``n = R[:, 2]``, ``d = n . t`` (sign flipped so that ``d > 0``);
2. the laser line is extracted (:func:`laserkit.laser.stripes.extract_stripe`, Steger/Gaussian
   subpixel centres; a colour image is turned into "laser colour minus the other colour" so that
   the board's black and white squares cancel), along the image axis where it runs, and only the
   pixels inside the board's area (the squares' outline, projected with distortion) are kept;
3. each laser pixel's ray is intersected with that image's board plane: 3D points on the sheet;
4. all images' points are fitted with RANSAC (3-point planes) and an SVD refit of the inliers;
   the threshold adapts to the data (3 robust standard deviations of a first fit's residuals,
   at least 0.2 mm). The result carries the RMS point-to-plane residual and the covariance of
   the plane (tilts about the two in-plane axes and the offset): the jackknife over images
   (which includes each board pose's error, shared by all points of an image), or with fewer
   than 4 images the residual scatter's.

At least two board poses that are not coplanar are needed (one board pose gives a line).

The sheet file (DESIGN.md) is YAML ``normal: [nx, ny, nz]``, ``distance_mm: d`` in the camera
frame, with calibration statistics as extra keys (units in the names).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from laserkit._fileio import atomic_write_text, dump_yaml, load_yaml_mapping
from laserkit.camera.boards import Board, Chessboard, Detection, Rejection, board_pose, detect_board
from laserkit.camera.model import CameraModel
from laserkit.errors import EstimationError, InputError
from laserkit.geometry import Plane, PlaneFit, Pose, as_points, fit_plane, fit_plane_ransac, intersect_rays_plane

__all__ = [
    "triangulate_pixels",
    "board_pose",
    "board_plane",
    "board_mask",
    "laser_image",
    "laser_points_on_board",
    "BoardLaserPoints",
    "SheetCalibration",
    "calibrate_sheet",
    "save_sheet",
    "load_sheet",
    "sheet_from_mapping",
    "plane_gap_mm",
    "MIN_POINTS_PER_IMAGE",
    "MIN_SPREAD_MM",
]

#: An image whose board holds fewer laser points than this is rejected.
MIN_POINTS_PER_IMAGE = 20
#: The laser points must spread by at least this much (RMS, mm) across their main direction.
MIN_SPREAD_MM = 2.0
#: Smallest RANSAC inlier threshold, mm (the adaptive threshold never goes below it).
MIN_THRESHOLD_MM = 0.2


# ---------------------------------------------------------------------------------- triangulation
def triangulate_pixels(
    pixels_px: ArrayLike, camera: CameraModel, plane: Plane
) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """3D points where the rays of pixels meet a plane (batch).

    Parameters
    ----------
    pixels_px : array_like, shape (N, 2)
        Distorted pixels ``(u, v)``, px (as measured in the image).
    camera : CameraModel
        Undistorts and back-projects the pixels.
    plane : Plane
        The laser sheet (or any plane), camera frame, mm.

    Returns
    -------
    points_cam : ndarray, shape (N, 3)
        mm, camera frame; NaN where not ``valid``.
    valid : ndarray of bool, shape (N,)
        The ray meets the plane in front of the camera (not parallel to it).
    """
    uv = as_points(pixels_px, "pixels_px", dim=2)
    if uv.shape[0] == 0:
        return np.zeros((0, 3)), np.zeros(0, bool)
    rays = camera.unproject(uv)
    pts, _, valid = intersect_rays_plane(np.zeros(3), rays, plane)
    return pts, valid


# ---------------------------------------------------------------------------------- boards
def board_plane(cam_from_board: Pose) -> Plane:
    """The board's plane in the camera frame: normal ``R[:, 2]``, offset ``n . t`` (made > 0)."""
    n = cam_from_board.R[:, 2]
    return Plane(n, float(n @ cam_from_board.t_mm), "cam")


def _board_outline(board: Board, margin_squares: float) -> NDArray[np.float64]:
    obj = board.object_points()
    lo, hi = obj[:, :2].min(axis=0), obj[:, :2].max(axis=0)
    if isinstance(board, Chessboard):
        sx, sy = board.square_xy_mm
    else:
        sx = sy = float(board.square_mm)
    lo = lo - margin_squares * np.array([sx, sy])
    hi = hi + margin_squares * np.array([sx, sy])
    t = np.linspace(0.0, 1.0, 25)[:-1]
    corners = np.array([[lo[0], lo[1]], [hi[0], lo[1]], [hi[0], hi[1]], [lo[0], hi[1]]])
    pts = [a + (b - a) * t[:, None] for a, b in zip(corners, np.roll(corners, -1, axis=0), strict=True)]
    xy = np.concatenate(pts)
    return np.column_stack([xy, np.zeros(xy.shape[0])])


def board_mask(board: Board, cam_from_board: Pose, camera: CameraModel, *, margin_squares: float = 1.0
               ) -> NDArray[np.bool_]:
    """Image mask (H, W) of the board's area: the rectangle around the inner corners grown by
    ``margin_squares`` squares (1.0: the outer edge of the outer squares), projected with the
    camera's distortion."""
    import cv2

    outline = cam_from_board.apply(_board_outline(board, margin_squares))
    if np.any(outline[:, 2] <= 0):
        raise EstimationError("board outline reaches behind the camera")
    px = camera.project(outline)
    mask = np.zeros((camera.height, camera.width), np.uint8)
    cv2.fillPoly(mask, [np.round(px).astype(np.int32).reshape(-1, 1, 2)], 1)
    return mask.astype(bool)


# ---------------------------------------------------------------------------------- laser pixels
def laser_image(image: ArrayLike, color: str = "auto") -> NDArray:
    """The single-channel image the stripe is extracted from.

    Parameters
    ----------
    image : array_like, shape (H, W) or (H, W, 3) RGB
    color : str
        ``"red"``: red minus green (clipped at 0), which cancels grey texture such as a
        chessboard's squares; ``"green"``: green minus red; ``"gray"``: the grey image;
        ``"auto"``: ``"red"`` for colour images, the image itself for grey ones.

    Returns
    -------
    ndarray, shape (H, W)
        float32 for the colour differences, the input dtype otherwise.
    """
    a = np.asarray(image)
    if a.ndim == 2:
        if color not in ("auto", "gray"):
            raise InputError(f"laser color {color!r} needs a colour (H, W, 3) image, got shape {a.shape}")
        return a
    if a.ndim != 3 or a.shape[2] != 3:
        raise InputError(f"image: expected shape (H, W) or (H, W, 3), got {a.shape}")
    if color == "gray":
        from laserkit.images import to_gray

        return to_gray(a)
    r, g = a[:, :, 0].astype(np.float32), a[:, :, 1].astype(np.float32)
    if color in ("auto", "red"):
        return np.maximum(r - g, 0.0)
    if color == "green":
        return np.maximum(g - r, 0.0)
    raise InputError(f"laser color: expected 'auto', 'red', 'green' or 'gray', got {color!r}")


@dataclass(frozen=True, eq=False)
class BoardLaserPoints:
    """The laser points found on the board in one image.

    Attributes
    ----------
    image : str
    pixels_px : ndarray, shape (N, 2)
        Stripe centres ``(u, v)`` inside the board's area, px (distorted).
    points_cam : ndarray, shape (N, 3)
        Their rays met with the board plane, mm, camera frame.
    cam_from_board : Pose
    axis : int
        0: the line runs across the image (one row per column); 1: down the image.
    """

    image: str
    pixels_px: NDArray[np.float64]
    points_cam: NDArray[np.float64]
    cam_from_board: Pose
    axis: int


def _stripe_pixels(mono: NDArray, mask: NDArray[np.bool_], axis: int | str) -> tuple[NDArray[np.float64], int]:
    from laserkit.laser.stripes import extract_stripe

    if axis not in ("auto", 0, 1):
        raise InputError(f"axis: expected 0, 1 or 'auto', got {axis!r}")
    found: list[tuple[NDArray[np.float64], int]] = []
    for ax in ((0, 1) if axis == "auto" else (int(axis),)):
        px = extract_stripe(mono, axis=ax).points_px()
        if px.shape[0]:
            ui = np.clip(np.round(px[:, 0]).astype(int), 0, mask.shape[1] - 1)
            vi = np.clip(np.round(px[:, 1]).astype(int), 0, mask.shape[0] - 1)
            px = px[mask[vi, ui]]
        found.append((px, ax))
    return max(found, key=lambda f: f[0].shape[0])


def laser_points_on_board(
    image: str | os.PathLike[str] | ArrayLike,
    camera: CameraModel,
    board: Board,
    *,
    label: str | None = None,
    color: str = "auto",
    axis: int | str = "auto",
    margin_squares: float = 1.0,
    detection: Detection | None = None,
) -> BoardLaserPoints:
    """Board pose, laser pixels on the board and their 3D points, for one image.

    Parameters
    ----------
    image : path or ndarray, shape (H, W) or (H, W, 3) RGB
    camera : CameraModel
        Calibrated intrinsics of the camera that took the image.
    board : Chessboard or CharucoBoard
    label : str, optional
        Name in messages (default: the path).
    color : str
        See :func:`laser_image`.
    axis : 0, 1 or "auto"
        Direction of the line (see :func:`laserkit.laser.stripes.extract_stripe`); ``"auto"``
        tries both and keeps the one with more points on the board.
    margin_squares : float
        Board area used: the inner corners' rectangle grown by this many squares.
    detection : Detection, optional
        The board found beforehand in this image (skips detection).

    Raises
    ------
    BoardNotFoundError
        No board in the image.
    InputError
        Unreadable image, or an image of another size than the camera's.
    """
    from laserkit.images import read_image

    if isinstance(image, (str, os.PathLike)):
        lab = label or str(Path(image))
        img = read_image(image)
    else:
        lab = label or "image"
        img = np.asarray(image)
    if img.shape[:2] != (camera.height, camera.width):
        raise InputError(f"{lab}: image is {img.shape[1]}x{img.shape[0]} px, the camera {camera.name!r} is "
                         f"{camera.width}x{camera.height}")
    det = detection if detection is not None else detect_board(img, board, label=lab)
    pose = board_pose(det, camera)
    mask = board_mask(board, pose, camera, margin_squares=margin_squares)
    px, ax = _stripe_pixels(laser_image(img, color), mask, axis)
    pts, valid = triangulate_pixels(px, camera, board_plane(pose)) if px.shape[0] else (np.zeros((0, 3)),
                                                                                         np.zeros(0, bool))
    return BoardLaserPoints(lab, px[valid], pts[valid], pose, ax)


# ---------------------------------------------------------------------------------- calibration
@dataclass(frozen=True, eq=False)
class SheetCalibration:
    """A laser sheet calibrated from board images.

    Attributes
    ----------
    plane : Plane
        The sheet ``n . X = d``, camera frame (``d > 0``).
    fit : PlaneFit
        The robust fit (residuals of every point, inliers, covariance).
    points_cam : ndarray, shape (N, 3)
        All laser points on the boards, mm, camera frame.
    image_index : ndarray of int, shape (N,)
        Index into ``images_used`` of each point.
    images_used : tuple of str
    images_rejected : tuple of Rejection
    cam_from_board : tuple of Pose
        Board pose of each image used.
    threshold_mm : float
        The RANSAC inlier threshold that was used.
    per_image : tuple of dict
        Points, inliers, RMS and mean residual of each image.
    covariance : ndarray, shape (3, 3)
        Covariance of (tilt of n about e1 [rad], tilt about e2 [rad], d [mm]), (e1, e2) =
        ``plane.basis()``: the jackknife over images (leave one image out, refit) when there are
        at least 4 images -- it includes each board pose's own error, which the points of one
        image share -- else the point-scatter estimate ``fit.covariance`` (noise only).
    """

    plane: Plane
    fit: PlaneFit
    points_cam: NDArray[np.float64]
    image_index: NDArray[np.int64]
    images_used: tuple[str, ...]
    images_rejected: tuple[Rejection, ...]
    cam_from_board: tuple[Pose, ...]
    threshold_mm: float
    per_image: tuple[dict[str, Any], ...] = field(default=())
    covariance: NDArray[np.float64] = field(default_factory=lambda: np.full((3, 3), np.nan))

    def __post_init__(self) -> None:
        c = np.asarray(self.covariance, np.float64)
        if c.shape != (3, 3):
            raise InputError(f"SheetCalibration.covariance: expected shape (3, 3), got {c.shape}")
        if not np.all(np.isfinite(c)):
            c = self.fit.covariance
        object.__setattr__(self, "covariance", c)

    @property
    def rms_mm(self) -> float:
        """RMS point-to-plane residual of the inliers, mm."""
        return self.fit.rms_mm

    @property
    def n_points(self) -> int:
        """Inlier points of the final fit."""
        return int(np.count_nonzero(self.fit.inliers))

    @property
    def normal_std_deg(self) -> float:
        """One-sigma uncertainty of the normal's direction, degrees (both tilt axes; see
        ``covariance``)."""
        return float(np.degrees(np.sqrt(self.covariance[0, 0] + self.covariance[1, 1])))

    @property
    def distance_std_mm(self) -> float:
        """One-sigma uncertainty of ``distance_mm`` (the offset at the camera centre), mm."""
        return float(np.sqrt(self.covariance[2, 2]))

    @property
    def centroid_mm(self) -> NDArray[np.float64]:
        """Centroid of the inlier points, mm, camera frame (where the sheet was observed)."""
        return self.points_cam[self.fit.inliers].mean(axis=0)

    @property
    def offset_std_at_centroid_mm(self) -> float:
        """One-sigma uncertainty of the plane's position along its normal at the points' centroid,
        mm: the uncertainty that matters for points measured where the boards were."""
        e1, e2 = self.plane.basis()
        c = self.centroid_mm
        J = np.array([e1 @ c, e2 @ c, -1.0])
        return float(np.sqrt(max(J @ self.covariance @ J, 0.0)))

    def to_dict(self) -> dict[str, Any]:
        """Summary for JSON (units in the key names)."""
        return {
            "plane": self.plane.to_dict(),
            "rms_mm": self.rms_mm,
            "points": self.n_points,
            "points_total": int(self.points_cam.shape[0]),
            "images_used": len(self.images_used),
            "images_rejected": [r.to_dict() for r in self.images_rejected],
            "normal_std_deg": self.normal_std_deg,
            "distance_std_mm": self.distance_std_mm,
            "offset_std_at_centroid_mm": self.offset_std_at_centroid_mm,
            "centroid_mm": [float(v) for v in self.centroid_mm],
            "covariance": [[float(v) for v in row] for row in self.covariance],
            "covariance_noise": [[float(v) for v in row] for row in self.fit.covariance],
            "threshold_mm": self.threshold_mm,
            "per_image": list(self.per_image),
        }


def _robust_fit(points: NDArray[np.float64], threshold_mm: float | None, seed: int) -> tuple[PlaneFit, float]:
    if threshold_mm is not None:
        return fit_plane_ransac(points, threshold_mm, seed=seed), float(threshold_mm)
    # First pass with a generous threshold (1 % of the range, at least 2 mm), then 3 robust sigmas.
    scale = float(np.median(np.linalg.norm(points, axis=1)))
    first = fit_plane_ransac(points, max(2.0, 0.01 * scale), seed=seed)
    r = first.residuals_mm[first.inliers]
    sigma = 1.4826 * float(np.median(np.abs(r - np.median(r))))
    thr = max(3.0 * sigma, MIN_THRESHOLD_MM)
    return fit_plane_ransac(points, thr, seed=seed), thr


def calibrate_sheet(
    images: Sequence[str | os.PathLike[str] | ArrayLike],
    camera: CameraModel,
    board: Board,
    *,
    color: str = "auto",
    axis: int | str = "auto",
    margin_squares: float = 1.0,
    threshold_mm: float | None = None,
    labels: Sequence[str] | None = None,
    seed: int = 0,
    on_image: Callable[[int, int], None] | None = None,
) -> SheetCalibration:
    """Calibrate a laser sheet from images of a board crossed by the laser line.

    Parameters
    ----------
    images : sequence of paths or arrays (H, W) / (H, W, 3) RGB
        Two or more board poses that are not coplanar (move and tilt the board).
    camera : CameraModel
        Calibrated camera (``laserkit calibrate camera``).
    board : Chessboard or CharucoBoard
    color, axis, margin_squares
        See :func:`laser_points_on_board`.
    threshold_mm : float, optional
        RANSAC inlier distance; default adaptive (3 robust sigmas, at least 0.2 mm).
    labels : sequence of str, optional
        Image names in messages (default: the paths).
    seed : int
        RANSAC seed (results are reproducible).
    on_image : callable(done, total), optional
        Progress callback.

    Returns
    -------
    SheetCalibration

    Raises
    ------
    InputError
        No images, an unreadable image or one of the wrong size (named).
    EstimationError
        Fewer than two usable images, or their points do not determine a plane (all on one line).
    """
    from laserkit.camera.boards import BoardNotFoundError

    if len(images) == 0:
        raise InputError("calibrate_sheet: no images given")
    if labels is not None and len(labels) != len(images):
        raise InputError(f"labels: expected {len(images)} labels, got {len(labels)}")
    used: list[BoardLaserPoints] = []
    rejected: list[Rejection] = []
    for k, img in enumerate(images):
        default = str(Path(img)) if isinstance(img, (str, os.PathLike)) else f"image{k}"
        lab = labels[k] if labels is not None else default
        try:
            bl = laser_points_on_board(img, camera, board, label=lab, color=color, axis=axis,
                                       margin_squares=margin_squares)
        except BoardNotFoundError as exc:
            rejected.append(Rejection(lab, exc.reason))
        except EstimationError as exc:
            rejected.append(Rejection(lab, str(exc)))
        else:
            if bl.points_cam.shape[0] < MIN_POINTS_PER_IMAGE:
                rejected.append(Rejection(lab, f"only {bl.points_cam.shape[0]} laser points on the board "
                                               f"(need {MIN_POINTS_PER_IMAGE}): is the line on the board?"))
            else:
                used.append(bl)
        if on_image is not None:
            on_image(k + 1, len(images))
    if len(used) < 2:
        why = "; ".join(f"{r.image}: {r.reason}" for r in rejected) or "none rejected"
        raise EstimationError(f"sheet calibration needs at least 2 usable board images, got {len(used)} "
                              f"of {len(images)} ({why})")
    pts = np.concatenate([b.points_cam for b in used])
    idx = np.concatenate([np.full(b.points_cam.shape[0], i, np.int64) for i, b in enumerate(used)])
    # One board pose gives points on a line: the points must spread across the line direction
    # (several coplanar board poses would give the board's plane, not the sheet's: tilt the board).
    s = np.linalg.svd(pts - pts.mean(axis=0), compute_uv=False)
    spread = float(s[1] / np.sqrt(pts.shape[0]))
    if spread < MIN_SPREAD_MM:
        raise EstimationError(f"the laser points of all images lie on one line (RMS spread across it "
                              f"{spread:.2f} mm < {MIN_SPREAD_MM} mm): move or tilt the board between images")
    fit, thr = _robust_fit(pts, threshold_mm, seed)
    if fit.inliers.sum() < 3 * MIN_POINTS_PER_IMAGE // 2:
        raise EstimationError(f"sheet fit kept only {int(fit.inliers.sum())} inlier points")
    # Inliers must come from at least two images whose board planes differ.
    imgs_in = np.unique(idx[fit.inliers])
    if imgs_in.size < 2:
        raise EstimationError("the sheet fit's inliers all come from one image: the other boards disagree")
    per = []
    for i, b in enumerate(used):
        m = idx == i
        r = fit.residuals_mm[m]
        inl = fit.inliers[m]
        per.append({"image": b.image, "points": int(m.sum()), "inliers": int(inl.sum()),
                    "rms_mm": float(np.sqrt(np.mean(r[inl] ** 2))) if inl.any() else None,
                    "mean_residual_mm": float(np.mean(r[inl])) if inl.any() else None,
                    "board_distance_mm": float(np.linalg.norm(b.cam_from_board.t_mm))})
    plane = Plane(fit.plane.normal, fit.plane.distance_mm, "cam")
    cov = _jackknife_covariance(pts, idx, fit.inliers, plane) if len(used) >= 4 else fit.covariance
    return SheetCalibration(plane, fit, pts, idx, tuple(b.image for b in used), tuple(rejected),
                            tuple(b.cam_from_board for b in used), thr, tuple(per), cov)


def _jackknife_covariance(pts: NDArray[np.float64], idx: NDArray[np.int64], inliers: NDArray[np.bool_],
                          plane: Plane) -> NDArray[np.float64]:
    """Jackknife covariance over images of (tilt about e1, tilt about e2, d): refit the inliers
    without each image in turn."""
    e1, e2 = plane.basis()
    ids = np.unique(idx[inliers])
    th = []
    for i in ids:
        keep = inliers & (idx != i)
        try:
            p = fit_plane(pts[keep]).plane
        except EstimationError:
            continue
        n = p.normal if p.normal @ plane.normal > 0 else -p.normal
        d = p.distance_mm if p.normal @ plane.normal > 0 else -p.distance_mm
        th.append([n @ e1, n @ e2, d])
    t = np.asarray(th)
    k = t.shape[0]
    if k < 3:
        return np.full((3, 3), np.nan)
    dev = t - t.mean(axis=0)
    return (k - 1) / k * dev.T @ dev


# ---------------------------------------------------------------------------------- files
def save_sheet(sheet: Plane | SheetCalibration, path: str | os.PathLike[str],
               extra: dict[str, Any] | None = None) -> Path:
    """Write the sheet YAML (``normal``, ``distance_mm``, camera frame) atomically.

    A :class:`SheetCalibration` also writes its statistics (``rms_mm``, ``points``,
    ``images_used``, ``normal_std_deg``, ``distance_std_mm``, ``offset_std_at_centroid_mm``,
    ``centroid_mm``, ``covariance`` of (tilt about e1 [rad], tilt about e2 [rad], d [mm])).
    """
    plane = sheet.plane if isinstance(sheet, SheetCalibration) else sheet
    if not isinstance(plane, Plane):
        raise InputError(f"save_sheet: expected a Plane or SheetCalibration, got {type(sheet).__name__}")
    data: dict[str, Any] = plane.to_dict()
    if isinstance(sheet, SheetCalibration):
        d = sheet.to_dict()
        for key in ("rms_mm", "points", "images_used", "normal_std_deg", "distance_std_mm",
                    "offset_std_at_centroid_mm", "centroid_mm", "covariance", "threshold_mm"):
            data[key] = d[key]
    if extra:
        data.update(extra)
    return atomic_write_text(path, dump_yaml(data))


def sheet_from_mapping(data: Any, source: str = "sheet") -> Plane:
    """The sheet's plane from a mapping ``{normal: [3], distance_mm: d}`` (camera frame), naming
    ``source`` and the key in errors."""
    if not isinstance(data, dict):
        raise InputError(f"{source}: expected a mapping with 'normal' and 'distance_mm', got {type(data).__name__}")
    for key in ("normal", "distance_mm"):
        if key not in data:
            raise InputError(f"{source}: missing key '{key}'")
    n = data["normal"]
    try:
        nv = np.asarray(n, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{source}: key 'normal' must be 3 numbers, got {n!r}") from None
    if nv.shape != (3,) or not np.all(np.isfinite(nv)):
        raise InputError(f"{source}: key 'normal' must be 3 finite numbers, got {n!r}")
    norm = float(np.linalg.norm(nv))
    if norm < 1e-9:
        raise InputError(f"{source}: key 'normal' is the zero vector")
    if abs(norm - 1.0) > 1e-3:
        raise InputError(f"{source}: key 'normal' must be a unit vector, got length {norm:.6g}")
    d = data["distance_mm"]
    if isinstance(d, bool) or not isinstance(d, (int, float)) or not np.isfinite(d):
        raise InputError(f"{source}: key 'distance_mm' must be a finite number, got {d!r}")
    if d <= 0:
        raise InputError(f"{source}: key 'distance_mm' must be > 0 (n points from the camera toward the plane, "
                         f"DESIGN.md), got {d!r}")
    return Plane(nv / norm, float(d), "cam")


def load_sheet(path: str | os.PathLike[str]) -> Plane:
    """Load a sheet YAML file.

    Raises
    ------
    InputError
        Naming the file and the key that is missing or wrong.
    """
    return sheet_from_mapping(load_yaml_mapping(path, "sheet file"), str(Path(path)))


def plane_gap_mm(a: Plane, b: Plane, points: ArrayLike) -> NDArray[np.float64]:
    """Separation of two (nearly equal) planes at points: the distance along ``b``'s normal from
    the points' projections onto ``b`` to plane ``a``, shape (N,), mm (signed)."""
    p = b.project(as_points(points, "points"))
    return a.signed_distance(p)
