"""The renderer against exact ground truth."""

import cv2
import numpy as np
import pytest

from laserkit.camera import CameraModel, inspect_camera, mono_camera, webcam_camera
from laserkit.geometry import Pose
from laserkit.sim import (
    Beam,
    Box,
    Constant,
    HeightField,
    Lighting,
    Noise,
    PlanePatch,
    Scene,
    SceneCamera,
    Sensor,
    Sheet,
    chessboard_surface,
    look_at,
    render,
)
from laserkit.sim.spectrum import rgb_response
from laserkit.sim.truth import beam_hits, board_corners, sheet_profile

FACING = np.diag([1.0, -1.0, -1.0])  # a plane whose normal points back at a camera on the z axis


def wall(distance_mm, texture=None):
    return PlanePatch(Pose.from_rt(FACING, [0, 0, distance_mm], "world", "wall"), None,
                      texture or Constant(np.full(3, 0.6)), "wall")


def one_camera(model, pose=None):
    return (SceneCamera("cam", model, pose or Pose.identity("world", "cam")),)


def centroid(img, uv, half=7, thresh=0.0):
    u0, v0 = int(round(uv[0])), int(round(uv[1]))
    win = img[v0 - half: v0 + half + 1, u0 - half: u0 + half + 1].astype(float)
    ring = np.concatenate([win[0], win[-1], win[:, 0], win[:, -1]])
    w = win - np.median(ring)
    w[w < thresh] = 0
    yy, xx = np.mgrid[v0 - half: v0 + half + 1, u0 - half: u0 + half + 1]
    return np.array([(w * xx).sum() / w.sum(), (w * yy).sum() / w.sum()])


def bright_beam(cam, x, y, dist, peak=0.7, **kw):
    """A red beam whose blurred spot peaks at ``peak`` of full scale on an albedo-0.6 wall."""
    b = Beam([x, y, 0], [0, 0, 1], "red", 1.0, 0.8, 0.3)
    w = b.radius_at(dist)
    pix = dist / cam.fx
    weff2 = w**2 + 4 * (0.49 + 1 / 12) * pix**2
    power = peak * 0.02 / 0.6 / rgb_response(650)[0] * np.pi * weff2 / 2
    return Beam([x, y, 0], [0, 0, 1], "red", power, 0.8, 0.3, **kw)


@pytest.mark.parametrize("model, dist", [
    (inspect_camera().with_(dist=np.zeros(5)), 1500.0),
    (inspect_camera(), 4000.0),
    (webcam_camera(), 1000.0),      # spot well under a pixel: pre-filtering must not alias
])
def test_spot_centroid_matches_projected_beam_point(model, dist, rng):
    errs_signal, errs_image = [], []
    for k in range(6):
        x, y = rng.uniform(-150, 150, 2)
        sc = Scene(one_camera(model), (wall(dist),), (bright_beam(model, x, y, dist),), Lighting(0.002),
                   Sensor(saturation_mw_mm2=0.02), seed=k)
        r = render(sc)
        hit = beam_hits(sc)[0]
        assert hit.visible
        np.testing.assert_allclose(hit.pixel, model.project([[x, y, dist]])[0], atol=1e-9)
        errs_signal.append(centroid(r.laser_signal[:, :, 0], hit.pixel) - hit.pixel)
        red = r.image[:, :, 0].astype(float) - r.image[:, :, 1]
        errs_image.append(centroid(red, hit.pixel, thresh=8.0) - hit.pixel)
    assert np.abs(errs_signal).max() < 2e-3
    assert np.sqrt(np.mean(np.square(errs_image))) < 0.05


def test_sheet_columns_match_analytic_line():
    cam = mono_camera()
    world_from_cam = look_at([0, -150, 400], [0, 0, 0], up=[0, 1, 0], src="cam")
    belt = PlanePatch(Pose.identity("world", "belt"), None, Constant(np.full(3, 0.5)), "belt")
    sheet = Sheet([0, 0, 450], [0, 0, -1], [1, 0, 0], 70, "red", 60.0, 0.3, 0.5, 450)
    sc = Scene(one_camera(cam, world_from_cam), (belt,), (sheet,), Lighting(0.002),
               Sensor(mono=True, saturation_mw_mm2=0.06), seed=3)
    r = render(sc)
    u, v, P = sheet_profile(sc)
    assert len(u) == cam.width
    np.testing.assert_allclose(P[:, 1], 0.0, atol=1e-6)   # on the sheet plane y = 0
    np.testing.assert_allclose(P[:, 2], 0.0, atol=1e-6)   # on the belt
    sig, img = r.laser_signal[:, :, 0], r.image.astype(float)
    e_sig, e_img = [], []
    for ui, vi in zip(u.astype(int), v, strict=True):
        v0 = int(round(vi))
        rows = np.arange(v0 - 6, v0 + 7)
        w = sig[rows, ui]
        e_sig.append((w * rows).sum() / w.sum() - vi)
        col = img[rows, ui] - np.median(img[v0 - 30: v0 - 15, ui])
        col[col < 6] = 0
        e_img.append((col * rows).sum() / col.sum() - vi)
    assert np.sqrt(np.mean(np.square(e_sig))) < 2e-3
    assert img.max() < 255  # not saturated: the test measures centring, not clipping
    assert np.sqrt(np.mean(np.square(e_img))) < 0.05


