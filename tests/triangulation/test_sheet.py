"""Ray-plane triangulation and laser-sheet calibration: geometry, rendered boards, real data."""

import functools
import glob

import numpy as np
import pytest

from laserkit.camera import CameraModel, mono_camera
from laserkit.camera.boards import Chessboard
from laserkit.errors import EstimationError, InputError
from laserkit.geometry import Plane, Pose, matrix_from_euler
from laserkit.sim import Lighting, Scene, SceneCamera, Sensor, Sheet, chessboard_surface, render
from laserkit.triangulation.sheet import (
    board_mask,
    calibrate_sheet,
    laser_image,
    load_sheet,
    plane_gap_mm,
    save_sheet,
    sheet_from_mapping,
    triangulate_pixels,
)

BOARD = Chessboard(9, 6, 25.0)
SHEET = Sheet([90.0, 0, 0], [-90.0, 0, 350.0], [0, 1, 0], 60.0, "red", 4.0, 0.25, 0.5, 350.0)
TRUE_PLANE = Plane(SHEET.normal, float(SHEET.normal @ SHEET.origin_mm), "cam")
POSES = [(320, 15, 0), (380, -15, 20), (440, 5, -25), (360, -25, -10)]


# ---------------------------------------------------------------------------------- triangulation
def test_triangulate_pixels_recovers_points_on_the_plane(rng):
    cam = mono_camera()
    plane = Plane([0.2, -0.1, 1.0], 400.0)
    e1, e2 = plane.basis()
    pts = plane.point + rng.uniform(-60, 60, (200, 1)) * e1 + rng.uniform(-60, 60, (200, 1)) * e2
    px = cam.project(pts)
    got, ok = triangulate_pixels(px, cam, plane)
    assert got.shape == (200, 3) and ok.all()
    np.testing.assert_allclose(got, pts, atol=1e-6)


def test_triangulate_pixels_marks_rays_that_miss():
    cam = mono_camera()
    # A plane containing the optical axis direction: rays on one side meet it behind the camera.
    plane = Plane([1.0, 0.0, 0.0], 50.0)
    got, ok = triangulate_pixels([[600.0, 240.0], [40.0, 240.0]], cam, plane)
    assert ok.tolist() == [True, False]
    assert np.isnan(got[1]).all() and np.isfinite(got[0]).all()
    assert triangulate_pixels(np.zeros((0, 2)), cam, plane)[0].shape == (0, 3)
    with pytest.raises(InputError, match="pixels"):
        triangulate_pixels(np.zeros((3, 3)), cam, plane)


# ---------------------------------------------------------------------------------- rendered boards
@functools.cache
def render_board_images():
    """The mono camera's images of a 9x6 board in four poses, crossed by the laser sheet."""
    cam = mono_camera("cam")
    centre = np.array([(BOARD.cols - 1) * 25 / 2, (BOARD.rows - 1) * 25 / 2, 0])
    imgs = []
    for k, (z, ax, ay) in enumerate(POSES):
        R = matrix_from_euler("xyz", np.radians([ax, ay, 0]))
        surf = chessboard_surface(Pose.from_rt(R, np.array([0.0, 0.0, z]) - R @ centre, "world", "board"),
                                  BOARD.pattern_size, 25.0, name="board")
        sc = Scene((SceneCamera("cam", cam, Pose.identity("world", "cam")),), (surf,), (SHEET,), Lighting(0.008),
                   Sensor(mono=True, saturation_mw_mm2=0.02), seed=k)
        imgs.append(render(sc).image)
    return cam, imgs


@pytest.fixture(scope="module")
def board_images():
    return render_board_images()


def test_sheet_calibration_on_rendered_boards_matches_truth(board_images):
    cam, imgs = board_images
    res = calibrate_sheet(imgs, cam, BOARD)
    assert len(res.images_used) >= 3
    assert np.degrees(res.plane.angle_to(TRUE_PLANE)) < 0.1
    assert abs(plane_gap_mm(res.plane, TRUE_PLANE, res.centroid_mm)[0]) < 0.05
    assert res.rms_mm < 0.1 and res.n_points > 300
    # The uncertainty is small and of the order of the errors.
    assert 0 < res.normal_std_deg < 0.1 and 0 < res.offset_std_at_centroid_mm < 0.05
    d = res.to_dict()
    assert {"plane", "rms_mm", "points", "images_used", "normal_std_deg", "distance_std_mm", "covariance"} <= set(d)
    for rej in res.images_rejected:
        assert "laser points" in rej.reason


