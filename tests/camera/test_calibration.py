"""Board detection and camera calibration: rendered boards with exact ground truth, synthetic
detections for the error paths, and the real data set against the Bouguet toolbox."""

from __future__ import annotations

import dataclasses
import subprocess
import sys
from functools import cache
from pathlib import Path

import numpy as np
import pytest
import yaml

from laserkit.camera import CameraModel, load_camera, webcam_camera
from laserkit.camera import boards as boards_mod
from laserkit.camera.boards import (
    BoardNotFoundError,
    CharucoBoard,
    Chessboard,
    Detection,
    Rejection,
    detect_board,
    detect_boards,
    parse_board_size,
    parse_square_size,
)
from laserkit.camera.calibration import (
    INTRINSIC_NAMES,
    calibrate_camera,
    calibrate_camera_images,
    plot_residuals,
    save_calibration,
)
from laserkit.errors import CalibrationError, InputError
from laserkit.geometry import Pose, matrix_from_euler, rot_y
from laserkit.sim import Lighting, PlanePatch, Scene, SceneCamera, Sensor, chessboard_surface, render
from laserkit.sim.textures import Texture
from laserkit.sim.truth import board_corners

BOARD = Chessboard(9, 6, 25.0)
N_PAIRS = 10


# ---------------------------------------------------------------------------------- synthetic sets
def stereo_truth() -> tuple[CameraModel, CameraModel, Pose, Pose]:
    """Two webcam-class cameras 90 mm apart, the right one toed in by 3 degrees and slightly
    different from the left (so that a mix-up of the two would show)."""
    left = webcam_camera("left")
    right = webcam_camera("right").with_(fx=590.0, fy=589.0, cx=322.0, cy=237.0,
                                         dist=np.array([0.06, -0.15, 0.001, -0.0005, 0.0]))
    world_from_left = Pose.identity("world", "left")
    world_from_right = Pose.from_rt(rot_y(np.radians(-3.0)), [90.0, 1.0, 2.0], "world", "right")
    return left, right, world_from_left, world_from_right


def true_right_from_left() -> Pose:
    _, _, wl, wr = stereo_truth()
    return (wr.inverse() @ wl).renamed(dst="right", src="left")


@cache
def stereo_scenes(n: int = N_PAIRS, seed: int = 7) -> tuple[Scene, ...]:
    """Board poses at 400-1500 mm, tilted up to +-34 degrees, with every corner at least 20 px
    inside both images."""
    rng = np.random.default_rng(seed)
    left, right, wl, wr = stereo_truth()
    centre = np.array([(BOARD.cols - 1) * BOARD.square_mm / 2, (BOARD.rows - 1) * BOARD.square_mm / 2, 0.0])
    out: list[Scene] = []
    while len(out) < n:
        z = rng.uniform(400, 1500)
        R = matrix_from_euler("xyz", rng.uniform(-0.6, 0.6, 3) * np.array([1.0, 1.0, 0.5]))
        c = np.array([45.0 + rng.uniform(-0.25, 0.25) * z, rng.uniform(-0.18, 0.18) * z, z])
        board = chessboard_surface(Pose.from_rt(R, c - R @ centre, "world", "board"), BOARD.pattern_size,
                                   BOARD.square_mm, name="board")
        sc = Scene((SceneCamera("left", left, wl), SceneCamera("right", right, wr)), (board,), (),
                   Lighting(0.012), Sensor(samples_per_pixel=1), seed=len(out))
        ok = True
        for cam in ("left", "right"):
            _, px, vis = board_corners(sc, "board", cam)
            ok &= bool(vis.all() and (px > 20).all() and (px[:, 0] < 620).all() and (px[:, 1] < 460).all())
        if ok:
            out.append(sc)
    return tuple(out)


@cache
def rendered_pairs() -> tuple[tuple[np.ndarray, ...], tuple[np.ndarray, ...]]:
    """The left and right renders of :func:`stereo_scenes` (cached for every test module)."""
    scenes = stereo_scenes()
    return tuple(render(s, "left").image for s in scenes), tuple(render(s, "right").image for s in scenes)