def test_deterministic_under_seed():
    model = webcam_camera()
    sc = Scene(one_camera(model), (wall(800, Noise(seed=4)),), (bright_beam(model, 0, 0, 800),), seed=7)
    a, b = render(sc).image, render(sc).image
    np.testing.assert_array_equal(a, b)
    c = render(sc, seed=8).image
    assert np.any(a != c)


def test_shadow_from_emitter_and_box_depth():
    model = webcam_camera().with_(dist=np.zeros(5))
    box = Box(Pose.from_rt(np.eye(3), [0, 0, 500], "world", "box"), (60, 60, 40), Constant(np.full(3, 0.5)), "box")
    beam = Beam([0, 0, 0], [0, 0, 1], "red", 0.05, 0.8, 0.3, name="b")
    sc = Scene(one_camera(model), (wall(1000), box), (beam,), Lighting(0.002), seed=0)
    hit = beam_hits(sc)[0]
    assert hit.surface == "box"
    np.testing.assert_allclose(hit.point_world_mm, [0, 0, 480], atol=1e-9)
    r = render(sc)
    # The depth map sees the box's front face at z = 480 and the wall beside it.
    assert r.depth_mm[240, 320] == pytest.approx(480, abs=1e-3)
    assert r.depth_mm[10, 10] == pytest.approx(1000, abs=1e-2)
    assert r.surface_index[240, 320] == 1 and r.surface_index[10, 10] == 0
    # No laser light reaches the wall behind the box (shadow), only the box face.
    lit = r.laser_signal[:, :, 0] > 1e-3
    assert lit.any()
    assert np.all(r.surface_index[lit] == 1)


def test_heightfield_depth_matches_analytic_surface():
    model = mono_camera().with_(dist=np.zeros(5))
    xs = np.linspace(-100, 100, 81)
    X, Y = np.meshgrid(xs, xs)
    Z = 10 * np.exp(-(X**2 + Y**2) / (2 * 30.0**2))  # a 10 mm bump
    hf = HeightField(Pose.identity("world", "hf"), (-100, 100), (-100, 100), Z, Constant(np.full(3, 0.5)))
    world_from_cam = look_at([0, 0, 300], [0, 0, 0], up=[0, 1, 0], src="cam")
    sc = Scene(one_camera(model, world_from_cam), (hf,), (), Lighting(0.01))
    r = render(sc)
    rays = model.ray_map()[::40, ::40].reshape(-1, 3)
    t = r.depth_mm[::40, ::40].ravel() / rays[:, 2]
    seen = np.isfinite(t)
    P = world_from_cam.apply(rays[seen] * t[seen, None])
    ok = (np.abs(P[:, 0]) < 95) & (np.abs(P[:, 1]) < 95)
    z_true = hf.height_at(P[ok, :2])[0]
    np.testing.assert_allclose(P[ok, 2], z_true, atol=0.01)
    assert P[ok, 2].max() > 9.0


def test_chessboard_corners_found_where_truth_says():
    model = webcam_camera()
    world_from_board = Pose.from_rt(np.eye(3), [-100, -60, 700], "world", "board")
    board = chessboard_surface(world_from_board, (9, 6), 25.0, name="board")
    sc = Scene(one_camera(model), (wall(900), board), (), Lighting(0.012), Sensor(samples_per_pixel=4), seed=1)
    r = render(sc)
    gray = cv2.cvtColor(r.image, cv2.COLOR_RGB2GRAY)
    found, corners = cv2.findChessboardCorners(gray, (9, 6))
    assert found
    corners = cv2.cornerSubPix(gray, corners, (5, 5), (-1, -1),
                               (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 50, 1e-4)).reshape(-1, 2)
    obj, px, vis = board_corners(sc, "board")
    assert vis.all() and obj.shape == (54, 3)
    # OpenCV may order the corners from either end.
    d = min((corners - px, corners[::-1] - px), key=lambda e: np.abs(e).max())
    # cornerSubPix itself has a phase-dependent bias of a few hundredths of a pixel.
    assert np.abs(d).max() < 0.08
    assert np.sqrt(np.mean(d**2)) < 0.05


