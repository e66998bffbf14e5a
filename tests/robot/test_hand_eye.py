"""Hand-eye calibration on synthetic views of the tracking arm.

The camera (the 640x480 webcam preset, with its distortion) sits 30/-15/20 mm from the tool
origin, looking along the laser with a 1-2 deg misalignment. A 9x6 chessboard of 25 mm squares
stands 450 mm in front of the robot. Each view aims the laser at a random point of a 240 x 200 mm
area around the board with a random shoulder angle (+-70 deg), keeps the views that see the whole
board, projects the corners through
``CameraModel.project``, adds 0.3 px Gaussian noise (a good chessboard corner detector) and
recovers ``cam_from_board`` with ``cv2.solvePnP``.

Tolerance of the noisy recovery: over 20 seeds of this set-up (20 views, PARK) the error of
``tool_from_cam`` had a median of 0.97 mm / 0.17 deg and a maximum of 6.9 mm / 0.29 deg (HORAUD
the same, TSAI 1.3 / 7.3 mm, ANDREFF 2.2 / 11 mm, DANIILIDIS 6.6 / 15 mm). The translation is the
weak part: the 3-axis arm cannot roll its tool and its rotations are limited to those that keep
the board in view, so little separates the camera offset from the board position. The test allows
8 mm and 0.5 deg for PARK; noise-free views must give the exact transform (1e-4 mm) with every
method, which checks the frames and OpenCV's conventions.
"""

import math

import cv2
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from laserkit.camera.presets import webcam_camera
from laserkit.errors import CalibrationError, EstimationError, InputError
from laserkit.geometry import Pose
from laserkit.robot.arm import published_arm
from laserkit.robot.hand_eye import (
    HAND_EYE_METHODS,
    calibrate_hand_eye,
    hand_eye_consistency,
    measured_hand_eye,
)
from laserkit.robot.pointing import UnreachableError

ARM = published_arm()
CAM = webcam_camera()
COLS, ROWS, SQUARE = 9, 6, 25.0
BOARD = np.array([[i * SQUARE, j * SQUARE, 0.0] for j in range(ROWS) for i in range(COLS)])
# camera axes in the base frame at the home posture: x = -y_base (right), y = -z_base (down), z = +x_base
_AXES = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
MISALIGN = Rotation.from_euler("xyz", [1.5, -2.0, 1.0], degrees=True).as_matrix()
R_TOOL_CAM = ARM.base_from_tool(np.zeros(3)).R.T @ _AXES @ MISALIGN
TOOL_FROM_CAM = Pose.from_rt(R_TOOL_CAM, [30.0, -15.0, 20.0], "tool", "cam")
CENTER = np.array([450.0, 0.0, 150.0])
BASE_FROM_BOARD = Pose.from_rt(_AXES, CENTER - _AXES @ [(COLS - 1) * SQUARE / 2, (ROWS - 1) * SQUARE / 2, 0],
                               "base", "board")


def make_views(seed, n=20, sigma_px=0.3):
    rng = np.random.default_rng(seed)
    base_from_tool, cam_from_board = [], []
    while len(base_from_tool) < n:
        target = CENTER + [0.0, rng.uniform(-120, 120), rng.uniform(-100, 100)]
        try:
            q = ARM.aim(target, free_value_rad=math.radians(rng.uniform(-70, 70))).joints_rad
        except UnreachableError:
            continue
        b_t = ARM.base_from_tool(q)
        p_cam = ((b_t @ TOOL_FROM_CAM).inverse() @ BASE_FROM_BOARD).apply(BOARD)
        if np.any(p_cam[:, 2] <= 0):
            continue
        uv = CAM.project(p_cam)
        if not CAM.in_image(uv, margin_px=2).all():
            continue
        uv = uv + rng.normal(0.0, sigma_px, uv.shape)
        ok, rvec, tvec = cv2.solvePnP(BOARD.reshape(-1, 1, 3), uv.reshape(-1, 1, 2), CAM.K, CAM.dist,
                                      flags=cv2.SOLVEPNP_ITERATIVE)
        assert ok
        base_from_tool.append(b_t)
        cam_from_board.append(Pose.from_rotvec(np.asarray(rvec).reshape(3), np.asarray(tvec).reshape(3), "cam",
                                               "board"))
    return base_from_tool, cam_from_board


@pytest.fixture(scope="module")
def noiseless():
    return make_views(0, n=20, sigma_px=0.0)


@pytest.fixture(scope="module")
def noisy():
    return [make_views(seed) for seed in range(3)]


@pytest.mark.parametrize("method", HAND_EYE_METHODS)
def test_exact_on_noise_free_views(noiseless, method):
    res = calibrate_hand_eye(*noiseless, method=method)
    assert res.method == method and res.tool_from_cam.name == "tool_from_cam"
    dt, dr = res.tool_from_cam.distance_to(TOOL_FROM_CAM)
    assert dt < 1e-4 and dr < 1e-6
    assert res.consistency.ok and res.consistency.translation_spread_mm < 1e-4
    dt, dr = res.consistency.base_from_board.distance_to(BASE_FROM_BOARD)
    assert dt < 1e-4 and dr < 1e-6


