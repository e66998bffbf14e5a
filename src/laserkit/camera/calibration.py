"""Camera calibration from views of a board: intrinsics, reprojection errors, uncertainty, outliers.

The pipeline (:func:`calibrate_camera_images`):

1. find the board in every image (:func:`laserkit.camera.boards.detect_boards`); an image without
   a usable board is rejected with the reason;
2. ``cv2.calibrateCameraExtended`` on the views, with explicit termination criteria
   (:data:`CALIB_CRITERIA`) and the plumb_bob model with ``k3 = 0`` by default (``fix_k3``):
   a sixth-order radial term is poorly constrained unless the board reaches the image corners,
   and it then trades off against k2 (the Bouguet toolbox and ROS camera_calibration fix it
   too by default);
3. per-image RMS reprojection errors; the worst image is rejected when its error is far above
   the others' (more than ``outlier_factor`` times the median of the rest, and above
   ``outlier_min_px``), then the camera is calibrated again, until no image stands out;
4. standard deviations of the intrinsics from OpenCV's covariance estimate (residual variance
   times the inverse of the Gauss-Newton normal matrix).

Residuals are ``projected - detected`` in px. ``rms_px`` is OpenCV's RMS: the square root of
the mean squared length of the residual vectors; ``rms_xy_px`` gives the RMS per coordinate
(the Bouguet toolbox's "pixel error" is the standard deviation per coordinate, about
``rms_px / sqrt(2)``).
"""

from __future__ import annotations

import io
import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from laserkit._fileio import atomic_write_bytes
from laserkit.camera.boards import Board, Detection, Rejection, detect_boards
from laserkit.camera.camera_file import save_camera
from laserkit.camera.model import CameraModel
from laserkit.errors import CalibrationError, InputError
from laserkit.geometry import Pose

__all__ = [
    "CalibrationResult",
    "calibrate_camera",
    "calibrate_camera_images",
    "reprojection_residuals",
    "save_calibration",
    "calibration_statistics",
    "plot_residuals",
    "residual_figure_png",
    "atomic_write_bytes",
    "CALIB_CRITERIA",
    "INTRINSIC_NAMES",
    "MIN_IMAGES",
]

#: Levenberg-Marquardt stops after 200 iterations or when the parameter change falls below 1e-12.
CALIB_CRITERIA = (200, 1e-12)
#: Names of the intrinsics in OpenCV's order (units in the names where they have one).
INTRINSIC_NAMES = ("fx_px", "fy_px", "cx_px", "cy_px", "k1", "k2", "p1", "p2", "k3")
#: Fewest views a calibration accepts.
MIN_IMAGES = 3
#: The board normals of the views must spread over at least this angle (degrees): views that
#: are all parallel to each other (e.g. all fronto-parallel) leave the focal length unobservable
#: (Zhang 2000) while OpenCV still returns a camera, with small but meaningless deviations.
MIN_TILT_SPREAD_DEG = 5.0


def _criteria() -> tuple[int, int, float]:
    import cv2

    return (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, CALIB_CRITERIA[0], CALIB_CRITERIA[1])