def test_sheet_calibration_needs_two_board_poses(board_images):
    cam, imgs = board_images
    with pytest.raises(EstimationError, match="at least 2 usable"):
        calibrate_sheet(imgs[:1], cam, BOARD)
    # The same pose twice: all points on one line.
    with pytest.raises(EstimationError, match="one line"):
        calibrate_sheet([imgs[0], imgs[0]], cam, BOARD)
    blank = np.zeros_like(imgs[0])
    with pytest.raises(EstimationError, match="no chessboard"):
        calibrate_sheet([blank, imgs[0]], cam, BOARD)
    with pytest.raises(InputError, match="camera"):
        calibrate_sheet([imgs[0][:200]], cam, BOARD)
    with pytest.raises(InputError, match="no images"):
        calibrate_sheet([], cam, BOARD)


def test_board_mask_and_laser_image(board_images):
    from laserkit.camera.boards import detect_board
    from laserkit.triangulation.sheet import board_pose

    cam, imgs = board_images
    pose = board_pose(detect_board(imgs[0], BOARD), cam)
    m = board_mask(BOARD, pose, cam)
    assert m.shape == (480, 640) and 0.2 < m.mean() < 0.9
    rgb = np.zeros((4, 4, 3), np.uint8)
    rgb[..., 0] = 200
    rgb[..., 1] = 50
    assert laser_image(rgb).max() == 150 and laser_image(rgb, "green").max() == 0
    with pytest.raises(InputError, match="colour"):
        laser_image(np.zeros((4, 4)), "red")


# ---------------------------------------------------------------------------------- files
def test_sheet_file_round_trip_and_errors(tmp_path, board_images):
    p = save_sheet(TRUE_PLANE, tmp_path / "sheet.yaml")
    got = load_sheet(p)
    np.testing.assert_allclose(got.normal, TRUE_PLANE.normal)
    assert got.distance_mm == pytest.approx(TRUE_PLANE.distance_mm)
    for data, match in [({"normal": [0, 0, 1]}, "missing key 'distance_mm'"),
                        ({"distance_mm": 3}, "missing key 'normal'"),
                        ({"normal": [0, 0], "distance_mm": 3}, "'normal' must be 3"),
                        ({"normal": [0, 0, 0], "distance_mm": 3}, "zero vector"),
                        ({"normal": [0, 0, 2], "distance_mm": 3}, "unit vector"),
                        ({"normal": [0, 0, 1], "distance_mm": -3}, "'distance_mm' must be > 0"),
                        ({"normal": [0, 0, 1], "distance_mm": "x"}, "finite number")]:
        with pytest.raises(InputError, match=match):
            sheet_from_mapping(data, "s.yaml")
    (tmp_path / "bad.yaml").write_text("normal: [0, 0, 1]\n")
    with pytest.raises(InputError, match="bad.yaml: missing key 'distance_mm'"):
        load_sheet(tmp_path / "bad.yaml")
    with pytest.raises(InputError, match="not found"):
        load_sheet(tmp_path / "nope.yaml")


# ---------------------------------------------------------------------------------- real data
BOUGUET = CameraModel(1152, 768, 819.406791222571201, 819.949132146259899, 590.564899000958235, 353.699037515248278,
                      np.array([0.098476748821441, -0.183130346173796, -0.007835704471126, 0.000203237223813, 0.0]),
                      "bouguet")


@pytest.mark.realdata
def test_real_laser_plane_matches_reference(real_data):
    import scipy.io as sio

    root = real_data / "laser-plane-real"
    images = sorted(glob.glob(str(root / "laser" / "image*.png")))
    res = calibrate_sheet(images, BOUGUET, Chessboard(11, 7, 21.167, 21.125))
    m = sio.loadmat(root / "LaserPlane_Results.mat")
    pl = m["laserPlane"].ravel()
    ref = Plane(pl[:3], -pl[3], "cam")   # the toolbox's n.X + d = 0 in laserkit's convention
    pts = m["LPts"][:3].T
    assert len(res.images_used) == 14
    assert np.degrees(res.plane.angle_to(ref)) < 1.0
    # Distance compared where the boards were: the gap along the reference normal at the
    # reference points' centroid, and the largest gap over all reference points.
    assert abs(plane_gap_mm(res.plane, ref, pts.mean(axis=0))[0]) < 2.0
    assert np.abs(plane_gap_mm(res.plane, ref, pts)).max() < 2.0
    ref_rms = float(np.sqrt(np.mean(ref.signed_distance(pts) ** 2)))
    assert ref_rms == pytest.approx(0.503, abs=0.01)
    assert res.rms_mm < ref_rms
