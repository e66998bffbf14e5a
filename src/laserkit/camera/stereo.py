"""Stereo rigs: the value object, its YAML file, stereo calibration and rectification.

Convention (DESIGN.md, OpenCV's ``stereoCalibrate``): ``p_right = R p_left + T_mm``, i.e. the
pose ``right_from_left``; the baseline is ``|T_mm|``.

File format::

    left:  {camera_info mapping: image_width, image_height, camera_matrix, ...}
    right: {camera_info mapping}
    R: [[r00, r01, r02], [r10, r11, r12], [r20, r21, r22]]
    T_mm: [tx, ty, tz]
    calibration: {...}        # optional statistics, ignored on load

The ``rectification_matrix`` and ``projection_matrix`` of each camera mapping are written with
the rectification of :func:`rectify` (``alpha = 0``), as ROS stereo calibration does, so that
ROS ``stereo_image_proc`` can use the file's halves; they are not read back.

Stereo calibration (:func:`calibrate_stereo`), a deliberate choice of ``cv2.stereoCalibrate``'s
flags (its default, ``CALIB_FIX_INTRINSIC``, keeps the intrinsics given):

1. each camera is calibrated on its own first, on all its views, with outlier rejection
   (:mod:`laserkit.camera.calibration`): this gives good starting intrinsics, uses views that
   only one camera saw, and weeds out bad views;
2. ``cv2.stereoCalibrate`` then refines everything jointly -- both cameras' intrinsics, R, T and
   the board poses -- on the pairs in which both cameras see the board, starting from the
   monocular results (``CALIB_USE_INTRINSIC_GUESS``, plus ``CALIB_FIX_K3`` as in step 1).
   The joint estimate shares one board pose between the two images of a pair, which
   constrains the intrinsics better than either camera alone: on rendered pairs (two webcams,
   90 mm baseline, 10 poses at 400-1500 mm) fixing the monocular intrinsics left R off by
   0.08-0.14 deg and T by up to 1.2 mm, refining brought them to 0.01-0.03 deg and 0.03 mm.

``refine_intrinsics=False`` keeps the monocular intrinsics (``CALIB_FIX_INTRINSIC``): use it
when each camera was calibrated on many more views than the pairs provide (pass the results
as ``left_calibration`` / ``right_calibration``).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from laserkit._fileio import atomic_write_text, dump_yaml, load_yaml_mapping
from laserkit.camera.boards import Board, Chessboard, Detection, Rejection, detect_boards
from laserkit.camera.calibration import (
    MIN_IMAGES,
    CalibrationResult,
    _criteria,
    _require_views,
    calibrate_camera,
)
from laserkit.camera.camera_file import camera_from_dict, camera_to_dict
from laserkit.camera.model import CameraModel
from laserkit.errors import CalibrationError, InputError
from laserkit.geometry import Pose, orthonormalize

__all__ = [
    "StereoRig",
    "StereoCalibrationResult",
    "Rectification",
    "load_stereo",
    "save_stereo",
    "stereo_from_dict",
    "stereo_to_dict",
    "calibrate_stereo",
    "calibrate_stereo_images",
    "save_stereo_calibration",
    "epipolar_distances",
    "rectify",
    "rectified_side_by_side",
]

#: R read from a file may deviate this much from a rotation (|R^T R - I|, max element) and is
#: then made exactly orthonormal; beyond it the file is rejected.
R_FILE_TOLERANCE = 1e-4


@dataclass(frozen=True, eq=False)
class StereoRig:
    """Two calibrated cameras and the transform between them.

    Parameters
    ----------
    left, right : CameraModel
    right_from_left : Pose
        Frames ``right`` <- ``left``: ``p_right = R p_left + T_mm`` (mm).
    """

    left: CameraModel
    right: CameraModel
    right_from_left: Pose

    def __post_init__(self) -> None:
        for name in ("left", "right"):
            if not isinstance(getattr(self, name), CameraModel):
                raise InputError(f"StereoRig {name}: expected a CameraModel, got {type(getattr(self, name)).__name__}")
        p = self.right_from_left
        if not isinstance(p, Pose):
            raise InputError(f"StereoRig right_from_left: expected a Pose, got {type(p).__name__}")
        if (p.dst, p.src) != ("right", "left"):
            raise InputError(f"StereoRig: expected the pose right_from_left, got {p.name} "
                             "(use pose.renamed(dst='right', src='left'))")
        if self.baseline_mm <= 0:
            raise InputError("StereoRig: the baseline is zero (T_mm = 0)")

    @classmethod
    def from_rt(cls, left: CameraModel, right: CameraModel, R: ArrayLike, T_mm: ArrayLike) -> StereoRig:
        """From OpenCV's ``R, T`` (``p_right = R p_left + T``, mm)."""
        return cls(left, right, Pose.from_rt(R, np.ravel(T_mm), "right", "left"))

    @property
    def R(self) -> NDArray[np.float64]:
        """Rotation ``right_from_left``, shape (3, 3)."""
        return self.right_from_left.R

    @property
    def T_mm(self) -> NDArray[np.float64]:
        """Translation ``right_from_left``, shape (3,), mm: the left camera's centre in the right frame."""
        return self.right_from_left.t_mm

    @property
    def left_from_right(self) -> Pose:
        return self.right_from_left.inverse()

    @property
    def baseline_mm(self) -> float:
        """Distance between the camera centres, mm."""
        return float(np.linalg.norm(self.T_mm))

    @property
    def essential(self) -> NDArray[np.float64]:
        """Essential matrix ``E = [T]x R``: ``x_r^T E x_l = 0`` for normalised coordinates."""
        t = self.T_mm
        tx = np.array([[0.0, -t[2], t[1]], [t[2], 0.0, -t[0]], [-t[1], t[0], 0.0]])
        return tx @ self.R

    @property
    def fundamental(self) -> NDArray[np.float64]:
        """Fundamental matrix for undistorted pixels: ``u_r^T F u_l = 0``."""
        F = np.linalg.inv(self.right.K).T @ self.essential @ np.linalg.inv(self.left.K)
        return F / np.linalg.norm(F)

    def projection_matrices(self) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``P_left = K_l [I | 0]`` and ``P_right = K_r [R | T]``, shape (3, 4), mapping points of
        the left camera frame (mm) to undistorted pixels (as ``cv2.triangulatePoints`` expects)."""
        Pl = self.left.K @ np.hstack([np.eye(3), np.zeros((3, 1))])
        Pr = self.right.K @ np.hstack([self.R, self.T_mm[:, None]])
        return Pl, Pr


# ---------------------------------------------------------------------------------- files
def _rotation_from_file(value: Any, source: str) -> NDArray[np.float64]:
    try:
        R = np.array(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{source}: key 'R' must be a 3x3 list of numbers (rows)") from None
    if R.shape != (3, 3):
        raise InputError(f"{source}: key 'R' must be a 3x3 list of rows, got shape {R.shape}")
    if not np.all(np.isfinite(R)):
        raise InputError(f"{source}: key 'R' holds NaN or infinite values")
    err = float(np.abs(R.T @ R - np.eye(3)).max())
    if err > R_FILE_TOLERANCE or np.linalg.det(R) < 0:
        raise InputError(f"{source}: key 'R' is not a rotation matrix (|R^T R - I| = {err:.2g}, "
                         f"det = {np.linalg.det(R):.4f})")
    return orthonormalize(R)


def stereo_from_dict(data: dict[str, Any], source: str = "stereo") -> StereoRig:
    """Build a :class:`StereoRig` from a stereo mapping, naming ``source`` in errors."""
    if not isinstance(data, dict):
        raise InputError(f"{source}: expected a stereo mapping, got {type(data).__name__}")
    for key in ("left", "right", "R", "T_mm"):
        if key not in data:
            raise InputError(f"{source}: missing key '{key}'")
    cams = {}
    for key in ("left", "right"):
        if not isinstance(data[key], dict):
            raise InputError(f"{source}: key '{key}' must be a camera_info mapping, got {type(data[key]).__name__}")
        cams[key] = camera_from_dict(data[key], f"{source}: key '{key}'")
    R = _rotation_from_file(data["R"], source)
    try:
        T = np.array(data["T_mm"], dtype=np.float64)
    except (TypeError, ValueError):
        raise InputError(f"{source}: key 'T_mm' must be 3 numbers (mm)") from None
    if T.shape != (3,) or not np.all(np.isfinite(T)):
        raise InputError(f"{source}: key 'T_mm' must be 3 finite numbers (mm), got {data['T_mm']!r}")
    if np.linalg.norm(T) == 0:
        raise InputError(f"{source}: key 'T_mm' is zero: the cameras cannot be at the same place")
    return StereoRig.from_rt(cams["left"], cams["right"], R, T)


def stereo_to_dict(rig: StereoRig, *, rectification: bool = True) -> dict[str, Any]:
    """The stereo mapping of ``rig``; with ``rectification`` each camera's
    ``rectification_matrix`` / ``projection_matrix`` hold :func:`rectify`'s R1, P1 / R2, P2."""
    left, right = camera_to_dict(rig.left), camera_to_dict(rig.right)
    if rectification:
        rect = rectify(rig)
        for d, Rr, P in ((left, rect.R_left, rect.P_left), (right, rect.R_right, rect.P_right)):
            d["rectification_matrix"]["data"] = [float(v) for v in Rr.ravel()]
            d["projection_matrix"]["data"] = [float(v) for v in P.ravel()]
    return {
        "left": left,
        "right": right,
        "R": [[float(v) for v in row] for row in rig.R],
        "T_mm": [float(v) for v in rig.T_mm],
    }


