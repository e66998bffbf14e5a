"""Laser spot detection: the HSV and template detectors used for tracking (lighting levels, glare,
a second red dot, saturation, the flat-template guard), their predicted centre noise, and the
colour-excess path and refine_centre they share with the markers system."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from laserkit.apps.track_sim import LIGHTING, TrackWorld, _lamp
from laserkit.errors import InputError
from laserkit.laser.dot_search import _matched_filter
from laserkit.laser.spots import (
    LASER_RGB,
    colour_contrast,
    contrast_weights,
    detect_spots,
    hsv_thresholds,
    refine_centre,
    synthesize_template,
)
from laserkit.sim.lasers import Beam
from laserkit.sim.renderer import render
from laserkit.sim.sensor import Sensor, expose
from laserkit.sim.truth import beam_hits

GAIN = Sensor().full_well_e / Sensor().max_dn  # electrons per DN of the simulated sensor
TRACKING = ("template", "hsv")


# ---------------------------------------------------------------------------------- synthetic spots
def spot_image(u, v, amp_dn, sigma_px=1.0, bg_dn=60.0, color="green", shape=(240, 320), rng=None, cov=None,
               noise=True):
    """RGB uint8 image of a Gaussian laser spot (peak ``amp_dn`` in its main channel, unclipped) on a grey
    background, with shot and read noise like the simulated sensor, then clipped. 240 px and more:
    the template detector's half-resolution search is used."""
    H, W = shape
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    dx, dy = xx - np.float32(u), yy - np.float32(v)
    if cov is None:
        g = np.exp(-(dx * dx + dy * dy) / (2 * sigma_px**2))
    else:
        ic = np.linalg.inv(np.asarray(cov, float))
        g = np.exp(-0.5 * (ic[0, 0] * dx * dx + 2 * ic[0, 1] * dx * dy + ic[1, 1] * dy * dy))
    sig = np.float32(bg_dn) + np.float32(amp_dn) * g[:, :, None] * np.asarray(LASER_RGB[color], np.float32)
    if noise:
        rng = rng or np.random.default_rng(0)
        sig = sig + np.sqrt(sig / np.float32(GAIN) + np.float32(0.04)) * rng.standard_normal(sig.shape, np.float32)
    return np.clip(np.rint(sig), 0, 255).astype(np.uint8)


def best_green(res):
    g = res.of_color("green")
    return max(g, key=lambda s: (s.confidence, s.peak)) if g else None


def test_contrast_weights_cancel_white_and_the_other_laser():
    for c, other in (("green", "red"), ("red", "green")):
        w = contrast_weights(c)
        assert abs(w.sum()) < 1e-12  # white light
        assert abs(w @ np.asarray(LASER_RGB[other])) < 1e-12  # the other laser colour
        assert w[{"red": 0, "green": 1}[c]] == 1.0 and w @ np.asarray(LASER_RGB[c]) > 0.8
    img = spot_image(100.3, 80.7, 150, noise=False, shape=(160, 200))
    assert np.abs(colour_contrast(img, "green")[:40, :40]).max() < 1.0  # grey background cancels
    with pytest.raises(InputError, match="unknown laser colour"):
        contrast_weights("blue")


@pytest.mark.parametrize("method", TRACKING)
@pytest.mark.parametrize("bg, amp", [(15.0, 120.0), (60.0, 200.0), (180.0, 60.0), (200.0, 40.0)])
def test_synthetic_spot_over_lighting_levels(method, bg, amp):
    """Dim to bright boards, unsaturated spots: centre within a few hundredths of a pixel, predicted
    sigma close to the scatter over noise draws."""
    rng = np.random.default_rng(int(bg))
    errs, sig = [], []
    for k in range(8):
        u, v = 161.3 + 0.07 * k, 121.6 - 0.05 * k
        res = detect_spots(spot_image(u, v, amp, bg_dn=bg, rng=rng), ("green",), method=method, electrons_per_dn=GAIN)
        s = best_green(res)
        assert s is not None and len(res.of_color("green")) == 1
        errs.append(s.uv - [u, v])
        sig.append(s.sigma_px)
    errs = np.array(errs)
    assert np.all(np.abs(errs.mean(axis=0)) < 3 * errs.std(axis=0) / np.sqrt(len(errs)) + 0.01)  # no bias
    ratio = errs.std(axis=0).mean() / np.mean(sig)
    assert 0.5 < ratio < 1.6