@cache
def left_detections() -> tuple[Detection, ...]:
    return tuple(detect_board(im, BOARD, label=f"left{k:02d}.png") for k, im in enumerate(rendered_pairs()[0]))


def synthetic_detections(camera: CameraModel, n: int, noise_px: float, seed: int = 0,
                         board: Chessboard = BOARD) -> list[Detection]:
    """Exact projections of a board at random poses plus Gaussian corner noise (no rendering)."""
    rng = np.random.default_rng(seed)
    obj = board.object_points()
    centre = obj.mean(axis=0)
    out = []
    while len(out) < n:
        R = matrix_from_euler("xyz", rng.uniform(-0.6, 0.6, 3))
        z = rng.uniform(400, 1000)
        c = np.array([rng.uniform(-0.2, 0.2) * z, rng.uniform(-0.15, 0.15) * z, z])
        pose = Pose.from_rt(R, c - R @ centre, "cam", "board")
        p = pose.apply(obj)
        if np.any(p[:, 2] <= 0):
            continue
        px = camera.project(p)
        if not camera.in_image(px, margin_px=5).all():
            continue
        px = px + rng.normal(0.0, noise_px, px.shape)
        out.append(Detection(f"view{len(out):02d}", camera.size, px, np.arange(len(obj)), obj, "synthetic"))
    return out


def one_board_scene(cam: CameraModel, board: Chessboard, z: float = 600.0, tilt: float = 0.25) -> Scene:
    R = matrix_from_euler("xyz", [tilt, -tilt, 0.1])
    centre = board.object_points().mean(axis=0)
    surf = chessboard_surface(Pose.from_rt(R, np.array([0.0, 0.0, z]) - R @ centre, "world", "board"),
                              board.pattern_size, board.square_mm, name="board")
    return Scene((SceneCamera("cam", cam, Pose.identity("world", "cam")),), (surf,), (), Lighting(0.012),
                 Sensor(samples_per_pixel=1), seed=3)


# ---------------------------------------------------------------------------------- boards
def test_board_geometry_and_parsing():
    b = Chessboard(11, 7, 21.167, 21.125)
    obj = b.object_points()
    assert obj.shape == (77, 3) and b.pattern_size == (11, 7)
    np.testing.assert_allclose(obj[1], [21.167, 0, 0])
    np.testing.assert_allclose(obj[11], [0, 21.125, 0])
    assert "21.167 x 21.125" in b.describe()
    assert parse_board_size("9x6") == (9, 6)
    assert parse_square_size("25") == (25.0, None)
    assert parse_square_size("21.167x21.125") == (21.167, 21.125)
    ch = CharucoBoard(7, 5, 30.0, 22.0)
    assert ch.object_points().shape == (24, 3) and ch.n_corners == 24


@pytest.mark.parametrize("make, match", [
    (lambda: parse_board_size("9-6"), "COLSxROWS"),
    (lambda: parse_board_size("1x6"), "at least 2"),
    (lambda: parse_square_size("abc"), "size in mm"),
    (lambda: parse_square_size("-3"), "positive"),
    (lambda: Chessboard(9, 6, 0.0), "square_mm"),
    (lambda: Chessboard(9, 1, 25.0), "rows"),
    (lambda: Chessboard(9.5, 6, 25.0), "cols"),
    (lambda: CharucoBoard(7, 5, 30.0, 31.0), "smaller than square_mm"),
    (lambda: CharucoBoard(7, 5, 30.0, 22.0, "DICT_NOPE"), "unknown ArUco dictionary"),
    (lambda: CharucoBoard(20, 20, 30.0, 22.0, "DICT_4X4_50"), "needs 200"),
])
def test_bad_board_parameters(make, match):
    with pytest.raises(InputError, match=match):
        make()