def load_stereo(path: str | os.PathLike[str]) -> StereoRig:
    """Load a stereo YAML file (see the module docstring).

    Raises
    ------
    InputError
        Naming the file and the key that is missing or wrong.
    """
    return stereo_from_dict(load_yaml_mapping(path, "stereo file"), str(Path(path)))


def save_stereo(rig: StereoRig, path: str | os.PathLike[str], extra: dict[str, Any] | None = None) -> Path:
    """Write ``rig`` as stereo YAML, atomically; ``extra`` keys are appended (units in their names)."""
    data = stereo_to_dict(rig)
    if extra:
        data.update(extra)
    return atomic_write_text(path, dump_yaml(data))


# ---------------------------------------------------------------------------------- epipolar geometry
def epipolar_distances(rig: StereoRig, left_px: ArrayLike, right_px: ArrayLike) -> NDArray[np.float64]:
    """Symmetric epipolar distance of corresponding pixels, shape (N,), px.

    Both point sets are undistorted to ideal pixels first; for each pair the distance of the
    right point to the epipolar line ``F u_l`` and of the left point to ``F^T u_r`` are averaged.
    0 for a perfect rig and perfect correspondences.

    Parameters
    ----------
    left_px, right_px : array_like, shape (N, 2)
        Distorted (measured) pixels ``(u, v)`` of the same points in the two images.
    """
    from laserkit.geometry import as_points

    ul = as_points(left_px, "left_px", dim=2)
    ur = as_points(right_px, "right_px", dim=2)
    if ul.shape != ur.shape:
        raise InputError(f"epipolar_distances: left_px {ul.shape} and right_px {ur.shape} differ in shape")
    xl = rig.left.normalized_from_pixels(ul)
    xr = rig.right.normalized_from_pixels(ur)
    hl = np.column_stack([xl, np.ones(len(xl))]) @ rig.left.K.T
    hr = np.column_stack([xr, np.ones(len(xr))]) @ rig.right.K.T
    F = rig.fundamental
    lr = hl @ F.T          # lines in the right image
    ll = hr @ F            # lines in the left image
    dr = np.abs(np.sum(lr * hr, axis=1)) / np.linalg.norm(lr[:, :2], axis=1)
    dl = np.abs(np.sum(ll * hl, axis=1)) / np.linalg.norm(ll[:, :2], axis=1)
    return 0.5 * (dr + dl)