@pytest.mark.parametrize("method", TRACKING)
def test_saturated_spot_is_not_biased(method):
    """A 5x saturated, elliptical spot: the censored fit leaves out clipped pixels; the weighted
    centroid of the clipped shape would be biased by the pixel grid."""
    rng = np.random.default_rng(3)
    cov = [[1.4, 0.35], [0.35, 0.9]]
    errs, sig, naive = [], [], []
    for k in range(10):
        u, v = 150.37 + 0.13 * k, 100.81 - 0.09 * k
        img = spot_image(u, v, 900.0, bg_dn=40.0, rng=rng, cov=cov)
        s = best_green(detect_spots(img, ("green",), method=method, electrons_per_dn=GAIN))
        assert s is not None and s.saturated
        errs.append(s.uv - [u, v])
        sig.append(s.sigma_px)
        cu, cv_, *_ = refine_centre(colour_contrast(img, "green"), s.u, s.v, 1.0)
        naive.append(np.hypot(cu - u, cv_ - v))
    errs = np.array(errs)
    assert np.abs(errs.mean(axis=0)).max() < 0.01
    assert np.sqrt(np.mean(np.sum(errs**2, axis=1) / 2)) < 2.0 * np.sqrt(np.mean(np.square(sig)))
    assert np.sqrt(np.mean(np.square(naive))) > 2 * np.sqrt(np.mean(np.sum(errs**2, axis=1)))


def test_no_spot_on_a_plain_noisy_board():
    rng = np.random.default_rng(5)
    for bg in (15.0, 120.0, 230.0):
        img = spot_image(100, 100, 0.0, bg_dn=bg, rng=rng)
        for m in TRACKING:
            assert detect_spots(img, method=m, electrons_per_dn="auto").spots == ()


def test_flat_template_is_refused_and_a_given_template_works():
    img = spot_image(150.4, 110.2, 150.0)
    with pytest.raises(InputError, match="flat"):
        detect_spots(img, ("green",), method="template", template=np.ones((7, 7)))
    with pytest.raises(InputError, match="at least 3x3"):
        detect_spots(img, ("green",), method="template", template=np.ones(5))
    with pytest.raises(InputError, match="NaN"):
        detect_spots(img, ("green",), method="template", template=np.full((5, 5), np.nan))
    # A template measured from another image (any scale; not separable into two 1D kernels).
    meas = colour_contrast(spot_image(40.0, 40.0, 150.0, shape=(80, 80), cov=[[1.1, 0.2], [0.2, 0.9]]),
                           "green")[33:48, 33:48]
    s = best_green(detect_spots(img, ("green",), method="template", template=meas * 3.0 + 7.0))
    assert s is not None and np.hypot(s.u - 150.4, s.v - 110.2) < 0.05 and s.confidence > 0.8
    # The confidence of the template method is its TM_CCOEFF_NORMED score.
    s2 = best_green(detect_spots(img, ("green",), method="template"))
    assert 0.6 <= s2.confidence <= 1.0


def test_matched_filter_is_the_normalised_score_numerator():
    rng = np.random.default_rng(2)
    m = rng.normal(0, 3, (60, 80)).astype(np.float32)
    m[30:33, 40:43] += 30
    for t in (synthesize_template(1.2), synthesize_template(2.0),
              rng.uniform(0, 1, (7, 5)).astype(np.float32)):  # separable and not
        ref = cv2.filter2D(m, cv2.CV_32F, (t - t.mean()).astype(np.float32), borderType=cv2.BORDER_REPLICATE)
        np.testing.assert_allclose(_matched_filter(m, t), ref, atol=2e-3)


def test_hsv_thresholds_follow_the_image():
    rng = np.random.default_rng(8)
    s_dim, v_dim = hsv_thresholds(spot_image(0, 0, 0.0, bg_dn=15.0, rng=rng))
    s_bright, v_bright = hsv_thresholds(spot_image(0, 0, 0.0, bg_dn=200.0, rng=rng))
    assert v_dim >= 25 and v_bright >= 210 and v_dim < v_bright
    assert s_dim > s_bright  # noisy dim pixels look saturated: the threshold rises
    assert 20 <= s_bright <= 60
    # Explicit thresholds are honoured (a fixed S > 80 misses the dot on a bright board).
    img = spot_image(150.0, 100.0, 60.0, bg_dn=180.0, rng=rng)
    assert best_green(detect_spots(img, ("green",), method="hsv")) is not None
    assert detect_spots(img, ("green",), method="hsv", hsv_min_saturation=80, hsv_min_value=80).spots == ()