def test_chessboard_detected_where_truth_says():
    left, *_ = stereo_truth()
    sc = stereo_scenes()[0]
    det = left_detections()[0]
    _, px, _ = board_corners(sc, "board", "left")
    assert det.corners_px.shape == (54, 2) and det.ids.tolist() == list(range(54))
    assert det.image_size == (640, 480)
    # Canonical order: the same as the ground truth's (row by row from the board's origin).
    err = det.corners_px - px
    assert np.sqrt(np.mean(err**2)) < 0.05 and np.abs(err).max() < 0.15
    assert det.corners_px[0].sum() < det.corners_px[-1].sum()


def test_classic_fallback_when_sb_fails(monkeypatch):
    sc = stereo_scenes()[1]
    img = rendered_pairs()[0][1]
    monkeypatch.setattr(boards_mod, "_find_sb", lambda gray, size, exhaustive=False: None)
    det = detect_board(img, BOARD)
    assert det.method == "classic"
    _, px, _ = board_corners(sc, "board", "left")
    assert np.sqrt(np.mean((det.corners_px - px) ** 2)) < 0.05


def test_sb_corners_are_refined():
    """SB's own subpixel corners are 0.05-0.2 px off; after cornerSubPix they match the truth."""
    sc = stereo_scenes()[2]
    det = detect_board(rendered_pairs()[0][2], BOARD)
    assert det.method == "sb"
    _, px, _ = board_corners(sc, "board", "left")
    assert np.sqrt(np.mean((det.corners_px - px) ** 2)) < 0.05


def test_no_board_and_wrong_corner_count():
    blank = np.full((480, 640), 128, np.uint8)
    with pytest.raises(BoardNotFoundError, match="blank.png: no chessboard with 9x6 inner corners found"):
        detect_board(blank, BOARD, label="blank.png")
    img = rendered_pairs()[0][0]
    with pytest.raises(BoardNotFoundError, match="wrong corner count: found a chessboard of 9x6 inner corners, "
                                                 "expected 10x7"):
        detect_board(img, Chessboard(10, 7, 25.0))
    # Asking for fewer corners than the board has: a part of it may be found, but not accepted.
    with pytest.raises(BoardNotFoundError, match="wrong corner count"):
        detect_board(img, Chessboard(8, 6, 25.0))


def test_unreadable_and_missing_images(tmp_path):
    bad = tmp_path / "broken.png"
    bad.write_bytes(b"\x89PNG not really")
    with pytest.raises(InputError, match="broken.png: not a readable image"):
        detect_boards([bad], BOARD)
    with pytest.raises(InputError, match="missing.png: image file not found"):
        detect_boards([tmp_path / "missing.png"], BOARD)
    with pytest.raises(InputError, match="no images"):
        detect_boards([], BOARD)
    with pytest.raises(InputError, match="expected an 8- or 16-bit image"):
        detect_board(np.zeros((10, 10), np.float32), BOARD)


def test_mixed_image_sizes_name_the_file():
    imgs = [rendered_pairs()[0][0], np.zeros((240, 320), np.uint8)]
    with pytest.raises(InputError, match="small.png: image is 320x240 px, but a.png is 640x480"):
        detect_boards(imgs, BOARD, labels=["a.png", "small.png"])


def test_sixteen_bit_and_colour_images_are_accepted():
    img = rendered_pairs()[0][0]
    d8 = detect_board(img, BOARD)
    d16 = detect_board(img.astype(np.uint16) * 16, BOARD)   # 12-bit data in a 16-bit container
    np.testing.assert_allclose(d16.corners_px, d8.corners_px, atol=0.05)