# ---------------------------------------------------------------------------------- calibration
@dataclass(frozen=True, eq=False)
class StereoCalibrationResult:
    """A stereo calibration and its statistics.

    Attributes
    ----------
    rig : StereoRig
    rms_px : float
        RMS reprojection error of ``cv2.stereoCalibrate`` over both images of the pairs used, px.
    epipolar_error_px : float
        Mean symmetric epipolar distance of the corners of the pairs used, px
        (:func:`epipolar_distances`).
    per_pair_rms_px : tuple of (float, float)
        (left, right) RMS reprojection error of each pair used, px.
    pairs_used : tuple of (str, str)
        (left image, right image) of each pair used.
    pairs_rejected : tuple of Rejection
        Pairs left out; ``image`` reads ``"LEFT | RIGHT"``.
    left, right : CalibrationResult
        The monocular calibrations (all views of each camera).
    refine_intrinsics : bool
        Whether stereoCalibrate refined the intrinsics (else the rig's cameras are the
        monocular ones, ``left.camera`` and ``right.camera``).
    """

    rig: StereoRig
    rms_px: float
    epipolar_error_px: float
    per_pair_rms_px: tuple[tuple[float, float], ...]
    pairs_used: tuple[tuple[str, str], ...]
    pairs_rejected: tuple[Rejection, ...]
    left: CalibrationResult
    right: CalibrationResult
    refine_intrinsics: bool = True

    @property
    def baseline_mm(self) -> float:
        return self.rig.baseline_mm

    def to_dict(self) -> dict[str, Any]:
        """A JSON-ready summary (units in the key names)."""
        rot_deg = float(np.degrees(np.linalg.norm(self.rig.right_from_left.rotvec)))
        return {
            "rms_px": float(self.rms_px),
            "baseline_mm": self.baseline_mm,
            "pairs_used": len(self.pairs_used),
            "pairs_rejected": [r.to_dict() for r in self.pairs_rejected],
            "epipolar_error_px": float(self.epipolar_error_px),
            "T_mm": [float(v) for v in self.rig.T_mm],
            "rotation_deg": rot_deg,
            "R": [[float(v) for v in row] for row in self.rig.R],
            "left_rms_px": float(self.left.rms_px),
            "right_rms_px": float(self.right.rms_px),
            "refine_intrinsics": self.refine_intrinsics,
            "per_pair": [{"left": a, "right": b, "left_rms_px": float(e[0]), "right_rms_px": float(e[1])}
                         for (a, b), e in zip(self.pairs_used, self.per_pair_rms_px, strict=True)],
        }


