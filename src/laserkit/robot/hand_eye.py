"""Hand-eye calibration of a camera on the tool (eye-in-hand): ``tool_from_cam``.

Each view ``k`` pairs the robot's ``base_from_tool_k`` (forward kinematics of the commanded or read
joint angles) with the chessboard's ``cam_from_board_k`` (from ``cv2.solvePnP`` on its corners). The
board does not move, so ``base_from_board = base_from_tool_k @ tool_from_cam @ cam_from_board_k`` is the
same for every view; :func:`calibrate_hand_eye` solves that ``AX = XB`` problem with
``cv2.calibrateHandEye`` and :func:`hand_eye_consistency` measures how constant ``base_from_board``
really is, view by view.

The published system does without the calibration: the camera's axes are taken as the tool's
(rotation identity or small) and the offset is measured by hand. :func:`measured_hand_eye` builds
that transform; pass it to :func:`hand_eye_consistency` to see what it costs on real views.

OpenCV notes: ``calibrateHandEye`` is in 4.13 and 5.1 (not in the Python bindings of 5.0); the
method is passed by keyword and the returned arrays are reshaped explicitly (their shapes are not
the same in every version).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.spatial.transform import Rotation

from laserkit.errors import CalibrationError, EstimationError, InputError
from laserkit.geometry import Pose, as_array, as_vector

__all__ = [
    "HAND_EYE_METHODS",
    "HandEyeConsistency",
    "HandEyeResult",
    "calibrate_hand_eye",
    "hand_eye_consistency",
    "measured_hand_eye",
]

HAND_EYE_METHODS = ("TSAI", "PARK", "HORAUD", "ANDREFF", "DANIILIDIS")


@dataclass(frozen=True, eq=False)
class HandEyeConsistency:
    """How constant the board's base-frame pose stays over the views.

    Attributes
    ----------
    base_from_board : Pose
        The robust centre of the per-view poses: translation the coordinate-wise median, rotation
        the view's rotation with the smallest summed angle to all others (medoid), mm.
    translation_mm : ndarray, shape (N,)
        Distance of each view's board origin from the centre, mm.
    rotation_rad : ndarray, shape (N,)
        Rotation angle of each view's board pose from the centre, rad.
    tolerance_mm, tolerance_rad : float
        The limits the check used.
    """

    base_from_board: Pose
    translation_mm: NDArray[np.float64]
    rotation_rad: NDArray[np.float64]
    tolerance_mm: float
    tolerance_rad: float

    @property
    def translation_spread_mm(self) -> float:
        """Largest per-view translation deviation, mm."""
        return float(self.translation_mm.max())

    @property
    def rotation_spread_rad(self) -> float:
        """Largest per-view rotation deviation, rad."""
        return float(self.rotation_rad.max())

    @property
    def translation_rms_mm(self) -> float:
        return float(np.sqrt(np.mean(self.translation_mm**2)))

    @property
    def rotation_rms_rad(self) -> float:
        return float(np.sqrt(np.mean(self.rotation_rad**2)))

    @property
    def outliers(self) -> NDArray[np.intp]:
        """Indices of the views beyond either tolerance, worst first."""
        score = np.maximum(self.translation_mm / self.tolerance_mm, self.rotation_rad / self.tolerance_rad)
        idx = np.flatnonzero(score > 1.0)
        return idx[np.argsort(-score[idx])]

    @property
    def ok(self) -> bool:
        return self.outliers.size == 0

    def summary(self) -> str:
        """One line: the spreads and the worst views."""
        s = (f"board pose spread over {self.translation_mm.size} views: {self.translation_spread_mm:.2f} mm "
             f"(rms {self.translation_rms_mm:.2f}), {math.degrees(self.rotation_spread_rad):.3f} deg "
             f"(rms {math.degrees(self.rotation_rms_rad):.3f}); tolerance {self.tolerance_mm:g} mm, "
             f"{math.degrees(self.tolerance_rad):g} deg")
        if not self.ok:
            s += f"; inconsistent views: {[int(i) for i in self.outliers]}"
        return s


@dataclass(frozen=True, eq=False)
class HandEyeResult:
    """Result of :func:`calibrate_hand_eye`.

    Attributes
    ----------
    tool_from_cam : Pose
        mm; maps points in the camera's optical frame to the tool frame.
    consistency : HandEyeConsistency
    method : str
    """

    tool_from_cam: Pose
    consistency: HandEyeConsistency
    method: str


def _check_views(base_from_tool: Sequence[Pose], cam_from_board: Sequence[Pose]) -> None:
    if len(base_from_tool) != len(cam_from_board):
        raise InputError(f"hand-eye: {len(base_from_tool)} robot poses but {len(cam_from_board)} board poses")
    for k, (a, b) in enumerate(zip(base_from_tool, cam_from_board, strict=True)):
        if not isinstance(a, Pose) or (a.dst, a.src) != ("base", "tool"):
            got = a.name if isinstance(a, Pose) else type(a).__name__
            raise InputError(f"hand-eye view {k}: expected a Pose base_from_tool, got {got}")
        if not isinstance(b, Pose) or (b.dst, b.src) != ("cam", "board"):
            got = b.name if isinstance(b, Pose) else type(b).__name__
            raise InputError(f"hand-eye view {k}: expected a Pose cam_from_board, got {got}")


def hand_eye_consistency(
    base_from_tool: Sequence[Pose],
    cam_from_board: Sequence[Pose],
    tool_from_cam: Pose,
    *,
    tolerance_mm: float = 3.0,
    tolerance_deg: float = 1.0,
) -> HandEyeConsistency:
    """Per-view deviation of ``base_from_board = base_from_tool @ tool_from_cam @ cam_from_board``.

    Parameters
    ----------
    base_from_tool : sequence of Pose (base_from_tool), length N
    cam_from_board : sequence of Pose (cam_from_board), length N
    tool_from_cam : Pose (tool_from_cam)
    tolerance_mm, tolerance_deg : float
        A view deviating more than this from the centre is inconsistent. The defaults suit the
        tracking arm's 640x480 camera at 250-450 mm from a 9x6 chessboard of 25 mm squares: with
        0.3 px corner noise and a calibrated ``tool_from_cam`` (PARK, 20 views) the largest
        deviation over 20 simulated calibrations was 1.2 mm and 0.6 deg (the rotation spread is
        mostly solvePnP's own rotation noise, 0.27 deg with the true ``tool_from_cam``). A
        3 deg encoder slip on one view moves its board pose by ~20 mm and 3 deg.

    Returns
    -------
    HandEyeConsistency
    """
    _check_views(base_from_tool, cam_from_board)
    if not isinstance(tool_from_cam, Pose) or (tool_from_cam.dst, tool_from_cam.src) != ("tool", "cam"):
        raise InputError("hand-eye: tool_from_cam must be a Pose tool_from_cam")
    if not (tolerance_mm > 0 and tolerance_deg > 0):
        raise InputError(f"hand-eye tolerances must be > 0, got {tolerance_mm} mm, {tolerance_deg} deg")
    if len(base_from_tool) < 2:
        raise EstimationError(f"hand-eye consistency needs at least 2 views, got {len(base_from_tool)}")
    M = np.stack([(a @ tool_from_cam @ b).matrix for a, b in zip(base_from_tool, cam_from_board, strict=True)])
    t = M[:, :3, 3]
    center_t = np.median(t, axis=0)
    # Pairwise rotation angles (N, N) from trace(R_a^T R_b); the medoid is robust to a minority
    # of corrupted views (a mean would be dragged toward them).
    R = M[:, :3, :3]
    cosang = (np.einsum("aji,bji->ab", R, R) - 1.0) / 2.0
    ang = np.arccos(np.clip(cosang, -1.0, 1.0))
    medoid = int(np.argmin(ang.sum(axis=1)))
    center = Pose.from_rt(R[medoid], center_t, "base", "board")
    return HandEyeConsistency(center, np.linalg.norm(t - center_t, axis=1), ang[medoid], float(tolerance_mm),
                              math.radians(tolerance_deg))


def calibrate_hand_eye(
    base_from_tool: Sequence[Pose],
    cam_from_board: Sequence[Pose],
    *,
    method: str = "PARK",
    tolerance_mm: float = 3.0,
    tolerance_deg: float = 1.0,
    on_inconsistent: str = "raise",
) -> HandEyeResult:
    """``tool_from_cam`` from robot poses and board views (``cv2.calibrateHandEye``).

    Parameters
    ----------
    base_from_tool : sequence of Pose (base_from_tool), length N >= 3
        The robot's tool pose at each view (forward kinematics), mm.
    cam_from_board : sequence of Pose (cam_from_board), length N
        The board's pose in the camera at each view (``cv2.solvePnP``), mm.
    method : {"TSAI", "PARK", "HORAUD", "ANDREFF", "DANIILIDIS"}
        OpenCV's ``CALIB_HAND_EYE_<method>``.
    tolerance_mm, tolerance_deg : float
        Consistency limits, see :func:`hand_eye_consistency`.
    on_inconsistent : {"raise", "flag"}
        What to do when a view is beyond the tolerance: raise :class:`CalibrationError` naming the
        worst views, or return the result with ``consistency.ok == False``.

    Returns
    -------
    HandEyeResult

    Raises
    ------
    InputError
        Mismatched lists, wrong frames, unknown method.
    EstimationError
        Fewer than 3 views, or all robot rotations about (nearly) one axis.
    CalibrationError
        OpenCV failed, or (``on_inconsistent="raise"``) the views are inconsistent.
    """
    import cv2

    _check_views(base_from_tool, cam_from_board)
    key = str(method).upper()
    if key not in HAND_EYE_METHODS:
        raise InputError(f"hand-eye method: expected one of {HAND_EYE_METHODS}, got {method!r}")
    if on_inconsistent not in ("raise", "flag"):
        raise InputError(f"on_inconsistent: expected 'raise' or 'flag', got {on_inconsistent!r}")
    n = len(base_from_tool)
    if n < 3:
        raise EstimationError(f"hand-eye calibration needs at least 3 views, got {n}")
    _check_rotation_axes(base_from_tool)
    R_g2b = [np.ascontiguousarray(p.R) for p in base_from_tool]
    t_g2b = [np.ascontiguousarray(p.t_mm.reshape(3, 1)) for p in base_from_tool]
    R_t2c = [np.ascontiguousarray(p.R) for p in cam_from_board]
    t_t2c = [np.ascontiguousarray(p.t_mm.reshape(3, 1)) for p in cam_from_board]
    try:
        R, t = cv2.calibrateHandEye(R_g2b, t_g2b, R_t2c, t_t2c, method=getattr(cv2, f"CALIB_HAND_EYE_{key}"))
    except cv2.error as exc:
        raise CalibrationError(f"hand-eye ({key}): OpenCV failed: {str(exc).strip().splitlines()[-1]}") from None
    R = np.asarray(R, dtype=np.float64).reshape(3, 3)
    t = np.asarray(t, dtype=np.float64).reshape(3)
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
        raise CalibrationError(f"hand-eye ({key}): OpenCV returned non-finite values (degenerate views)")
    if np.array_equal(R, np.eye(3)) and not np.any(t):
        # OpenCV logs "Hand-eye calibration failed! Not enough informative motions" (TSAI) and
        # returns an exact identity instead of raising.
        raise CalibrationError(f"hand-eye ({key}): OpenCV failed (not enough informative motions: include "
                               "larger rotations between views, or use PARK)")
    # OpenCV's rotation is orthonormal to ~1e-9; re-orthonormalise so Pose accepts it exactly.
    U, _, Vt = np.linalg.svd(R)
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    tool_from_cam = Pose.from_rt(R, t, "tool", "cam")
    cons = hand_eye_consistency(base_from_tool, cam_from_board, tool_from_cam, tolerance_mm=tolerance_mm,
                                tolerance_deg=tolerance_deg)
    if not cons.ok and on_inconsistent == "raise":
        raise CalibrationError(f"hand-eye ({key}): {cons.summary()}")
    return HandEyeResult(tool_from_cam, cons, key)


def _check_rotation_axes(base_from_tool: Sequence[Pose], min_angle_deg: float = 2.0) -> None:
    """The relative robot rotations must turn about at least two non-parallel axes."""
    R0 = base_from_tool[0].R
    axes = []
    for p in base_from_tool[1:]:
        rv = Rotation.from_matrix(R0.T @ p.R).as_rotvec()
        ang = float(np.linalg.norm(rv))
        if ang > math.radians(min_angle_deg):
            axes.append(rv / ang)
    if len(axes) >= 2:
        A = np.array(axes)
        s = np.linalg.svd(A, compute_uv=False)
        if s.size >= 2 and s[1] > math.sin(math.radians(min_angle_deg)):
            return
    raise EstimationError(
        "hand-eye: the robot rotations between views turn about a single axis (or barely turn); "
        "tool_from_cam is not determined; vary the tool orientation about two axes"
    )


def measured_hand_eye(translation_mm: ArrayLike, rotation: ArrayLike | None = None) -> Pose:
    """The published simplification: ``tool_from_cam`` with a hand-measured offset.

    Parameters
    ----------
    translation_mm : array_like, shape (3,)
        The camera's optical centre in the tool frame, mm (measured with a ruler).
    rotation : array_like, shape (3, 3), optional
        ``R`` of tool_from_cam; identity by default (camera axes taken as the tool's: assumed small).

    Returns
    -------
    Pose (tool_from_cam)
    """
    t = as_vector(translation_mm, 3, "translation_mm")
    R = np.eye(3) if rotation is None else as_array(rotation, (3, 3), "rotation")
    return Pose.from_rt(R, t, "tool", "cam")