def test_chessboard_edges_are_area_sampled():
    """Without blur, a pixel straddling a square's edge holds exactly its area fraction."""
    model = webcam_camera().with_(dist=np.zeros(5))
    board = chessboard_surface(Pose.from_rt(np.eye(3), [-100, -60, 700], "world", "board"), (9, 6), 25.0)
    sc = Scene(one_camera(model), (board,), (), Lighting(0.012), Sensor(blur_sigma_px=0, read_noise_e=0))
    sig = render(sc).signal[:, :, 0]
    for xb in (0.0, 25.0, 50.0):
        u_edge = model.fx * (-100 + xb) / 700 + model.cx
        v_row = int(model.fy * (-60 + 12.5) / 700 + model.cy)
        k = int(round(u_edge))
        lo, hi = sig[v_row, k - 5], sig[v_row, k + 5]
        frac = (sig[v_row, k - 2: k + 3] - lo) / (hi - lo)
        expected = np.clip(np.arange(k - 2, k + 3) + 0.5 - u_edge, 0, 1)
        np.testing.assert_allclose(frac, expected, atol=1e-4)


def test_colours_and_mono():
    model = CameraModel(160, 120, 200.0, 200.0, 79.5, 59.5)
    red = Beam([0, 0, 0], [0, 0, 1], "red", 0.01, 2.0, 0.0)
    green = Beam([0, 0, 0], [0, 0, 1], "green", 0.01, 2.0, 0.0)
    for beam, ch in ((red, 0), (green, 1)):
        sc = Scene(one_camera(model), (wall(500),), (beam,), Lighting(0.0), Sensor(read_noise_e=0))
        sig = render(sc).laser_signal[60, 80]
        assert np.argmax(sig) == ch
    sc = Scene(one_camera(model), (wall(500),), (red,), Lighting(0.001), Sensor(mono=True))
    img = render(sc).image
    assert img.ndim == 2 and img.dtype == np.uint8


def test_saturation_and_bayer():
    model = CameraModel(160, 120, 200.0, 200.0, 79.5, 59.5)
    sc = Scene(one_camera(model), (wall(500),), (Beam([0, 0, 0], [0, 0, 1], "red", 10.0, 2.0, 0.0),),
               Lighting(0.005), Sensor(bayer=True))
    img = render(sc).image
    assert img[60, 80, 0] == 255  # clipped
    assert img[60, 80, 0] > img[60, 80, 1]  # still red after demosaicing
    assert abs(int(img[5, 5, 0]) - int(img[5, 5, 2])) < 12  # grey wall stays grey


def test_skipping_blocks_a_beam_cannot_reach_changes_nothing(monkeypatch):
    # Beams in many directions, one grazing a floor on its way to the wall, one hitting a box
    # edge, one missing everything: the block pre-test must be conservative.
    cam = webcam_camera()
    floor = PlanePatch(Pose.from_rt(np.array([[1.0, 0, 0], [0, 0, 1.0], [0, -1.0, 0]]), [0, 120.0, 0], "world",
                                    "floor"), None, Constant(np.full(3, 0.5)), "floor")
    box = Box(Pose.from_rt(np.eye(3), [150.0, 40.0, 900.0], "world", "box"), [120.0, 80.0, 60.0],
              Constant(np.full(3, 0.7)), "box")
    beams = (Beam([0, 0, 0], [0.05, 0.02, 1], "red", 2.0, 0.8, 0.5, name="a"),
             Beam([-50, 118.5, 0], [0, 0, 1], "green", 2.0, 0.8, 0.5, name="grazing"),
             Beam([90, 0, 0], [0.06, 0.04, 1], "red", 2.0, 0.8, 0.5, name="box"),
             Beam([0, 0, 0], [0, 0, -1], "red", 2.0, 0.8, 0.5, name="backwards"),
             Beam([-300, -200, 0], [0.1, 0.15, 1], "green", 2.0, 0.8, 0.5, name="edge"))
    sc = Scene(one_camera(cam), (wall(1500.0), floor, box), beams, Lighting(ambient_mw_mm2=0.004), Sensor(), seed=3)
    fast = render(sc).signal
    monkeypatch.setattr(Beam, "may_reach_box", lambda self, lo, hi, reach_mm: True)
    full = render(sc).signal
    assert fast.max() > 0
    np.testing.assert_array_equal(fast, full)