def _pair_label(a: str, b: str) -> str:
    return f"{a} | {b}"


def _common(dl: Detection, dr: Detection) -> tuple[NDArray, NDArray, NDArray] | None:
    """Object points and both images' corners of the corners seen in both views."""
    common, il, ir = np.intersect1d(dl.ids, dr.ids, return_indices=True)
    if common.size < 6:
        return None
    return dl.object_points_mm[il], dl.corners_px[il], dr.corners_px[ir]


def _corner_order_consistent(dl: Detection, dr: Detection) -> bool:
    """Do the two views list a chessboard's corners in the same direction (first -> last)?"""
    a = dl.corners_px[-1] - dl.corners_px[0]
    b = dr.corners_px[-1] - dr.corners_px[0]
    return float(a @ b) > 0


def _stereo_cv(obj: list, il: list, ir: list, left: CameraModel, right: CameraModel, size: tuple[int, int],
               refine: bool, fix_k3: bool) -> tuple[float, CameraModel, CameraModel, NDArray, NDArray, NDArray]:
    import cv2

    if refine:
        flags = cv2.CALIB_USE_INTRINSIC_GUESS | (cv2.CALIB_FIX_K3 if fix_k3 else 0)
    else:
        flags = cv2.CALIB_FIX_INTRINSIC
    try:
        out = cv2.stereoCalibrateExtended(
            objectPoints=obj, imagePoints1=il, imagePoints2=ir,
            cameraMatrix1=left.K.copy(), distCoeffs1=left.dist.copy(),
            cameraMatrix2=right.K.copy(), distCoeffs2=right.dist.copy(),
            imageSize=size, R=np.eye(3), T=np.zeros((3, 1)), flags=flags, criteria=_criteria())
    except cv2.error as exc:
        msg = str(exc).strip().splitlines()[-1] if str(exc).strip() else "cv2.error"
        raise CalibrationError(f"OpenCV could not calibrate the stereo pair from {len(obj)} views: {msg}") from None
    rms, K1, d1, K2, d2, R, T, _E, _F, _rv, _tv, per_view = out
    if not (np.isfinite(rms) and np.all(np.isfinite(R)) and np.all(np.isfinite(T))
            and np.all(np.isfinite(K1)) and np.all(np.isfinite(K2))):
        raise CalibrationError("stereo calibration diverged (non-finite R, T or intrinsics)")
    if refine:
        left = left.with_(fx=K1[0, 0], fy=K1[1, 1], cx=K1[0, 2], cy=K1[1, 2], dist=np.ravel(d1)[:5])
        right = right.with_(fx=K2[0, 0], fy=K2[1, 1], cx=K2[0, 2], cy=K2[1, 2], dist=np.ravel(d2)[:5])
    return float(rms), left, right, orthonormalize(R), np.ravel(T), np.asarray(per_view, dtype=np.float64)


