"""Beam calibration from rendered views of a chessboard on a flat panel."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from laserkit.camera import webcam_camera
from laserkit.camera.boards import Chessboard, board_pose, detect_board
from laserkit.errors import CalibrationError
from laserkit.geometry import Plane, Pose
from laserkit.laser.spots import detect_spots
from laserkit.markers.calibrate import calibrate_beams, fit_beam_line
from laserkit.markers.rig import subject_rig
from laserkit.markers.simulate import perturb_rig
from laserkit.sim import Beam, Lighting, Scene, SceneCamera, Sensor, chessboard_surface, render

CAM = webcam_camera()


def views(true_rig, n=5, seed=0):
    rng = np.random.default_rng(seed)
    out = []
    for k, dist in enumerate(np.linspace(400.0, 900.0, n)):
        R = Rotation.from_euler("xy", rng.uniform(-12, 12, 2), degrees=True).as_matrix()
        # The squares sit left of the axis; the beams (x = +-50 mm) hit the wide white margin.
        world_from_board = Pose.from_rt(R, R @ np.array([-170.0, -60.0, 0.0]) + [0, 0, dist], "world", "board")
        board = chessboard_surface(world_from_board, (6, 5), 20.0, margin_mm=160.0, name="board")
        beams = tuple(Beam(b.origin_mm, b.direction, b.color, 0.01, 0.8, 0.3, name=b.name) for b in true_rig.beams)
        sc = Scene((SceneCamera("c", CAM, Pose.identity("world", "c")),), (board,), beams, Lighting(0.01),
                   Sensor(saturation_mw_mm2=0.02, samples_per_pixel=2), seed=k)
        out.append(render(sc).image)
    return out


@pytest.fixture(scope="module")
def installed():
    true_rig = perturb_rig(subject_rig(), np.radians(0.5), 0.5, np.random.default_rng(7))
    return true_rig, views(true_rig)


def test_calibration_recovers_installed_beams(installed):
    true_rig, images = installed
    board = Chessboard(6, 5, 20.0)
    obs = []
    for k, img in enumerate(images):
        det = detect_board(img, board, label=f"v{k}")
        pose = board_pose(det, CAM)
        n = pose.R[:, 2]
        obs.append((f"v{k}", Plane(n, float(n @ pose.t_mm)), detect_spots(img, ("red",)).spots))
    cal = calibrate_beams(CAM, subject_rig(), obs)
    assert cal.images_used == len(images)
    for fit, truth in zip(cal.fits, true_rig.beams, strict=True):
        ang = np.degrees(np.arccos(np.clip(fit.beam.direction @ truth.direction, -1, 1)))
        # 640x480 camera, 5 views at 400-900 mm: board poses good to ~0.2 mm on the panel.
        assert ang < 0.15, fit.to_dict()
        assert np.linalg.norm(fit.beam.origin_mm[:2] - truth.origin_mm[:2]) < 1.0
        assert fit.rms_mm < 0.3
        assert ang < 5 * np.degrees(fit.direction_std_rad) + 0.01


def test_line_fit_and_errors():
    t = np.linspace(100, 900, 6)
    d = np.array([0.01, -0.02, 1.0])
    d /= np.linalg.norm(d)
    P = np.array([10.0, 20.0, 0.0]) + t[:, None] * d
    o, v, res, ds, os_ = fit_beam_line(P)
    np.testing.assert_allclose(o, [10, 20, 0], atol=1e-9)
    np.testing.assert_allclose(v, d, atol=1e-12)
    with pytest.raises(CalibrationError, match="2 or more"):
        fit_beam_line(P[:1])
    with pytest.raises(CalibrationError, match="found in 0 view"):
        calibrate_beams(CAM, subject_rig(), [("a", Plane([0, 0, 1.0], 500.0), [])])