# ---------------------------------------------------------------------------------- ChArUco
class _ImageTexture(Texture):
    """Albedo from a grey board image, averaged over each sample's footprint exactly with a
    summed-area table (the renderer's chessboard does the same analytically)."""

    sharp = True

    def __init__(self, img: np.ndarray, px_per_mm: float, origin_mm: tuple[float, float]):
        self.img = img.astype(np.float64) / 255.0 * 0.8 + 0.05
        self.s = px_per_mm
        self.origin = np.asarray(origin_mm, float)
        self.sat = np.zeros((img.shape[0] + 1, img.shape[1] + 1))
        self.sat[1:, 1:] = self.img.cumsum(0).cumsum(1)

    def _integral(self, x, y):
        H, W = self.img.shape
        x, y = np.clip(x, 0, W), np.clip(y, 0, H)
        xi, yi = np.minimum(np.floor(x).astype(int), W - 1), np.minimum(np.floor(y).astype(int), H - 1)
        fx, fy = x - xi, y - yi
        s = self.sat
        return (s[yi, xi] * (1 - fx) * (1 - fy) + s[yi, xi + 1] * fx * (1 - fy)
                + s[yi + 1, xi] * (1 - fx) * fy + s[yi + 1, xi + 1] * fx * fy)

    def albedo(self, ab_mm, footprint_mm=None):
        p = (ab_mm - self.origin) * self.s
        fp = np.full((len(p), 2), 1e-3) if footprint_mm is None else np.maximum(footprint_mm * self.s, 1e-3)
        w, h = fp[:, 0], fp[:, 1]
        x0, x1, y0, y1 = p[:, 0] - w / 2, p[:, 0] + w / 2, p[:, 1] - h / 2, p[:, 1] + h / 2
        inner = self._integral(x1, y1) - self._integral(x0, y1) - self._integral(x1, y0) + self._integral(x0, y0)
        H, W = self.img.shape
        frac_in = (np.clip(np.minimum(x1, W) - np.maximum(x0, 0), 0, None)
                   * np.clip(np.minimum(y1, H) - np.maximum(y0, 0), 0, None)) / (w * h)
        val = inner / (w * h) + (1 - frac_in) * 0.85
        return np.repeat(val[:, None], 3, axis=1).astype(np.float32)


def charuco_scene(board: CharucoBoard, cam_from_board: Pose, cam: CameraModel, *, printed_legacy: bool | None = None,
                  seed: int = 0) -> Scene:
    """A printed ChArUco board (8 px/mm) at ``cam_from_board`` in front of ``cam``."""
    ppm = 8.0
    printed = board if printed_legacy is None else dataclasses.replace(board, legacy=printed_legacy)
    w_mm, h_mm, s = board.squares_x * board.square_mm, board.squares_y * board.square_mm, board.square_mm
    img = printed.cv_board().generateImage((int(w_mm * ppm), int(h_mm * ppm)), marginSize=0, borderBits=1)
    centre = np.array([w_mm / 2 - s, h_mm / 2 - s, 0.0])  # the board frame's origin is corner id 0
    world_from_patch = cam_from_board.renamed(dst="world") @ Pose.from_rt(np.eye(3), centre, "board", "patch")
    patch = PlanePatch(world_from_patch, (w_mm + 40, h_mm + 40), _ImageTexture(img, ppm, (-s, -s)), "charuco",
                       texture_origin_mm=(float(centre[0]), float(centre[1])))
    return Scene((SceneCamera("cam", cam, Pose.identity("world", "cam")),), (patch,), (), Lighting(0.012),
                 Sensor(samples_per_pixel=1), seed=seed)


def charuco_pose(board: CharucoBoard, angles, z: float, offset=(0.0, 0.0)) -> Pose:
    R = matrix_from_euler("xyz", angles)
    centre = board.object_points().mean(axis=0)
    return Pose.from_rt(R, np.array([offset[0], offset[1], z]) - R @ centre, "cam", "board")


@pytest.fixture(scope="module")
def charuco_views():
    cam = webcam_camera()
    board = CharucoBoard(7, 5, 30.0, 22.0, "DICT_5X5_100")
    poses = [charuco_pose(board, a, z, o) for a, z, o in [
        ([0.35, -0.25, 0.1], 550, (0, 0)), ([-0.4, 0.3, -0.1], 600, (40, 20)), ([0.2, 0.45, 0.3], 650, (-40, -20)),
        ([-0.3, -0.4, 0.0], 500, (-20, 30)), ([0.5, 0.1, -0.2], 700, (30, -30)), ([0.0, -0.5, 0.2], 600, (0, 0))]]
    images = [render(charuco_scene(board, p, cam, seed=k)).image for k, p in enumerate(poses)]
    return cam, board, poses, images


