"""The track system end to end in simulation: rendered stereo pairs, the real DynamixelBus on an
emulated MX-64 bus (pty), ground-truth hit errors; detection failures and unreachable targets;
locate_dot, the hand-eye file and video capture."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from laserkit.apps.track import (
    DetectOptions,
    StereoCapture,
    Tracker,
    TrackOptions,
    epipolar_band,
    load_hand_eye,
    locate_dot,
    open_source,
    save_hand_eye,
)
from laserkit.apps.track_sim import (
    NOMINAL_TOOL_FROM_CAM,
    TRUE_TOOL_FROM_CAM,
    SimConfig,
    TrackWorld,
    error_stats,
    hand_eye_for,
    run_sim,
    simulate_hand_eye,
)
from laserkit.devices.dynamixel import DynamixelBus
from laserkit.errors import DeviceError, EstimationError, InputError
from laserkit.geometry import Pose
from laserkit.robot.arm import published_arm
from laserkit.sim.dynamixel_bus import EmulatedDynamixelBus, ManualClock
from laserkit.sim.lasers import Beam
from laserkit.sim.renderer import render


@pytest.fixture(scope="module")
def calibrated_run():
    # 4 steps at 1 m, calibrated hand-eye; the green laser is off at step 2.
    return run_sim(SimConfig(steps=4, seed=1, distance_mm=1000.0, hand_eye="calibrated", dropouts=(2,)))


def test_sim_hits_the_dot_with_a_calibrated_hand_eye(calibrated_run):
    s = calibrated_run.summary
    assert s["steps"] == 4 and len(s["records"]) == 4
    assert s["aimed"] == 3 and s["detection_failures"] == 1 and s["unreachable"] == 0
    h = s["hit_error_mm"]
    assert h["n"] == 3 and h["median"] < 3.0 and h["max"] < 5.0
    he = s["hand_eye"]
    assert he["mode"] == "calibrated" and he["rotation_error_deg"] < 0.3 and he["translation_error_mm"] < 5.0
    for r in s["records"]:
        if r["status"] == "ok":
            # The arm moved, the 3D point is close to the truth and within a few predicted sigmas.
            assert r["joints_after_deg"] is not None and r["hit_error_mm"] == pytest.approx(r["hit_error_mm"])
            assert r["dot_error_mm"] < 5 * r["dot_predicted_std_mm"] + 0.1
            assert np.allclose(r["joints_after_deg"], r["joints_goal_deg"], atol=0.1)


def test_detection_failure_is_counted_and_the_arm_stays(calibrated_run):
    recs = calibrated_run.summary["records"]
    r2 = recs[2]
    assert r2["status"] == "no_dot" and "no green dot in either image" in r2["reason"]
    assert r2["green_laser"] is False and r2["joints_goal_deg"] is None and "hit_error_mm" not in r2
    assert calibrated_run.summary["failures"] == [{"step": 2, "status": "no_dot", "reason": r2["reason"]}]
    # The next step starts from where step 1 left the arm.
    np.testing.assert_allclose(recs[3]["joints_image_deg"], recs[1]["joints_after_deg"], atol=1e-9)


def test_unreachable_targets_are_reported_and_the_loop_goes_on():
    # Yaw limited to +-2 deg: the dot moves sideways beyond what the arm can follow.
    arm = published_arm(limits_deg=[(-2.0, 2.0), (-90.0, 90.0), (-150.0, 60.0)])
    res = run_sim(SimConfig(steps=3, seed=2, distance_mm=800.0, hand_eye="true", arm=arm, amplitude_mm=150.0))
    s = res.summary
    assert s["unreachable"] >= 1 and s["aimed"] + s["unreachable"] + s["detection_failures"] == 3
    bad = [r for r in s["records"] if r["status"] == "unreachable"]
    assert all("[joint_limits]" in r["reason"] and r["joints_goal_deg"] is None for r in bad)
    assert all(r["point_base_mm"] is not None for r in bad)  # the dot was located


def test_hand_eye_modes():
    w = TrackWorld()
    true, info = hand_eye_for(w, "true")
    assert true is TRUE_TOOL_FROM_CAM and info["translation_error_mm"] == 0.0
    meas, info = hand_eye_for(w, "measured")
    # The published simplification inherits the mounting error (about 1.5 deg).
    assert 1.0 < info["rotation_error_deg"] < 2.0
    np.testing.assert_allclose(meas.R, NOMINAL_TOOL_FROM_CAM.R)
    pert, info = hand_eye_for(w, "perturbed", error_deg=0.5, error_mm=2.0)
    assert info["rotation_error_deg"] == pytest.approx(0.5, abs=1e-6)
    assert info["translation_error_mm"] == pytest.approx(2.0, abs=1e-6)
    with pytest.raises(InputError, match="hand-eye mode"):
        hand_eye_for(w, "guess")
    res = simulate_hand_eye(w, views=15, corner_noise_px=0.0)
    dt, dr = res.tool_from_cam.distance_to(TRUE_TOOL_FROM_CAM)
    assert dt < 1e-3 and dr < 1e-6  # exact without noise: the frames are right


def test_tick_aware_aim_points_better_after_rounding():
    w = TrackWorld(distance_mm=1000.0)
    clock = ManualClock()
    with EmulatedDynamixelBus({1: "MX-64", 2: "MX-64", 3: "MX-64"}, clock=clock) as emu, \
            DynamixelBus(emu.port, answer_timeout_s=0.5) as bus:
        plain = Tracker(w.arm, w.rig, TRUE_TOOL_FROM_CAM, bus, TrackOptions(tick_aware=False))
        aware = Tracker(w.arm, w.rig, TRUE_TOOL_FROM_CAM, bus, TrackOptions(tick_aware=True))
        q0 = plain.start()
        tick = bus.servo(1).table.rad_per_tick
        rng = np.random.default_rng(0)

        def elevation_miss(q, p):
            # The miss in the arm's vertical plane: the free joint can absorb it; the azimuth miss
            # is the yaw servo's own rounding, which no choice of the free joint changes.
            o, d = w.arm.beam_in_base(q)
            m = (p - o) - ((p - o) @ d) * d
            side = np.cross([0.0, 0.0, 1.0], d)
            return abs(m @ np.cross(d, side / np.linalg.norm(side)))

        plain_e, aware_e, plain_r, aware_r = [], [], [], []
        for _ in range(12):
            p = w.on_board(rng.uniform(-200, 200, 2))
            q_plain = np.rint(plain.aim(p, q0) / tick) * tick  # what the servo would do
            q_aware = aware.aim(p, q0)
            np.testing.assert_allclose(q_aware / tick, np.rint(q_aware / tick), atol=1e-9)  # on ticks already
            plain_e.append(elevation_miss(q_plain, p))
            aware_e.append(elevation_miss(q_aware, p))
            plain_r.append(w.arm.residual_mm(q_plain, p))
            aware_r.append(w.arm.residual_mm(q_aware, p))
        # Never worse; better on average (near the home posture the free joint moves the elbow along
        # the beam, so its ticks sweep the other joints' rounding only slowly).
        assert np.all(np.array(aware_r) <= np.array(plain_r) + 1e-9)
        assert np.mean(aware_e) < 0.85 * np.mean(plain_e)
        assert emu.error is None


# ---------------------------------------------------------------------------------- locate_dot
@pytest.fixture(scope="module")
def pair():
    w = TrackWorld(distance_mm=900.0, lighting="office")
    left, right, sc = w.render_pair(np.zeros(3), w.on_board([50.0, 20.0]), seed=3)
    from laserkit.sim.truth import beam_hits

    truth = next(h for h in beam_hits(sc, "left") if h.beam == "green").point_cam_mm
    return w, left, right, sc, truth


def test_locate_dot(pair):
    w, left, right, _, truth = pair
    loc = locate_dot(w.rig, left, right, DetectOptions(electrons_per_dn="auto"))
    assert np.linalg.norm(loc.point_mm - truth) < 5 * loc.triangulation.position_std_mm[0] + 0.05
    d = loc.to_dict()
    assert {"point_mm", "left_px", "right_px", "reprojection_error_px", "std_mm", "candidates"} <= set(d)
    assert d["candidates"] == {"left": 1, "right": 1} and d["color"] == "green"


def test_locate_dot_errors(pair):
    w, left, right, sc, _ = pair
    blank = render(sc.replace(lasers=()), "left").image
    with pytest.raises(EstimationError, match="in the right image only: none in the left"):
        locate_dot(w.rig, blank, right)
    with pytest.raises(EstimationError, match="in the left image only"):
        locate_dot(w.rig, left, blank)
    with pytest.raises(EstimationError, match="no green dot in either image"):
        locate_dot(w.rig, blank, blank)
    with pytest.raises(EstimationError, match="not the same dot"):
        locate_dot(w.rig, left, left)
    with pytest.raises(InputError, match="320x240 px but the stereo file's left camera is 640x480"):
        locate_dot(w.rig, left[::2, ::2], right)
    with pytest.raises(InputError, match="RGB"):
        locate_dot(w.rig, left[:, :, 0], right)


def test_a_second_green_dot_is_paired_by_epipolar_geometry(pair):
    """Two green dots: only the consistent pair (the same dot in both images) is used."""
    w, _, _, sc, truth = pair
    o = w.pointer_mm + [0.0, 200.0, 0.0]
    far = w.on_board([-250.0, -150.0])
    sc2 = sc.replace(lasers=(*sc.lasers, Beam(o, far - o, "green", 0.25, 1.0, 0.5, name="g2")))
    left, right = render(sc2, "left").image, render(sc2, "right").image
    loc = locate_dot(w.rig, left, right)
    assert loc.candidates == (2, 2)
    assert loc.triangulation.epipolar_distance_px[0] < 0.5
    # One of the two true dots (the more confident pair), not a mix of both.
    from laserkit.sim.truth import beam_hits

    g2 = next(h for h in beam_hits(sc2, "left") if h.beam == "g2").point_cam_mm
    assert min(np.linalg.norm(loc.point_mm - truth), np.linalg.norm(loc.point_mm - g2)) < 2.0


def test_detect_options_validation():
    for bad in ({"color": "blue"}, {"method": "sift"}, {"min_score": 1.5}, {"max_candidates": 0},
                {"max_epipolar_px": 0.0}):
        with pytest.raises(InputError):
            DetectOptions(**bad)
    with pytest.raises(InputError, match="servo ids"):
        TrackOptions(servo_ids=(1, 1, 2))


# ---------------------------------------------------------------------------------- files and capture
def test_hand_eye_file_round_trip_and_errors(tmp_path):
    p = save_hand_eye(TRUE_TOOL_FROM_CAM, tmp_path / "he.yaml", method="PARK")
    back = load_hand_eye(p)
    np.testing.assert_allclose(back.matrix, TRUE_TOOL_FROM_CAM.matrix, atol=1e-12)
    assert (back.dst, back.src) == ("tool", "cam")
    (tmp_path / "bad.yaml").write_text("tool_from_cam: [[1, 0, 0, 0], [0, 1, 0, 0]]\n")
    with pytest.raises(InputError, match=r"bad.yaml: key 'tool_from_cam'.*shape \(4, 4\)"):
        load_hand_eye(tmp_path / "bad.yaml")
    (tmp_path / "none.yaml").write_text("R: [1]\n")
    with pytest.raises(InputError, match="missing key 'tool_from_cam'"):
        load_hand_eye(tmp_path / "none.yaml")
    with pytest.raises(InputError, match="not found"):
        load_hand_eye(tmp_path / "missing.yaml")
    with pytest.raises(InputError, match="tool_from_cam"):
        save_hand_eye(Pose.identity("base", "tool"), tmp_path / "x.yaml")


def write_video(path, frames):
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 10, (frames[0].shape[1], frames[0].shape[0]))
    if not w.isOpened():
        pytest.skip("OpenCV cannot write FFV1 video here")
    for f in frames:
        w.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    w.release()
    return path


def test_stereo_capture_reads_video_pairs(pair, tmp_path):
    _, left, right, _, _ = pair
    a = write_video(tmp_path / "l.avi", [left, left, left])
    b = write_video(tmp_path / "r.avi", [right, right])
    with StereoCapture(str(a), str(b)) as cap:
        got = list(cap)
    assert len(got) == 2  # stops with the shorter source
    np.testing.assert_array_equal(got[0][0], left)  # lossless, RGB again
    np.testing.assert_array_equal(got[1][1], right)
    with pytest.raises(InputError, match="video file not found"):
        StereoCapture(str(tmp_path / "nope.avi"), str(b))
    with pytest.raises(DeviceError, match="cannot open camera 57"):
        open_source("57")


def test_error_stats():
    s = error_stats([1.0, 2.0, None, 3.0])
    assert s["n"] == 3 and s["median"] == 2.0 and s["max"] == 3.0
    assert s["rms"] == pytest.approx(math.sqrt(14 / 3))
    assert error_stats([])["median"] is None


def test_epipolar_band_holds_the_right_image_of_the_point():
    w = TrackWorld()
    rig = w.rig
    rng = np.random.default_rng(4)
    for _ in range(10):
        z = rng.uniform(300.0, 5000.0)
        p = np.array([rng.uniform(-0.2, 0.2) * z, rng.uniform(-0.15, 0.15) * z, z])
        ul = rig.left.project(p)[0]
        ur = rig.right.project(rig.right_from_left.apply(p))[0]
        box = epipolar_band(rig, ul)
        assert box is not None
        x0, y0, x1, y1 = box
        assert x0 + 18 <= ur[0] < x1 - 18 or x0 == 0 or x1 == rig.right.width
        assert y0 + 18 <= ur[1] < y1 - 18
        assert (y1 - y0) < 80  # a band, not the image


def test_band_search_finds_the_same_dot_as_a_full_search(pair):
    w, left, right, _, _ = pair
    a = locate_dot(w.rig, left, right, DetectOptions(epipolar_search=True))
    b = locate_dot(w.rig, left, right, DetectOptions(epipolar_search=False))
    # The same detection; only the noise estimate (of the band, not the whole image) differs a little.
    np.testing.assert_allclose(a.point_mm, b.point_mm, atol=0.05 * a.triangulation.position_std_mm[0])
    assert a.right.sigma_px == pytest.approx(b.right.sigma_px, rel=0.2)