@dataclass(frozen=True, eq=False)
class CalibrationResult:
    """A camera calibration and its statistics.

    Attributes
    ----------
    camera : CameraModel
        The calibrated intrinsics.
    rms_px : float
        RMS reprojection error over all corners of the images used, px.
    per_image_rms_px : tuple of float
        RMS reprojection error of each image used, px (same order as ``images_used``).
    images_used : tuple of str
    images_rejected : tuple of Rejection
        Images left out, each with its reason (no board, wrong corner count, outlier).
    std : dict of str to float
        Standard deviations of the intrinsics, keys :data:`INTRINSIC_NAMES` (px for the
        focal lengths and the principal point, unitless for the distortion; 0 for a fixed one).
    cam_from_board : tuple of Pose
        Pose of the board in each image used (frames ``cam`` <- ``board``, mm).
    detections : tuple of Detection
        The corners of each image used.
    residuals_px : tuple of ndarray, shape (N_i, 2)
        ``projected - detected`` for each image used, px.
    fix_k3 : bool
        Whether k3 was held at 0.
    board : Chessboard or CharucoBoard or None
    """

    camera: CameraModel
    rms_px: float
    per_image_rms_px: tuple[float, ...]
    images_used: tuple[str, ...]
    images_rejected: tuple[Rejection, ...]
    std: dict[str, float]
    cam_from_board: tuple[Pose, ...]
    detections: tuple[Detection, ...]
    residuals_px: tuple[NDArray[np.float64], ...]
    fix_k3: bool = True
    board: Board | None = None

    def __post_init__(self) -> None:
        n = len(self.images_used)
        for name in ("per_image_rms_px", "cam_from_board", "detections", "residuals_px"):
            if len(getattr(self, name)) != n:
                raise InputError(f"CalibrationResult: {name} has {len(getattr(self, name))} entries, "
                                 f"images_used has {n}")
        if not np.isfinite(self.rms_px):
            raise CalibrationError("calibration produced a non-finite RMS error")

    @property
    def n_points(self) -> int:
        """Corners used, over all images."""
        return int(sum(d.n_corners for d in self.detections))

    @property
    def rms_xy_px(self) -> tuple[float, float]:
        """RMS of the residuals' u and v components, px (compare with Bouguet's pixel error)."""
        r = np.concatenate(self.residuals_px)
        return float(np.sqrt(np.mean(r[:, 0] ** 2))), float(np.sqrt(np.mean(r[:, 1] ** 2)))

    def per_image(self) -> list[dict[str, Any]]:
        """``[{"image", "rms_px", "corners", "method"}]`` for the images used."""
        return [{"image": im, "rms_px": float(e), "corners": d.n_corners, "method": d.method}
                for im, e, d in zip(self.images_used, self.per_image_rms_px, self.detections, strict=True)]

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready summary (units in the key names)."""
        c = self.camera
        return {
            "rms_px": float(self.rms_px),
            "rms_xy_px": list(self.rms_xy_px),
            "images_used": len(self.images_used),
            "images_rejected": [r.to_dict() for r in self.images_rejected],
            "per_image": self.per_image(),
            "camera": {"width_px": c.width, "height_px": c.height, "fx_px": c.fx, "fy_px": c.fy,
                       "cx_px": c.cx, "cy_px": c.cy, "dist": [float(v) for v in c.dist]},
            "std": {k: float(v) for k, v in self.std.items()},
            "fix_k3": self.fix_k3,
        }


# ---------------------------------------------------------------------------------- core
def reprojection_residuals(camera: CameraModel, detection: Detection, cam_from_board: Pose) -> NDArray[np.float64]:
    """``projected - detected`` corners of one view, shape (N, 2), px."""
    p_cam = cam_from_board.apply(detection.object_points_mm)
    return camera.project(p_cam) - detection.corners_px


def _cv_calibrate(dets: Sequence[Detection], size: tuple[int, int], fix_k3: bool, name: str,
                  guess: CameraModel | None) -> tuple[CameraModel, list[Pose], NDArray[np.float64], float]:
    import cv2

    obj = [np.ascontiguousarray(d.object_points_mm, dtype=np.float32) for d in dets]
    img = [np.ascontiguousarray(d.corners_px.reshape(-1, 1, 2), dtype=np.float32) for d in dets]
    flags = cv2.CALIB_FIX_K3 if fix_k3 else 0
    K0 = np.eye(3) if guess is None else guess.K.copy()
    d0 = np.zeros(5) if guess is None else guess.dist.copy()
    if guess is not None:
        flags |= cv2.CALIB_USE_INTRINSIC_GUESS
    try:
        rms, K, dist, rvecs, tvecs, std_in, _std_ex, _per_view = cv2.calibrateCameraExtended(
            obj, img, size, K0, d0, flags=flags, criteria=_criteria())
    except cv2.error as exc:
        msg = str(exc).strip().splitlines()[-1] if str(exc).strip() else "cv2.error"
        raise CalibrationError(f"OpenCV could not calibrate from {len(dets)} views: {msg}") from None
    dist = np.asarray(dist, dtype=np.float64).ravel()[:5]
    std = np.asarray(std_in, dtype=np.float64).ravel()[:9]
    values = np.concatenate([[K[0, 0], K[1, 1], K[0, 2], K[1, 2]], dist])
    if not (np.isfinite(rms) and np.all(np.isfinite(values)) and np.all(np.isfinite(std))):
        raise CalibrationError(f"calibration from {len(dets)} views diverged (non-finite parameters): "
                               "the views are probably degenerate (all parallel to each other or to the image)")
    if K[0, 0] <= 0 or K[1, 1] <= 0:
        raise CalibrationError(f"calibration gave a non-positive focal length (fx={K[0, 0]:.3g}, fy={K[1, 1]:.3g})")
    if not (0 <= K[0, 2] < size[0] and 0 <= K[1, 2] < size[1]):
        raise CalibrationError(f"calibration put the principal point ({K[0, 2]:.1f}, {K[1, 2]:.1f}) px outside the "
                               f"{size[0]}x{size[1]} image: the views do not constrain the camera "
                               "(tilt the board more, cover the whole image)")
    cam = CameraModel(size[0], size[1], K[0, 0], K[1, 1], K[0, 2], K[1, 2], dist, name)
    poses = [Pose.from_rotvec(r, t, "cam", "board") for r, t in zip(rvecs, tvecs, strict=True)]
    return cam, poses, std, float(rms)


def calibrate_camera(
    detections: Sequence[Detection],
    image_size: tuple[int, int] | None = None,
    *,
    rejected: Sequence[Rejection] = (),
    fix_k3: bool = True,
    camera_name: str = "camera",
    outlier_factor: float = 3.0,
    outlier_min_px: float = 0.25,
    min_images: int = MIN_IMAGES,
    board: Board | None = None,
    initial: CameraModel | None = None,
) -> CalibrationResult:
    """Calibrate a camera from board detections, rejecting outlier views.

    Parameters
    ----------
    detections : sequence of Detection
        One per view (all from images of one size).
    image_size : (int, int), optional
        (width, height), px; default: the detections'.
    rejected : sequence of Rejection
        Images already rejected (e.g. without a board), carried into the result.
    fix_k3 : bool
        Hold the sixth-order radial coefficient k3 at 0 (see the module docstring).
    camera_name : str
        ``name`` of the resulting :class:`CameraModel`.
    outlier_factor, outlier_min_px : float
        A view is an outlier when its RMS error exceeds ``outlier_factor`` times the median of
        the other views' and ``outlier_min_px``; outliers are removed one at a time (the worst
        first) and the camera calibrated again, as long as ``min_images`` views remain.
    min_images : int
        Fewest views to calibrate from (>= 3).
    board : Chessboard or CharucoBoard, optional
        Recorded in the result.
    initial : CameraModel, optional
        Start Levenberg-Marquardt from these intrinsics (``CALIB_USE_INTRINSIC_GUESS``).

    Returns
    -------
    CalibrationResult

    Raises
    ------
    CalibrationError
        Fewer than ``min_images`` usable views (lists the rejections), or OpenCV failed or gave
        a degenerate camera.
    InputError
        Views of different image sizes, bad parameters.
    """
    if min_images < MIN_IMAGES:
        raise InputError(f"min_images: at least {MIN_IMAGES} views are needed, got {min_images}")
    if not (outlier_factor > 1 and outlier_min_px >= 0):
        raise InputError(f"outlier_factor must be > 1 and outlier_min_px >= 0, got {outlier_factor}, {outlier_min_px}")
    dets = [d for d in detections if d is not None]
    rejected = list(rejected)
    if image_size is None and dets:
        image_size = dets[0].image_size
    for d in dets:
        if d.image_size != image_size:
            raise InputError(f"{d.image}: image is {d.image_size[0]}x{d.image_size[1]} px, expected "
                             f"{image_size[0]}x{image_size[1]} like the other images")
    _require_views(len(dets), min_images, rejected)
    size = (int(image_size[0]), int(image_size[1]))
    while True:
        cam, poses, std, _ = _cv_calibrate(dets, size, fix_k3, camera_name, initial)
        res = [reprojection_residuals(cam, d, p) for d, p in zip(dets, poses, strict=True)]
        per = np.array([np.sqrt(np.mean(np.sum(r**2, axis=1))) for r in res])
        worst = int(np.argmax(per))
        others = np.delete(per, worst)
        med = float(np.median(others))
        if len(dets) > min_images and per[worst] > outlier_min_px and per[worst] > outlier_factor * med:
            rejected.append(Rejection(dets[worst].image,
                                      f"outlier: reprojection error {per[worst]:.3f} px is {per[worst] / med:.1f} "
                                      f"times the median {med:.3f} px of the other images"))
            del dets[worst]
            continue
        break
    _require_tilt_spread(poses)
    allres = np.concatenate(res)
    rms = float(np.sqrt(np.mean(np.sum(allres**2, axis=1))))
    return CalibrationResult(
        camera=cam,
        rms_px=rms,
        per_image_rms_px=tuple(float(e) for e in per),
        images_used=tuple(d.image for d in dets),
        images_rejected=tuple(rejected),
        std={k: float(v) for k, v in zip(INTRINSIC_NAMES, std, strict=True)},
        cam_from_board=tuple(poses),
        detections=tuple(dets),
        residuals_px=tuple(res),
        fix_k3=fix_k3,
        board=board,
    )


def _require_tilt_spread(poses: Sequence[Pose]) -> None:
    normals = np.array([p.R[:, 2] for p in poses])
    cosines = np.clip(normals @ normals.T, -1.0, 1.0)
    spread = float(np.degrees(np.arccos(cosines.min())))
    if spread < MIN_TILT_SPREAD_DEG:
        raise CalibrationError(f"the board is (nearly) parallel in all {len(poses)} views (normals within "
                               f"{spread:.1f} deg of each other): the focal length cannot be determined; "
                               "tilt the board by 20-45 degrees about different axes")


def _require_views(n: int, need: int, rejected: Sequence[Rejection], what: str = "image(s)",
                   listed: int = 6) -> None:
    """Raise unless ``n`` usable views (images or pairs) reach ``need``, naming the first
    ``listed`` rejections and why."""
    if n >= need:
        return
    why = "; ".join(f"{r.image}: {r.reason}" for r in rejected[:listed])
    more = f" (and {len(rejected) - listed} more)" if len(rejected) > listed else ""
    raise CalibrationError(f"only {n} usable {what}, at least {need} are needed"
                           + (f" -- rejected: {why}{more}" if why else ""))


def calibrate_camera_images(
    images: Sequence[str | os.PathLike[str] | ArrayLike],
    board: Board,
    *,
    labels: Sequence[str] | None = None,
    subpix_window: int | None = None,
    on_image: Callable[[int, int], None] | None = None,
    **options: Any,
) -> CalibrationResult:
    """Find the board in images and calibrate the camera.

    Parameters
    ----------
    images : sequence of paths or arrays
        The views, all of one size.
    board : Chessboard or CharucoBoard
    labels : sequence of str, optional
        Names of the images in the result (default: their paths).
    subpix_window : int, optional
        Half-width of the cornerSubPix window, px (default: from the corner spacing).
    on_image : callable(done, total), optional
        Progress of the detection.
    **options
        Passed to :func:`calibrate_camera` (``fix_k3``, ``camera_name``, ``outlier_factor``, ...).

    Raises
    ------
    InputError
        An image is unreadable or of another size (names the file).
    CalibrationError
        Fewer than 3 usable images (lists why each was rejected), or the calibration failed.
    """
    dets, rejected, size = detect_boards(images, board, labels=labels, subpix_window=subpix_window,
                                         on_image=on_image)
    return calibrate_camera([d for d in dets if d is not None], size, rejected=rejected, board=board, **options)


# ---------------------------------------------------------------------------------- output
def calibration_statistics(result: CalibrationResult) -> dict[str, Any]:
    """The statistics written next to the camera_info keys (units in the names)."""
    stats: dict[str, Any] = {
        "rms_px": float(result.rms_px),
        "rms_xy_px": [float(v) for v in result.rms_xy_px],
        "images_used": len(result.images_used),
        "points_used": result.n_points,
        "distortion_terms": "k1 k2 p1 p2" if result.fix_k3 else "k1 k2 p1 p2 k3",
        "std": {k: float(v) for k, v in result.std.items()},
        "per_image_rms_px": {im: float(e) for im, e in zip(result.images_used, result.per_image_rms_px,
                                                           strict=True)},
        "images_rejected": [r.to_dict() for r in result.images_rejected],
    }
    if result.board is not None:
        stats["board"] = result.board.to_dict()
    return stats


def save_calibration(result: CalibrationResult, path: str | os.PathLike[str]) -> Path:
    """Write the camera as ROS camera_info YAML, atomically, with a ``calibration:`` mapping of
    statistics (:func:`calibration_statistics`). :func:`laserkit.camera.load_camera` reads it back
    (it ignores the extra keys)."""
    return save_camera(result.camera, path, extra={"calibration": calibration_statistics(result)})


def residual_figure_png(result: CalibrationResult, *, title: str | None = None,
                        arrow_scale: float | None = None) -> bytes:
    """The residual figure as PNG bytes (see :func:`plot_residuals`).

    Drawn on matplotlib's Agg canvas directly, without pyplot: no global backend switch, no
    window, safe in threads.
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    cam = result.camera
    fig = Figure(figsize=(12, 5.2), dpi=100, layout="constrained")
    FigureCanvasAgg(fig)
    ax1, ax2 = fig.subplots(1, 2, width_ratios=[1, 1.35])
    names = [Path(n).name for n in result.images_used]
    x = np.arange(len(names))
    ax1.bar(x, result.per_image_rms_px, color="tab:blue")
    ax1.axhline(result.rms_px, color="tab:red", lw=1, ls="--", label=f"overall RMS {result.rms_px:.3f} px")
    ax1.set_xticks(x, names, rotation=70, fontsize=7, ha="right")
    ax1.set_ylabel("RMS reprojection error (px)")
    ax1.set_title(f"per image ({len(names)} used, {len(result.images_rejected)} rejected)")
    ax1.legend(fontsize=8)
    pts = np.concatenate([d.corners_px for d in result.detections])
    res = np.concatenate(result.residuals_px)
    mag = np.linalg.norm(res, axis=1)
    scale = arrow_scale or (0.05 * max(cam.width, cam.height) / max(float(np.percentile(mag, 95)), 1e-9))
    q = ax2.quiver(pts[:, 0], pts[:, 1], res[:, 0] * scale, res[:, 1] * scale, mag, angles="xy", scale_units="xy",
                   scale=1.0, cmap="viridis", width=0.0025)
    fig.colorbar(q, ax=ax2, label="residual length (px)")
    ax2.set_xlim(-0.5, cam.width - 0.5)
    ax2.set_ylim(cam.height - 0.5, -0.5)
    ax2.set_aspect("equal")
    ax2.set_xlabel("u (px)")
    ax2.set_ylabel("v (px)")
    ax2.set_title(f"residuals (projected - detected), arrows x{scale:.0f}")
    ax2.plot([cam.cx], [cam.cy], "r+", ms=10)
    fig.suptitle(title or (f"{cam.name}: fx {cam.fx:.2f}  fy {cam.fy:.2f}  cx {cam.cx:.2f}  cy {cam.cy:.2f} px, "
                           f"k1 {cam.dist[0]:.4f}  k2 {cam.dist[1]:.4f}"), fontsize=10)
    buf = io.BytesIO()
    fig.savefig(buf, format="png")
    return buf.getvalue()


def plot_residuals(result: CalibrationResult, path: str | os.PathLike[str], *, title: str | None = None,
                   arrow_scale: float | None = None) -> Path:
    """Save the residual figure as a PNG (matplotlib, Agg backend), atomically.

    Left: the RMS reprojection error of each image used (a bar well above the others is a
    blurred or badly detected view). Right: every residual vector (projected - detected) drawn
    at its corner over the image, magnified ``arrow_scale`` times (default: the 95th percentile
    residual drawn as 5 % of the image); the red cross is the principal point. Random arrows
    mean corner noise; arrows that swirl or grow toward the border mean a distortion model too
    weak for the lens (try ``fix_k3=False``) or a board that is not flat.
    """
    return atomic_write_bytes(path, residual_figure_png(result, title=title, arrow_scale=arrow_scale))