def test_charuco_corners_and_calibration(charuco_views):
    cam, board, poses, images = charuco_views
    det = detect_board(images[0], board)
    assert det.method == "charuco" and det.n_corners == board.n_corners
    truth = cam.project(poses[0].apply(det.object_points_mm))
    assert np.sqrt(np.mean((det.corners_px - truth) ** 2)) < 0.06
    res = calibrate_camera_images(images, board)
    c = res.camera
    assert len(res.images_used) == 6 and res.rms_px < 0.1
    # Six views of 24 corners: a few tenths of a percent.
    for name in ("fx", "fy"):
        assert getattr(c, name) == pytest.approx(getattr(cam, name), rel=0.005)
    assert abs(c.cx - cam.cx) < 3 and abs(c.cy - cam.cy) < 3


def test_charuco_partial_view_and_legacy_hint():
    cam = webcam_camera()
    board = CharucoBoard(7, 6, 30.0, 22.0, "DICT_5X5_100")
    pose = charuco_pose(board, [0.2, -0.2, 0.0], 420, (200, 0))   # the right part is outside the image
    img = render(charuco_scene(board, pose, cam)).image
    det = detect_board(img, board)
    assert 6 <= det.n_corners < board.n_corners
    truth = cam.project(pose.apply(det.object_points_mm))
    assert np.abs(det.corners_px - truth).max() < 0.3
    # A board printed with the pre-4.6 pattern, detected as a current one: OpenCV finds the
    # markers but silently no corners; the reason says what to try. (In a partial view OpenCV
    # may instead return the corners shifted by one square: a consistent grid, see the docs.)
    full = charuco_pose(board, [0.2, -0.2, 0.0], 520)
    img_legacy = render(charuco_scene(board, full, cam, printed_legacy=True)).image
    with pytest.raises(BoardNotFoundError, match=r"only 0 ChArUco corners.*legacy"):
        detect_board(img_legacy, board)
    with pytest.raises(BoardNotFoundError, match="no ArUco markers"):
        detect_board(np.full((480, 640), 200, np.uint8), board)


# ---------------------------------------------------------------------------------- calibration
def test_calibrate_rendered_views_recovers_intrinsics_and_poses():
    """Ten rendered views, corner noise about 0.03 px: the reported standard deviations are
    about 0.5 px for f and c; we allow 4 of them (and 0.5 % absolute) for the biased,
    correlated corner errors of a real detector."""
    left, *_ = stereo_truth()
    res = calibrate_camera(left_detections(), board=BOARD, camera_name="left")
    c = res.camera
    assert res.images_rejected == () and len(res.images_used) == N_PAIRS
    assert res.rms_px < 0.08 and len(res.per_image_rms_px) == N_PAIRS
    assert set(res.std) == set(INTRINSIC_NAMES) and res.std["k3"] == 0.0 and c.dist[4] == 0.0
    for name in ("fx", "fy", "cx", "cy"):
        err = getattr(c, name) - getattr(left, name)
        assert abs(err) < max(4 * res.std[f"{name}_px"], 0.3), (name, err, res.std)
        assert abs(err) < 0.005 * left.fx
    assert abs(c.dist[0] - left.dist[0]) < 4 * res.std["k1"] + 0.005
    assert abs(c.dist[1] - left.dist[1]) < 4 * res.std["k2"] + 0.02
    # Board poses: frames and values against the scene's truth (the patch is centred on the corners).
    centre = BOARD.object_points()[[0, -1]].mean(axis=0)
    for sc, pose in zip(stereo_scenes(), res.cam_from_board, strict=True):
        assert (pose.dst, pose.src) == ("cam", "board")
        patch = sc.surfaces[0].world_from_local
        world_from_board = patch @ Pose.from_rt(np.eye(3), -centre, patch.src, "board")
        truth = (sc.camera("left").cam_from_world @ world_from_board).renamed(dst="cam")
        dt, dr = pose.distance_to(truth)
        assert dt < 0.004 * truth.t_mm[2] and dr < 0.004, (dt, dr)
    # Residuals agree with OpenCV's own projection.
    import cv2

    d, p = res.detections[0], res.cam_from_board[0]
    proj, _ = cv2.projectPoints(d.object_points_mm, p.rotvec, p.t_mm, c.K, c.dist)
    np.testing.assert_allclose(proj.reshape(-1, 2) - d.corners_px, res.residuals_px[0], atol=1e-6)