def test_electrons_per_dn_adds_photon_noise():
    img = spot_image(150.2, 100.6, 220.0, bg_dn=30.0)
    base = best_green(detect_spots(img, ("green",), method="template"))
    shot = best_green(detect_spots(img, ("green",), method="template", electrons_per_dn=GAIN))
    auto = best_green(detect_spots(img, ("green",), method="template", electrons_per_dn="auto"))
    assert shot.sigma_px > 1.3 * base.sigma_px
    assert auto.sigma_px == pytest.approx(shot.sigma_px, rel=0.3)
    assert (shot.u, shot.v) == (base.u, base.v)  # only the prediction changes
    for bad in ("lots", -1.0, 0.0, float("nan")):
        with pytest.raises(InputError, match="electrons_per_dn"):
            detect_spots(img, ("green",), method="template", electrons_per_dn=bad)


def test_excess_path_and_refine_centre_behave_as_before():
    """The colour-excess detector (markers) keeps its centre and sigma: refine_centre on the
    colour excess, sigma from the background noise unless electrons_per_dn is given."""
    img = spot_image(140.35, 110.8, 150.0, sigma_px=1.5, color="red", bg_dn=50.0)
    res = detect_spots(img, ("red",), method="excess")
    assert len(res.spots) == 1
    s = res.spots[0]
    ex = img[:, :, 0].astype(np.float32) - 0.5 * (img[:, :, 1].astype(np.float32) + img[:, :, 2])
    u, v, sig, *_ = refine_centre(ex, round(s.u), round(s.v), res.noise_dn)  # from the integer peak
    assert (u, v) == pytest.approx((s.u, s.v), abs=2e-3)  # (its iteration stops at 1e-4 px steps)
    assert sig == pytest.approx(s.sigma_px, rel=0.02)
    assert np.hypot(s.u - 140.35, s.v - 110.8) < 0.05
    assert detect_spots(img, ("red",), method="excess", electrons_per_dn=GAIN).spots[0].sigma_px > s.sigma_px
    # The tracking detectors find the same red spot.
    for m in TRACKING:
        r = detect_spots(img, ("red",), method=m).spots
        assert len(r) == 1 and np.hypot(r[0].u - 140.35, r[0].v - 110.8) < 0.05


# ---------------------------------------------------------------------------------- rendered scenes
def _glare_ab(world: TrackWorld) -> np.ndarray:
    """Board coordinates of the lamp's highlight seen by the left camera (mirror reflection)."""
    lamp = _lamp(world.distance_mm, *LIGHTING[world.lighting]).position_mm
    wb, n = world.world_from_board, world.board_normal
    mirror = lamp - 2 * ((lamp - wb.t_mm) @ n) * n
    cam = world.cameras(np.zeros(3))[0].center_mm
    d = mirror - cam
    H = cam + ((wb.t_mm - cam) @ n) / (d @ n) * d
    return (H - wb.t_mm) @ wb.R[:, :2]


@pytest.fixture(scope="module")
def rendered():
    """Expected signal and truth of the left camera in several rendered set-ups (rendered once)."""
    out = {}

    def add(name, world, ab, extra=(), green=True):
        sc = world.scene(np.zeros(3), world.on_board(ab) if green else None)
        sc = sc.replace(lasers=(*sc.lasers, *extra))
        hits = {h.beam: h for h in beam_hits(sc, "left")}
        out[name] = {"signal": render(sc, "left").signal, "sensor": sc.sensor,
                     "truth": hits["green"].pixel if green else None,
                     "red": [h.pixel for b, h in hits.items() if b.startswith("red")]}

    for light, d in (("dim", 1000.0), ("office", 1000.0), ("bright", 600.0), ("bright", 2000.0)):
        add(f"{light}_{int(d)}", TrackWorld(distance_mm=d, lighting=light, board_tilt_deg=(15.0, 0.0)),
            [70.0, -40.0])
    glare = TrackWorld(distance_mm=1000.0, lighting="glare")
    h = _glare_ab(glare)
    add("glare_flank", glare, h + [170.0, -120.0])
    add("glare_only", glare, h, green=False)
    # A second red pointer whose dot overlaps the green one (3 mm = 1.8 px away).
    w = TrackWorld(distance_mm=1000.0, lighting="office")
    tgt = w.on_board([20.0, 30.0])
    p2 = w.on_board([23.0, 30.0])
    o = w.pointer_mm + [0.0, 150.0, 0.0]
    add("red_overlap", w, [20.0, 30.0], extra=(Beam(o, p2 - o, "red", w.red_power_mw, 1.0, 0.5, name="red2"),))
    assert np.linalg.norm(out["red_overlap"]["truth"] - out["red_overlap"]["red"][1]) < 3.0
    del tgt
    return out


def draws(case, n, seed=0):
    rng = np.random.default_rng(seed)
    return [expose(case["signal"], case["sensor"], rng) for _ in range(n)]


@pytest.mark.parametrize("method", TRACKING)
@pytest.mark.parametrize("name", ["dim_1000", "office_1000", "bright_600", "bright_2000", "glare_flank",
                                  "red_overlap"])