def calibrate_stereo(
    left_detections: Sequence[Detection | None],
    right_detections: Sequence[Detection | None],
    image_size_left: tuple[int, int],
    image_size_right: tuple[int, int] | None = None,
    *,
    left_rejected: Sequence[Rejection] = (),
    right_rejected: Sequence[Rejection] = (),
    left_calibration: CalibrationResult | None = None,
    right_calibration: CalibrationResult | None = None,
    refine_intrinsics: bool = True,
    fix_k3: bool = True,
    outlier_factor: float = 3.0,
    outlier_min_px: float = 0.25,
    min_pairs: int = MIN_IMAGES,
    board: Board | None = None,
) -> StereoCalibrationResult:
    """Calibrate a stereo rig from board detections in pairs of images.

    Parameters
    ----------
    left_detections, right_detections : sequence of Detection or None
        Pair ``k`` is ``(left_detections[k], right_detections[k])``; None where the board was
        not found. Every detection of a camera takes part in its monocular calibration, the
        pairs with both detections in the stereo estimate.
    image_size_left, image_size_right : (int, int)
        (width, height) of each camera's images, px (right defaults to left).
    left_rejected, right_rejected : sequence of Rejection
        Why detections are missing (reported in ``pairs_rejected``).
    left_calibration, right_calibration : CalibrationResult, optional
        Use these monocular calibrations instead of computing them.
    refine_intrinsics : bool
        Refine the intrinsics in the joint estimate, starting from the monocular ones (default);
        False keeps the monocular intrinsics (see the module docstring).
    fix_k3, outlier_factor, outlier_min_px :
        As for :func:`laserkit.camera.calibration.calibrate_camera`; a pair is an outlier when the
        larger of its two RMS errors stands out that way.
    min_pairs : int
        Fewest pairs for the stereo estimate (>= 3).

    Returns
    -------
    StereoCalibrationResult

    Raises
    ------
    CalibrationError
        Too few usable views or pairs (says which and why), or OpenCV failed.
    InputError
        The two lists differ in length; a square chessboard (its corner order is ambiguous).
    """
    if len(left_detections) != len(right_detections):
        raise InputError(f"stereo: {len(left_detections)} left and {len(right_detections)} right images; "
                         "give them in pairs, in the same order")
    if isinstance(board, Chessboard) and board.cols == board.rows:
        raise InputError(f"stereo: a {board.cols}x{board.rows} chessboard is ambiguous (square); "
                         "use a board with different numbers of columns and rows")
    if min_pairs < MIN_IMAGES:
        raise InputError(f"min_pairs: at least {MIN_IMAGES} pairs are needed, got {min_pairs}")
    size_r = image_size_right or image_size_left
    opts = {"fix_k3": fix_k3, "outlier_factor": outlier_factor, "outlier_min_px": outlier_min_px, "board": board}
    cals = {}
    for side, given, dets, size, rej in (("left", left_calibration, left_detections, image_size_left, left_rejected),
                                         ("right", right_calibration, right_detections, size_r, right_rejected)):
        if given is not None:
            cals[side] = given
            continue
        try:
            cals[side] = calibrate_camera([d for d in dets if d is not None], size, rejected=rej, camera_name=side,
                                          **opts)
        except CalibrationError as exc:
            raise CalibrationError(f"{side} camera: {exc}") from None
    lcal, rcal = cals["left"], cals["right"]
    lwhy = {r.image: r.reason for r in list(left_rejected) + list(lcal.images_rejected)}
    rwhy = {r.image: r.reason for r in list(right_rejected) + list(rcal.images_rejected)}
    left_names = [r.image for r in left_rejected]
    right_names = [r.image for r in right_rejected]
    pairs: list[tuple[str, str, NDArray, NDArray, NDArray]] = []
    rejected: list[Rejection] = []
    li = ri = 0
    for k, (dl, dr) in enumerate(zip(left_detections, right_detections, strict=True)):
        lname = dl.image if dl is not None else (left_names[li] if li < len(left_names) else f"left{k}")
        rname = dr.image if dr is not None else (right_names[ri] if ri < len(right_names) else f"right{k}")
        li += dl is None
        ri += dr is None
        label = _pair_label(lname, rname)
        if dl is None or dr is None:
            why = []
            if dl is None:
                why.append(f"left: {lwhy.get(lname, 'no board')}")
            if dr is None:
                why.append(f"right: {rwhy.get(rname, 'no board')}")
            rejected.append(Rejection(label, "; ".join(why)))
            continue
        if dl.image in lwhy or dr.image in rwhy:
            why = [f"{side}: {w[n]}" for side, w, n in (("left", lwhy, dl.image), ("right", rwhy, dr.image)) if n in w]
            rejected.append(Rejection(label, "; ".join(why)))
            continue
        if dl.method != "charuco" and not _corner_order_consistent(dl, dr):
            rejected.append(Rejection(label, "the two views list the chessboard corners in opposite directions "
                                             "(board held almost at 45 degrees?)"))
            continue
        common = _common(dl, dr)
        if common is None:
            rejected.append(Rejection(label, "fewer than 6 board corners seen in both images"))
            continue
        pairs.append((lname, rname, *common))
    _require_views(len(pairs), min_pairs, rejected, "stereo pair(s)", listed=4)
    while True:
        obj = [np.ascontiguousarray(p[2], dtype=np.float32) for p in pairs]
        il = [np.ascontiguousarray(p[3].reshape(-1, 1, 2), dtype=np.float32) for p in pairs]
        ir = [np.ascontiguousarray(p[4].reshape(-1, 1, 2), dtype=np.float32) for p in pairs]
        rms, lcam, rcam, R, T, per = _stereo_cv(obj, il, ir, lcal.camera, rcal.camera, image_size_left,
                                                refine_intrinsics, fix_k3)
        worst_each = per.max(axis=1)
        worst = int(np.argmax(worst_each))
        med = float(np.median(np.delete(worst_each, worst)))
        e = worst_each[worst]
        if len(pairs) > min_pairs and e > outlier_min_px and e > outlier_factor * med:
            p = pairs.pop(worst)
            rejected.append(Rejection(_pair_label(p[0], p[1]), f"outlier: stereo reprojection error {e:.3f} px is "
                                      f"{e / med:.1f} times the median {med:.3f} px of the other pairs"))
            continue
        break
    try:
        rig = StereoRig.from_rt(lcam, rcam, R, T)
    except InputError as exc:
        raise CalibrationError(f"stereo calibration gave an invalid rig: {exc}") from None
    epi = epipolar_distances(rig, np.concatenate([p[3] for p in pairs]), np.concatenate([p[4] for p in pairs]))
    return StereoCalibrationResult(
        rig=rig,
        rms_px=rms,
        epipolar_error_px=float(np.mean(epi)),
        per_pair_rms_px=tuple((float(a), float(b)) for a, b in per),
        pairs_used=tuple((p[0], p[1]) for p in pairs),
        pairs_rejected=tuple(rejected),
        left=lcal,
        right=rcal,
        refine_intrinsics=refine_intrinsics,
    )