def test_k3_estimated_when_asked():
    cam = webcam_camera().with_(dist=np.array([-0.25, 0.09, 0.0, 0.0, -0.01]))
    dets = synthetic_detections(cam, 15, 0.02, seed=4)
    res = calibrate_camera(dets, fix_k3=False)
    assert res.std["k3"] > 0 and not res.fix_k3
    # k3 trades off against k2 where the board does not reach the image corners: the
    # coefficients are uncertain (large std), the distortion over the covered region is not.
    assert abs(res.camera.dist[4] - cam.dist[4]) < 4 * res.std["k3"]
    assert abs(res.camera.dist[1] - cam.dist[1]) < 4 * res.std["k2"]
    assert res.rms_px == pytest.approx(0.02 * np.sqrt(2), rel=0.15)


def test_outlier_view_is_rejected_with_reason():
    cam = webcam_camera()
    dets = synthetic_detections(cam, 8, 0.05, seed=1)
    bad = dets[3]
    rng = np.random.default_rng(0)
    dets[3] = dataclasses.replace(bad, corners_px=bad.corners_px + rng.normal(0, 1.5, bad.corners_px.shape))
    res = calibrate_camera(dets)
    assert [r.image for r in res.images_rejected] == ["view03"]
    assert "outlier: reprojection error" in res.images_rejected[0].reason
    assert "times the median" in res.images_rejected[0].reason
    assert "view03" not in res.images_used and len(res.images_used) == 7
    assert res.rms_px < 0.1
    assert res.camera.fx == pytest.approx(cam.fx, rel=0.003)


def test_no_rejection_of_a_uniformly_good_set():
    cam = webcam_camera()
    res = calibrate_camera(synthetic_detections(cam, 8, 0.05, seed=2))
    assert res.images_rejected == ()
    assert res.rms_px == pytest.approx(0.05 * np.sqrt(2), rel=0.15)


def test_fewer_than_three_usable_images():
    cam = webcam_camera()
    dets = synthetic_detections(cam, 2, 0.05)
    rejected = [Rejection("c.png", "no chessboard with 9x6 inner corners found")]
    with pytest.raises(CalibrationError, match=r"only 2 usable image\(s\), at least 3 .*c.png: no chessboard"):
        calibrate_camera(dets, rejected=rejected)
    imgs = [rendered_pairs()[0][0], np.full((480, 640), 90, np.uint8), np.full((480, 640), 160, np.uint8)]
    with pytest.raises(CalibrationError, match=r"only 1 usable image.*blank1: no chessboard"):
        calibrate_camera_images(imgs, BOARD, labels=["good", "blank1", "blank2"])