def test_recovers_tool_from_cam_with_pixel_noise(noisy):
    for views in noisy:
        res = calibrate_hand_eye(*views)  # PARK
        dt, dr = res.tool_from_cam.distance_to(TOOL_FROM_CAM)
        assert dt < 8.0 and math.degrees(dr) < 0.5
        c = res.consistency
        assert c.ok and c.translation_spread_mm < 3.0 and math.degrees(c.rotation_spread_rad) < 1.0
        assert c.translation_mm.shape == (20,) and c.rotation_rad.shape == (20,)


def test_consistency_catches_a_corrupted_view(noisy):
    base_from_tool, cam_from_board = noisy[0]
    bad = list(base_from_tool)
    # a 3 deg slip of the yaw encoder on view 7: its board pose lands ~20 mm away
    bad[7] = Pose.from_rt(Rotation.from_euler("z", 3, degrees=True).as_matrix(), [0, 0, 0], "base", "base") @ bad[7]
    with pytest.raises(CalibrationError, match=r"inconsistent views: \[7"):
        calibrate_hand_eye(bad, cam_from_board)
    res = calibrate_hand_eye(bad, cam_from_board, on_inconsistent="flag")
    assert not res.consistency.ok and res.consistency.outliers[0] == 7
    assert "inconsistent views" in res.consistency.summary()
    # with the true tool_from_cam only the slipped view stands out
    c = hand_eye_consistency(bad, cam_from_board, TOOL_FROM_CAM)
    assert list(c.outliers) == [7] and c.translation_mm[7] > 15.0


def test_published_simplification(noisy):
    base_from_tool, cam_from_board = noisy[0]
    # rotation assumed to be the nominal camera mounting (the 1-2 deg misalignment ignored),
    # translation measured by hand to the millimetre
    guess = measured_hand_eye([31.0, -14.0, 21.0], R_TOOL_CAM @ MISALIGN.T)
    assert guess.name == "tool_from_cam"
    c_guess = hand_eye_consistency(base_from_tool, cam_from_board, guess)
    c_cal = calibrate_hand_eye(base_from_tool, cam_from_board).consistency
    # the misalignment shows up as a larger spread of the board pose than after calibration
    assert c_guess.rotation_spread_rad > 1.5 * c_cal.rotation_spread_rad
    assert c_guess.translation_spread_mm > c_cal.translation_spread_mm
    np.testing.assert_allclose(measured_hand_eye([1, 2, 3]).R, np.eye(3))


def test_errors(noiseless):
    b_t, c_b = noiseless
    with pytest.raises(InputError, match="20 robot poses but 19 board poses"):
        calibrate_hand_eye(b_t, c_b[:-1])
    with pytest.raises(InputError, match="expected a Pose cam_from_board, got board_from_cam"):
        calibrate_hand_eye(b_t, [c_b[0].inverse()] + list(c_b[1:]))
    with pytest.raises(InputError, match="method"):
        calibrate_hand_eye(b_t, c_b, method="SHAH")
    with pytest.raises(InputError, match="on_inconsistent"):
        calibrate_hand_eye(b_t, c_b, on_inconsistent="warn")
    with pytest.raises(EstimationError, match="at least 3 views"):
        calibrate_hand_eye(b_t[:2], c_b[:2])
    with pytest.raises(InputError, match="tool_from_cam"):
        hand_eye_consistency(b_t, c_b, TOOL_FROM_CAM.inverse())
    with pytest.raises(InputError, match="tolerances"):
        hand_eye_consistency(b_t, c_b, TOOL_FROM_CAM, tolerance_mm=0)
    # yaw only: every relative rotation about the base z axis, the offset along it undetermined
    yaw = [Pose.from_rt(Rotation.from_euler("z", a, degrees=True).as_matrix(), [0, 0, 0], "base", "base") @ b_t[0]
           for a in (0, 10, 20, 30)]
    with pytest.raises(EstimationError, match="single axis"):
        calibrate_hand_eye(yaw, c_b[:4])


def test_tsai_failure_is_an_error_not_an_identity():
    # OpenCV's TSAI gives up on these 12 views ("not enough informative motions") and returns an
    # exact identity in 5.1; that must surface as an error (older versions may solve them)
    views = make_views(0, n=12, sigma_px=0.0)
    try:
        res = calibrate_hand_eye(*views, method="TSAI")
    except CalibrationError as exc:
        assert "informative motions" in str(exc)
    else:
        assert res.tool_from_cam.distance_to(TOOL_FROM_CAM)[0] < 1e-4