def calibrate_stereo_images(
    left_images: Sequence[str | os.PathLike[str] | ArrayLike],
    right_images: Sequence[str | os.PathLike[str] | ArrayLike],
    board: Board,
    *,
    subpix_window: int | None = None,
    on_image: Callable[[int, int], None] | None = None,
    **options: Any,
) -> StereoCalibrationResult:
    """Find the board in pairs of images and calibrate the rig (see :func:`calibrate_stereo`).

    ``left_images[k]`` and ``right_images[k]`` must be taken at the same time.

    Raises
    ------
    InputError
        Unreadable images or images of different sizes within one camera (names the file);
        different numbers of left and right images.
    CalibrationError
        Too few usable views or pairs (lists the reasons), or the calibration failed.
    """
    if len(left_images) != len(right_images):
        raise InputError(f"stereo: {len(left_images)} left and {len(right_images)} right images; "
                         "give them in pairs, in the same order")
    n = len(left_images)

    def progress(offset: int) -> Callable[[int, int], None] | None:
        if on_image is None:
            return None
        return lambda done, _total: on_image(offset + done, 2 * n)

    dl, rl, size_l = detect_boards(left_images, board, subpix_window=subpix_window, on_image=progress(0))
    dr, rr, size_r = detect_boards(right_images, board, subpix_window=subpix_window, on_image=progress(n))
    return calibrate_stereo(dl, dr, size_l, size_r, left_rejected=rl, right_rejected=rr, board=board, **options)