def test_degenerate_views_fail_loudly():
    """Views of a board that is parallel in all of them (here fronto-parallel) cannot fix the
    focal length; OpenCV returns fx = 333 instead of 587 with a small std, we refuse."""
    cam = webcam_camera()
    obj = BOARD.object_points()
    rng = np.random.default_rng(0)
    dets = []
    for k, (x, y, z) in enumerate([(0, 0, 500), (50, 20, 600), (-40, -30, 700), (10, -20, 800)]):
        pose = Pose.from_rt(np.eye(3), [x - 100, y - 60, z], "cam", "board")
        px = cam.project(pose.apply(obj)) + rng.normal(0, 0.05, (len(obj), 2))
        dets.append(Detection(f"flat{k}", cam.size, px, np.arange(len(obj)), obj, "synthetic"))
    with pytest.raises(CalibrationError, match=r"parallel in all 4 views .* tilt the board"):
        calibrate_camera(dets)
    same = [dataclasses.replace(dets[0], image=f"same{k}") for k in range(3)]
    with pytest.raises(CalibrationError, match="parallel"):
        calibrate_camera(same)


def test_bad_calibration_parameters():
    dets = synthetic_detections(webcam_camera(), 3, 0.05)
    with pytest.raises(InputError, match="min_images"):
        calibrate_camera(dets, min_images=2)
    with pytest.raises(InputError, match="outlier_factor"):
        calibrate_camera(dets, outlier_factor=0.5)
    other = dataclasses.replace(dets[0], image="big.png", image_size=(1280, 960))
    with pytest.raises(InputError, match="big.png: image is 1280x960"):
        calibrate_camera([*dets, other])


def test_writer_roundtrip_statistics_and_atomicity(tmp_path, monkeypatch):
    res = calibrate_camera(synthetic_detections(webcam_camera(), 6, 0.05, seed=3), board=BOARD, camera_name="left")
    p = save_calibration(res, tmp_path / "cam.yaml")
    assert load_camera(p) == res.camera
    data = yaml.safe_load(p.read_text())
    stats = data["calibration"]
    assert stats["rms_px"] == pytest.approx(res.rms_px)
    assert stats["images_used"] == 6 and stats["points_used"] == 6 * 54
    assert set(stats["std"]) == set(INTRINSIC_NAMES)
    assert stats["board"] == {"type": "chessboard", "inner_corners": [9, 6], "square_x_mm": 25.0,
                              "square_y_mm": 25.0}
    assert list(stats["per_image_rms_px"]) == list(res.images_used)
    # A failure while writing leaves the previous file as it was, and no temporary file.
    import laserkit._fileio as fio

    p.write_text("previous calibration\n")

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(fio.os, "replace", boom)
    with pytest.raises(OSError, match="disk full"):
        save_calibration(res, p)
    assert p.read_text() == "previous calibration\n"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["cam.yaml"]


def test_residual_figure(tmp_path):
    res = calibrate_camera(left_detections()[:5], board=BOARD)
    p = plot_residuals(res, tmp_path / "fig" / "residuals.png")
    data = p.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 10_000
    assert sorted(x.name for x in p.parent.iterdir()) == ["residuals.png"]


