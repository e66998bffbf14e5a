"""Stereo rigs: the value object, the YAML file and its errors, stereo calibration on rendered
pairs with known ground truth, epipolar distances and rectification."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import yaml

from laserkit.camera import camera_to_dict, webcam_camera
from laserkit.camera.boards import Chessboard, Rejection, detect_board
from laserkit.camera.stereo import (
    StereoRig,
    calibrate_stereo,
    calibrate_stereo_images,
    epipolar_distances,
    load_stereo,
    rectified_side_by_side,
    rectify,
    save_stereo,
    save_stereo_calibration,
    stereo_to_dict,
)
from laserkit.errors import CalibrationError, InputError
from laserkit.geometry import Pose, rot_y
from tests.camera.test_calibration import (
    BOARD,
    N_PAIRS,
    left_detections,
    rendered_pairs,
    stereo_truth,
    synthetic_detections,
    true_right_from_left,
)


def simple_rig(baseline: float = 80.0) -> StereoRig:
    left = webcam_camera("left")
    right = webcam_camera("right").with_(fx=590.0, cx=322.0)
    return StereoRig.from_rt(left, right, rot_y(np.radians(2.0)), [-baseline, 0.5, 1.0])


@pytest.fixture(scope="module")
def right_detections():
    return tuple(detect_board(im, BOARD, label=f"right{k:02d}.png") for k, im in enumerate(rendered_pairs()[1]))


@pytest.fixture(scope="module")
def stereo_result(right_detections):
    left, right, *_ = stereo_truth()
    return calibrate_stereo(left_detections(), right_detections, left.size, board=BOARD)


# ---------------------------------------------------------------------------------- value object
def test_rig_properties_and_conventions():
    rig = simple_rig()
    assert rig.baseline_mm == pytest.approx(np.linalg.norm([-80, 0.5, 1.0]))
    assert rig.right_from_left.name == "right_from_left" and rig.left_from_right.name == "left_from_right"
    # p_right = R p_left + T
    p_left = np.array([[10.0, -20.0, 700.0]])
    np.testing.assert_allclose(rig.right_from_left.apply(p_left)[0], rig.R @ p_left[0] + rig.T_mm)
    # Projection matrices agree with the camera models (no distortion on ideal pixels) and
    # with cv2.triangulatePoints.
    import cv2

    P = np.array([[-100.0, 50.0, 600.0], [30.0, -40.0, 900.0], [120.0, 80.0, 1400.0]])
    Pl, Pr = rig.projection_matrices()
    ul = (P @ Pl[:, :3].T + Pl[:, 3]) / (P @ Pl[2, :3] + Pl[2, 3])[:, None]
    ur_h = P @ Pr[:, :3].T + Pr[:, 3]
    ur = ur_h / ur_h[:, 2:]
    np.testing.assert_allclose(ul[:, :2], rig.left.with_(dist=np.zeros(5)).project(P), atol=1e-9)
    np.testing.assert_allclose(ur[:, :2], rig.right.with_(dist=np.zeros(5)).project(rig.right_from_left.apply(P)),
                               atol=1e-9)
    X = cv2.triangulatePoints(Pl, Pr, ul[:, :2].T, ur[:, :2].T)
    np.testing.assert_allclose((X[:3] / X[3]).T, P, atol=1e-6)
    # Epipolar constraint.
    F = rig.fundamental
    hl = np.column_stack([ul[:, :2], np.ones(3)])
    np.testing.assert_allclose(np.einsum("ni,ij,nj->n", ur, F, hl), 0, atol=1e-9)


def test_rig_validation():
    left, right = webcam_camera("left"), webcam_camera("right")
    with pytest.raises(InputError, match="expected the pose right_from_left, got left_from_right"):
        StereoRig(left, right, Pose.from_rt(np.eye(3), [80, 0, 0], "left", "right"))
    with pytest.raises(InputError, match="baseline is zero"):
        StereoRig.from_rt(left, right, np.eye(3), [0, 0, 0])
    with pytest.raises(InputError, match="CameraModel"):
        StereoRig("left.yaml", right, Pose.from_rt(np.eye(3), [80, 0, 0], "right", "left"))


# ---------------------------------------------------------------------------------- file
def test_yaml_roundtrip(tmp_path):
    rig = simple_rig()
    p = save_stereo(rig, tmp_path / "stereo.yaml", extra={"note": "test"})
    back = load_stereo(p)
    assert back.left == rig.left and back.right == rig.right
    np.testing.assert_allclose(back.R, rig.R, atol=1e-15)
    np.testing.assert_allclose(back.T_mm, rig.T_mm, atol=1e-12)
    data = yaml.safe_load(p.read_text())
    assert list(data)[:4] == ["left", "right", "R", "T_mm"] and data["note"] == "test"
    assert len(data["R"]) == 3 and all(len(r) == 3 for r in data["R"]) and len(data["T_mm"]) == 3
    # The camera halves are ROS camera_info with the rectification of rectify().
    rect = rectify(rig)
    np.testing.assert_allclose(np.reshape(data["left"]["projection_matrix"]["data"], (3, 4)), rect.P_left)
    np.testing.assert_allclose(np.reshape(data["right"]["rectification_matrix"]["data"], (3, 3)), rect.R_right)


def _good_dict() -> dict:
    return stereo_to_dict(simple_rig(), rectification=False)


@pytest.mark.parametrize("mutate, match", [
    (lambda d: d.pop("left"), "missing key 'left'"),
    (lambda d: d.pop("T_mm"), "missing key 'T_mm'"),
    (lambda d: d.update(right=[1, 2]), "key 'right' must be a camera_info mapping"),
    (lambda d: d["left"].pop("camera_matrix"), "key 'left': missing key 'camera_matrix'"),
    (lambda d: d["right"]["distortion_coefficients"].update(data=[0.1]),
     "key 'right': key 'distortion_coefficients'"),
    (lambda d: d.update(R=[[1, 0, 0], [0, 1, 0]]), "key 'R' must be a 3x3 list of rows"),
    (lambda d: d.update(R=[[1, 0, 0], [0, 1, 0], [0, 0, "x"]]), "key 'R' must be a 3x3 list of numbers"),
    (lambda d: d.update(R=[[1, 0, 0], [0, 1, 0], [0, 0, 2]]), "key 'R' is not a rotation"),
    (lambda d: d.update(R=[[1, 0, 0], [0, 1, 0], [0, 0, -1]]), "key 'R' is not a rotation"),
    (lambda d: d.update(R=[[1, 0, 0], [0, 1, 0], [0, 0, float("nan")]]), "key 'R' holds NaN"),
    (lambda d: d.update(T_mm=[80, 0]), "key 'T_mm' must be 3 finite numbers"),
    (lambda d: d.update(T_mm=[80, 0, float("inf")]), "key 'T_mm' must be 3 finite numbers"),
    (lambda d: d.update(T_mm="far"), "key 'T_mm' must be 3"),
    (lambda d: d.update(T_mm=[0, 0, 0]), "key 'T_mm' is zero"),
])
def test_bad_files_name_file_and_key(tmp_path, mutate, match):
    d = _good_dict()
    mutate(d)
    p = tmp_path / "stereo.yaml"
    p.write_text(yaml.safe_dump(d))
    with pytest.raises(InputError, match=match) as exc:
        load_stereo(p)
    assert str(p) in str(exc.value)


def test_missing_and_garbage_files(tmp_path):
    with pytest.raises(InputError, match="nope.yaml: stereo file not found"):
        load_stereo(tmp_path / "nope.yaml")
    p = tmp_path / "list.yaml"
    p.write_text("- 1\n")
    with pytest.raises(InputError, match="mapping"):
        load_stereo(p)


def test_slightly_rounded_rotation_is_accepted(tmp_path):
    d = _good_dict()
    d["R"] = [[round(v, 6) for v in row] for row in d["R"]]
    p = tmp_path / "stereo.yaml"
    p.write_text(yaml.safe_dump(d))
    R = load_stereo(p).R
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=1e-12)
    np.testing.assert_allclose(R, simple_rig().R, atol=2e-6)


def test_save_is_atomic(tmp_path, monkeypatch):
    import laserkit._fileio as fio

    target = tmp_path / "stereo.yaml"
    target.write_text("old")

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(fio.os, "replace", boom)
    with pytest.raises(OSError):
        save_stereo(simple_rig(), target)
    assert target.read_text() == "old"
    assert [x.name for x in tmp_path.iterdir()] == ["stereo.yaml"]


# ---------------------------------------------------------------------------------- epipolar distances
def test_epipolar_distance_zero_for_true_points_and_known_offset():
    rig = simple_rig()
    rng = np.random.default_rng(1)
    P = np.column_stack([rng.uniform(-200, 200, 50), rng.uniform(-150, 150, 50), rng.uniform(500, 1500, 50)])
    ul = rig.left.project(P)
    ur = rig.right.project(rig.right_from_left.apply(P))
    np.testing.assert_allclose(epipolar_distances(rig, ul, ur), 0, atol=1e-7)
    # A parallel, distortion-free rig: epipolar lines are rows; moving the right point down
    # by 1 px puts both points 1 px from the other's line.
    cam = webcam_camera().with_(dist=np.zeros(5))
    par = StereoRig.from_rt(cam, cam, np.eye(3), [-80, 0, 0])
    ul = cam.project(P)
    ur = cam.project(par.right_from_left.apply(P)) + [0.0, 1.0]
    np.testing.assert_allclose(epipolar_distances(par, ul, ur), 1.0, atol=1e-9)
    with pytest.raises(InputError, match="differ in shape"):
        epipolar_distances(par, ul, ur[:3])


# ---------------------------------------------------------------------------------- calibration
def test_stereo_calibration_recovers_rig(stereo_result):
    """Ten rendered pairs at 400-1500 mm, corner noise about 0.03 px (RMS 0.04 px).

    Tolerances: the rotation and translation errors over four random sets of poses were
    0.01-0.03 deg and 0.01-0.03 mm (baseline within 0.01 mm); we allow about 3 times that. A
    rotation error of 0.1 deg would move a point at the image border by 1 px, far above
    the noise; 0.1 mm is 0.1 % of the baseline. Intrinsics: within 4 standard deviations of the
    monocular estimate (about 0.5 px) and 0.3 %.
    """
    res = stereo_result
    truth = true_right_from_left()
    dt, dr = res.rig.right_from_left.distance_to(truth)
    assert dr < np.radians(0.1), np.degrees(dr)
    assert dt < 0.1, dt
    assert abs(res.baseline_mm - np.linalg.norm(truth.t_mm)) < 0.05
    assert res.rms_px < 0.08 and res.epipolar_error_px < 0.08
    assert len(res.pairs_used) == N_PAIRS and res.pairs_rejected == ()
    left, right, *_ = stereo_truth()
    for est, true, mono in ((res.rig.left, left, res.left), (res.rig.right, right, res.right)):
        for name in ("fx", "fy", "cx", "cy"):
            err = getattr(est, name) - getattr(true, name)
            assert abs(err) < max(4 * mono.std[f"{name}_px"], 0.3) and abs(err) < 0.003 * true.fx, (name, err)
    assert res.rig.left.name == "left" and res.rig.right.name == "right"
    assert res.refine_intrinsics


def test_fixed_intrinsics_keep_the_monocular_cameras(stereo_result, right_detections):
    left, *_ = stereo_truth()
    res = calibrate_stereo(left_detections(), right_detections, left.size, board=BOARD, refine_intrinsics=False,
                           left_calibration=stereo_result.left, right_calibration=stereo_result.right)
    assert res.rig.left == stereo_result.left.camera and res.rig.right == stereo_result.right.camera
    dt, dr = res.rig.right_from_left.distance_to(true_right_from_left())
    assert dr < np.radians(0.3) and dt < 2.0  # coarser: the monocular intrinsics' errors go into R, T


def test_rectification_puts_corners_on_the_same_row(stereo_result, right_detections):
    import cv2

    rig = stereo_result.rig
    rect = rectify(rig)
    dl, dr = left_detections()[0], right_detections[0]
    pl = cv2.undistortPoints(dl.corners_px.reshape(-1, 1, 2), rig.left.K, rig.left.dist, R=rect.R_left,
                             P=rect.P_left).reshape(-1, 2)
    pr = cv2.undistortPoints(dr.corners_px.reshape(-1, 1, 2), rig.right.K, rig.right.dist, R=rect.R_right,
                             P=rect.P_right).reshape(-1, 2)
    assert np.abs(pl[:, 1] - pr[:, 1]).max() < 0.15
    assert np.all(pl[:, 0] > pr[:, 0])  # positive disparity
    left_img, right_img = rendered_pairs()[0][0], rendered_pairs()[1][0]
    view = rectified_side_by_side(rig, left_img, right_img, line_every_px=40, rectification=rect)
    assert view.shape == (480, 1280, 3) and view.dtype == np.uint8
    assert np.all(view[20, :, :] == [0, 255, 0])   # a line
    gray = rectified_side_by_side(rig, left_img[:, :, 0], right_img[:, :, 0])
    assert gray.shape == (480, 1280, 3)
    with pytest.raises(InputError, match="right image is 320x240 px, the right camera's images are 640x480"):
        rectified_side_by_side(rig, left_img, right_img[::2, ::2])
    with pytest.raises(InputError, match="alpha"):
        rectify(rig, alpha=2.0)


def test_save_stereo_calibration(tmp_path, stereo_result):
    p = save_stereo_calibration(stereo_result, tmp_path / "stereo.yaml")
    back = load_stereo(p)
    np.testing.assert_allclose(back.T_mm, stereo_result.rig.T_mm)
    stats = yaml.safe_load(p.read_text())["calibration"]
    assert stats["baseline_mm"] == pytest.approx(stereo_result.baseline_mm)
    assert stats["pairs_used"] == N_PAIRS and "epipolar_error_px" in stats


def test_pairs_missing_a_side_are_rejected_with_reason(right_detections):
    left, *_ = stereo_truth()
    dl = list(left_detections())
    dr = list(right_detections)
    dr[2] = None
    res = calibrate_stereo(dl, dr, left.size, board=BOARD,
                           right_rejected=[Rejection("right02.png", "no chessboard with 9x6 inner corners found")])
    assert len(res.pairs_used) == N_PAIRS - 1
    assert [r.to_dict() for r in res.pairs_rejected] == [
        {"image": "left02.png | right02.png", "reason": "right: no chessboard with 9x6 inner corners found"}]
    # The left view of that pair still served the left camera's calibration.
    assert "left02.png" in res.left.images_used and len(res.right.images_used) == N_PAIRS - 1


def test_pair_with_reversed_corner_order_is_rejected(right_detections):
    left, *_ = stereo_truth()
    dr = list(right_detections)
    d = dr[4]
    dr[4] = dataclasses.replace(d, corners_px=d.corners_px[::-1].copy())
    res = calibrate_stereo(left_detections(), dr, left.size, board=BOARD)
    assert len(res.pairs_rejected) == 1 and "opposite directions" in res.pairs_rejected[0].reason


def test_stereo_input_errors(right_detections):
    left, *_ = stereo_truth()
    with pytest.raises(InputError, match="10 left and 9 right images"):
        calibrate_stereo(left_detections(), right_detections[:9], left.size)
    with pytest.raises(InputError, match="10 left and 9 right images"):
        calibrate_stereo_images(["a.png"] * 10, ["b.png"] * 9, BOARD)
    with pytest.raises(InputError, match="ambiguous"):
        calibrate_stereo(left_detections(), right_detections, left.size, board=Chessboard(7, 7, 25.0))
    # Each camera has five views, but only two of them are pairs: not enough.
    left_cam, right_cam, *_ = stereo_truth()
    sl = [dataclasses.replace(e, image=f"l-only{k}") for k, e in enumerate(synthetic_detections(left_cam, 3, 0.05))]
    sr = [dataclasses.replace(e, image=f"r-only{k}")
          for k, e in enumerate(synthetic_detections(right_cam, 3, 0.05, seed=2))]
    dl = [*left_detections()[:2], *sl, None, None, None]
    dr = [*right_detections[:2], None, None, None, *sr]
    with pytest.raises(CalibrationError, match=r"only 2 usable stereo pair\(s\), at least 3 .* -- rejected: "
                                               r"l-only0 \| right2: right: no board"):
        calibrate_stereo(dl, dr, left.size)
    # Too few views for one camera: the message says which.
    with pytest.raises(CalibrationError, match=r"right camera: only 2 usable image"):
        calibrate_stereo(dl[:5], dr[:5], left.size)


def test_stereo_from_image_files(tmp_path):
    """The file path of the pipeline on three pairs (the full set is tested above)."""
    from laserkit.images import write_image

    lefts, rights = [], []
    for k in range(3):
        lefts.append(write_image(tmp_path / f"l{k}.png", rendered_pairs()[0][k]))
        rights.append(write_image(tmp_path / f"r{k}.png", rendered_pairs()[1][k]))
    seen = []
    res = calibrate_stereo_images(lefts, rights, BOARD, on_image=lambda d, t: seen.append((d, t)))
    assert res.pairs_used[0] == (str(lefts[0]), str(rights[0]))
    assert seen[-1] == (6, 6)
    assert res.baseline_mm == pytest.approx(np.linalg.norm(true_right_from_left().t_mm), rel=0.02)


def test_camera_to_dict_is_what_the_halves_hold():
    d = stereo_to_dict(simple_rig(), rectification=False)
    assert d["left"] == camera_to_dict(simple_rig().left)