def test_rendered_dot_found_at_the_truth(rendered, method, name):
    case = rendered[name]
    errs, sig = [], []
    for img in draws(case, 6):
        res = detect_spots(img, ("green",), method=method, electrons_per_dn=GAIN)
        s = best_green(res)
        assert s is not None, f"{name}: {res.rejected}"
        assert len(res.of_color("green")) == 1  # no green detection in the glare or at a red dot
        errs.append(s.uv - case["truth"])
        sig.append(s.sigma_px)
    errs = np.array(errs)
    rms = np.sqrt(np.mean(np.sum(errs**2, axis=1) / 2))
    assert rms < 0.1
    # Within 2x of the prediction (bias included); the benchmark pools hundreds of draws.
    assert rms < 2.0 * np.sqrt(np.mean(np.square(sig))) + 0.005


def test_glare_alone_makes_no_green_spot(rendered):
    img = draws(rendered["glare_only"], 1)[0]
    assert (img >= 255).all(axis=2).sum() > 1000  # the highlight is saturated white
    for m in TRACKING:
        res = detect_spots(img, ("green",), method=m, electrons_per_dn=GAIN)
        assert res.of_color("green") == ()


def test_red_dots_are_found_as_red_not_green(rendered):
    case = rendered["red_overlap"]
    img = draws(case, 1, seed=4)[0]
    for m in TRACKING:
        res = detect_spots(img, ("red", "green"), method=m, electrons_per_dn=GAIN)
        g = res.of_color("green")
        assert len(g) == 1 and np.linalg.norm(g[0].uv - case["truth"]) < 0.1
        # The arm's red dot (board centre) is far from the others and found; the overlapping one
        # may merge with the green dot's halo in the red map, but never becomes green.
        reds = res.of_color("red")
        assert any(np.linalg.norm(r.uv - case["red"][0]) < 0.3 for r in reds)


# ---------------------------------------------------------------------------------- two colours, one place
def test_core_of_a_heavily_saturated_red_spot_is_not_a_green_spot():
    # Ten times saturated: red clips while its 4 % leak into green keeps rising, so the core shows
    # a green excess; it belongs to the red spot.
    img = spot_image(160.3, 120.6, 6000.0, sigma_px=2.0, color="red")
    res = detect_spots(img, ("red", "green"), method="excess")
    assert not res.of_color("green")
    assert any("part of a red spot" in r.reason for r in res.rejected)
    (red,) = res.of_color("red")
    assert abs(red.u - 160.3) < 0.3 and abs(red.v - 120.6) < 0.3


def test_green_dot_overlapping_a_brighter_red_dot_is_kept():
    rng = np.random.default_rng(3)
    green = spot_image(150.2, 110.4, 600.0, sigma_px=1.5, noise=False).astype(np.float32)
    red = spot_image(152.0, 113.7, 1500.0, sigma_px=1.5, color="red", noise=False).astype(np.float32)
    sig = green + red - 60.0  # one background
    sig = sig + np.sqrt(sig / np.float32(GAIN) + 0.04) * rng.standard_normal(sig.shape, np.float32)
    img = np.clip(np.rint(sig), 0, 255).astype(np.uint8)
    for method in ("excess", "template", "hsv"):
        g = best_green(detect_spots(img, ("green",), method=method))
        assert g is not None, method
        assert np.hypot(g.u - 150.2, g.v - 110.4) < 1.5, (method, g)


@pytest.mark.parametrize("amp", [150.0, 600.0])  # unsaturated, and both clipped
def test_excess_centres_of_a_red_and_a_green_spot_3_px_apart(amp):
    # The colour excess sees the other laser as a hole beside the spot; measured on the contrast
    # map instead, each centre is as good as alone.
    rng = np.random.default_rng(5)
    green = spot_image(150.3, 110.6, amp, sigma_px=1.2, noise=False).astype(np.float32)
    red = spot_image(152.9, 112.1, amp, sigma_px=1.2, color="red", noise=False).astype(np.float32)
    sig = green + red - 60.0
    sig = sig + np.sqrt(sig / np.float32(GAIN) + 0.04) * rng.standard_normal(sig.shape, np.float32)
    img = np.clip(np.rint(sig), 0, 255).astype(np.uint8)
    res = detect_spots(img, ("green", "red"), method="excess")
    (g,), (r,) = res.of_color("green"), res.of_color("red")
    tol = 0.05 if amp < 200 else 0.12
    assert np.hypot(g.u - 150.3, g.v - 110.6) < tol
    assert np.hypot(r.u - 152.9, r.v - 112.1) < tol