def test_import_loads_neither_cv2_nor_matplotlib():
    code = ("import sys, laserkit.camera.calibration, laserkit.camera.stereo, laserkit.camera.boards; "
            "print('cv2' in sys.modules, 'matplotlib' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.split() == ["False", "False"]


def test_result_summary_is_json_ready():
    import json

    res = calibrate_camera(synthetic_detections(webcam_camera(), 4, 0.05, seed=5))
    d = json.loads(json.dumps(res.to_dict()))
    assert d["images_used"] == 4 and len(d["per_image"]) == 4 and d["images_rejected"] == []
    assert d["rms_xy_px"][0] == pytest.approx(res.rms_xy_px[0])


# ---------------------------------------------------------------------------------- real data
# Bouguet toolbox (Calib_Results.m, the README's reference): fc, cc in px (0-based pixel
# centres like OpenCV: the toolbox's clicks in calib_data.mat coincide with OpenCV's corners).
REF_M = {"fx": 819.407, "fy": 819.949, "cx": 590.565, "cy": 353.699}
REF_PIXEL_ERROR = (0.13598, 0.13654)  # err_std of Calib_Results.mat
# The same toolbox run with the README's 21.167 x 21.125 mm squares (Calib_Results.mat, KK):
# Calib_Results.m was written by a run on calib_data.mat's square 20 mm grid.
REF_MAT = {"fx": 819.5804, "fy": 820.8719, "cx": 589.7291, "cy": 355.7849}
# 3-sigma uncertainties printed by the toolbox (fc_error, cc_error in Calib_Results.m).
REF_3SIGMA = {"fx_px": 0.9656, "fy_px": 0.7238, "cx_px": 1.1772, "cy_px": 1.3036}


def _find_real_calib() -> Path | None:
    from tests.conftest import SHARED_DATA

    for base in [SHARED_DATA, *(p / "shared" / "data" for p in Path(__file__).resolve().parents)]:
        if (base / "laser-plane-real" / "calib").is_dir():
            return base / "laser-plane-real" / "calib"
    return None


@pytest.fixture(scope="module")
def real_detections():
    calib = _find_real_calib()
    if calib is None:
        pytest.skip("real data shared/data/laser-plane-real/calib is absent (see tests/conftest.py SHARED_DATA)")
    files = sorted(calib.glob("image*.png"))
    dets, rejected, size = detect_boards(files, Chessboard(11, 7, 21.167, 21.125))
    return files, dets, rejected, size


@pytest.mark.realdata
def test_real_data_against_bouguet(real_detections):
    files, dets, rejected, size = real_detections
    assert len(files) == 14 and size == (1152, 768)
    assert rejected == [] and all(d is not None for d in dets)
    methods = [d.method for d in dets]
    assert "classic" in methods  # SB fails on some of them; the classic detector takes over
    board = Chessboard(11, 7, 21.167, 21.125)
    res = calibrate_camera(dets, size, board=board)
    c = res.camera
    assert res.images_rejected == () and len(res.images_used) == 14
    # Reprojection error per coordinate at or below the toolbox's pixel error.
    assert res.rms_xy_px[0] <= REF_PIXEL_ERROR[0] and res.rms_xy_px[1] <= REF_PIXEL_ERROR[1]
    assert res.rms_px <= float(np.hypot(*REF_PIXEL_ERROR))
    # Against the README's reference: fx, fy, cx within 0.5 %; cy is 0.53 % off, because the
    # reference was computed with square squares (see the next test and docs/calibration.md).
    for k in ("fx", "fy", "cx"):
        assert abs(getattr(c, k) - REF_M[k]) / REF_M[k] < 0.005, (k, getattr(c, k))
    assert abs(c.cy - REF_M["cy"]) / REF_M["cy"] < 0.006
    # Against the toolbox run with the same board geometry: within 0.1 % (cy differs by 0.2 px,
    # half a standard deviation: our cornerSubPix window is wider than the toolbox's 13 px).
    for k in ("fx", "fy", "cx", "cy"):
        assert abs(getattr(c, k) - REF_MAT[k]) / REF_MAT[k] < 0.001, (k, getattr(c, k))
    dist_err = np.abs(c.dist[:4] - [0.09848, -0.18313, -0.00784, 0.00020])
    assert np.all(dist_err < [0.003, 0.006, 3e-4, 3e-4]), dist_err
    # OpenCV's standard deviations agree with the toolbox's (which prints three of them).
    for k, v in REF_3SIGMA.items():
        assert res.std[k] == pytest.approx(v / 3, rel=0.25), k


@pytest.mark.realdata
def test_real_data_with_square_squares_reproduces_reference(real_detections):
    """Calib_Results.m's values are those of a square grid: with square squares (any size)
    OpenCV lands within 0.01 % of them."""
    files, dets, rejected, size = real_detections
    square = Chessboard(11, 7, 21.167)
    dets = [dataclasses.replace(d, object_points_mm=square.object_points()) for d in dets]
    c = calibrate_camera(dets, size).camera
    for k in ("fx", "fy", "cx", "cy"):
        assert abs(getattr(c, k) - REF_M[k]) / REF_M[k] < 0.0002, (k, getattr(c, k))