def save_stereo_calibration(result: StereoCalibrationResult, path: str | os.PathLike[str]) -> Path:
    """Write the rig as stereo YAML, atomically, with a ``calibration:`` mapping of statistics."""
    stats = {
        "rms_px": float(result.rms_px),
        "baseline_mm": result.baseline_mm,
        "epipolar_error_px": float(result.epipolar_error_px),
        "pairs_used": len(result.pairs_used),
        "refine_intrinsics": result.refine_intrinsics,
        "left_rms_px": float(result.left.rms_px),
        "right_rms_px": float(result.right.rms_px),
        "left_std": {k: float(v) for k, v in result.left.std.items()},
        "right_std": {k: float(v) for k, v in result.right.std.items()},
        "pairs_rejected": [r.to_dict() for r in result.pairs_rejected],
    }
    return save_stereo(result.rig, path, extra={"calibration": stats})


# ---------------------------------------------------------------------------------- rectification
@dataclass(frozen=True, eq=False)
class Rectification:
    """``cv2.stereoRectify`` of a rig and the remap tables of both cameras.

    Attributes
    ----------
    R_left, R_right : ndarray, shape (3, 3)
        Rotations from each camera frame to its rectified frame.
    P_left, P_right : ndarray, shape (3, 4)
        Projection matrices of the rectified cameras (left rectified frame, mm, to px).
    Q : ndarray, shape (4, 4)
        Disparity-to-depth matrix.
    size : (int, int)
        (width, height) of the rectified images, px.
    maps_left, maps_right : (ndarray, ndarray)
        ``cv2.remap`` tables (float32 x and y maps).
    """

    R_left: NDArray[np.float64]
    R_right: NDArray[np.float64]
    P_left: NDArray[np.float64]
    P_right: NDArray[np.float64]
    Q: NDArray[np.float64]
    size: tuple[int, int]
    maps_left: tuple[NDArray[np.float32], NDArray[np.float32]]
    maps_right: tuple[NDArray[np.float32], NDArray[np.float32]]

    def remap(self, left: NDArray, right: NDArray) -> tuple[NDArray, NDArray]:
        """Rectified versions of a left and a right image."""
        import cv2

        return (cv2.remap(left, *self.maps_left, cv2.INTER_LINEAR),
                cv2.remap(right, *self.maps_right, cv2.INTER_LINEAR))


def rectify(rig: StereoRig, *, alpha: float = 0.0) -> Rectification:
    """Rectify a rig (``cv2.stereoRectify`` with ``CALIB_ZERO_DISPARITY``) and build the remap tables.

    Parameters
    ----------
    alpha : float
        0 keeps only valid pixels (zoomed in), 1 keeps every source pixel (black borders).
    """
    import cv2

    if not 0.0 <= alpha <= 1.0:
        raise InputError(f"rectify: alpha must be in [0, 1], got {alpha}")
    if rig.left.size != rig.right.size:
        raise InputError(f"rectify: the cameras' image sizes differ ({rig.left.size} and {rig.right.size})")
    size = rig.left.size
    R1, R2, P1, P2, Q, _roi1, _roi2 = cv2.stereoRectify(
        cameraMatrix1=rig.left.K, distCoeffs1=rig.left.dist, cameraMatrix2=rig.right.K, distCoeffs2=rig.right.dist,
        imageSize=size, R=rig.R, T=rig.T_mm.reshape(3, 1), flags=cv2.CALIB_ZERO_DISPARITY, alpha=alpha)
    ml = cv2.initUndistortRectifyMap(rig.left.K, rig.left.dist, R1, P1, size, cv2.CV_32FC1)
    mr = cv2.initUndistortRectifyMap(rig.right.K, rig.right.dist, R2, P2, size, cv2.CV_32FC1)
    return Rectification(R1, R2, P1, P2, Q, size, ml, mr)


def rectified_side_by_side(rig: StereoRig, left: NDArray, right: NDArray, *, line_every_px: int = 32,
                           alpha: float = 0.0, rectification: Rectification | None = None) -> NDArray[np.uint8]:
    """The rectified left and right images side by side, with horizontal epipolar lines.

    After rectification a point's two images lie on the same row: features crossing the green
    lines at the same height in both halves show a good calibration.

    Parameters
    ----------
    left, right : ndarray, shape (H, W) or (H, W, 3)
        Grey or RGB images of the two cameras, uint8.
    line_every_px : int
        Spacing of the lines, px.
    rectification : Rectification, optional
        Reuse a :func:`rectify` result (else computed with ``alpha``).

    Returns
    -------
    ndarray, shape (H, 2 W, 3), uint8, RGB
    """
    import cv2

    rect = rectification or rectify(rig, alpha=alpha)
    imgs = []
    for name, img, cam in (("left", left, rig.left), ("right", right, rig.right)):
        a = np.asarray(img)
        if a.dtype != np.uint8 or a.ndim not in (2, 3) or (a.ndim == 3 and a.shape[2] != 3):
            raise InputError(f"rectified_side_by_side: {name} image must be uint8 (H, W) or (H, W, 3), "
                             f"got {a.dtype} {a.shape}")
        if (a.shape[1], a.shape[0]) != cam.size:
            raise InputError(f"rectified_side_by_side: {name} image is {a.shape[1]}x{a.shape[0]} px, the {name} "
                             f"camera's images are {cam.size[0]}x{cam.size[1]}")
        imgs.append(cv2.cvtColor(a, cv2.COLOR_GRAY2RGB) if a.ndim == 2 else a)
    rl, rr = rect.remap(imgs[0], imgs[1])
    out = np.hstack([rl, rr])
    if line_every_px < 2:
        raise InputError(f"line_every_px must be >= 2, got {line_every_px}")
    for y in range(line_every_px // 2, out.shape[0], line_every_px):
        cv2.line(out, (0, y), (out.shape[1] - 1, y), (0, 255, 0), 1)
    return out
