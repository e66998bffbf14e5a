"""Spot detection (colour-excess detector) against rendered ground truth."""

import numpy as np
import pytest

from laserkit.camera import inspect_camera, webcam_camera
from laserkit.errors import InputError
from laserkit.geometry import Pose
from laserkit.laser.spots import detect_spots, refine_centre, synthesize_template
from laserkit.sim import Beam, Constant, Lighting, Noise, PlanePatch, PointLight, Scene, SceneCamera, Sensor, render
from laserkit.sim.truth import beam_hits

FACING = np.diag([1.0, -1.0, -1.0])


def wall(dist, texture=None):
    return PlanePatch(Pose.from_rt(FACING, [0, 0, dist], "world", "wall"), None,
                      texture or Noise(np.full(3, 0.55), 0.05, 40.0, seed=2), "wall")


def scene(cam, dist, beams, seed=0, lighting=None):
    return Scene((SceneCamera("c", cam, Pose.identity("world", "c")),), (wall(dist),), tuple(beams),
                 lighting or Lighting(0.012), Sensor(saturation_mw_mm2=0.02), seed=seed)


@pytest.fixture(scope="module")
def three_spots():
    cam = inspect_camera()
    beams = [Beam([60, -50, 0], [0, 0, 1], "red", 0.02, 0.8, 0.3, name="r1"),
             Beam([-60, -50, 0], [0, 0, 1], "green", 0.02, 0.8, 0.3, name="g1"),
             Beam([60, 50, 0], [0, 0, 1], "red", 0.02, 0.8, 0.3, name="r2")]
    out = []
    for k, dist in enumerate((1500.0, 3000.0)):
        sc = scene(cam, dist, beams, seed=k)
        out.append((render(sc).image, beam_hits(sc)))
    return out


def test_finds_and_classifies_spots_with_subpixel_centres(three_spots):
    errs, sigmas = [], []
    for image, hits in three_spots:
        res = detect_spots(image)
        assert len(res.spots) == 3
        for h in hits:
            color = "green" if h.beam.startswith("g") else "red"
            s = min(res.spots, key=lambda s: np.hypot(s.u - h.pixel[0], s.v - h.pixel[1]))
            assert s.color == color
            errs.append([s.u - h.pixel[0], s.v - h.pixel[1]])
            sigmas.append(s.sigma_px)
    errs = np.array(errs)
    assert np.sqrt(np.mean(errs**2)) < 0.05
    # The predicted sigma is of the right size (within a factor 3 of the error magnitude).
    assert 0.003 < np.mean(sigmas) < 0.1


def test_centroid_noise_matches_predicted_sigma():
    cam = webcam_camera().with_(dist=np.zeros(5))
    beam = Beam([20, -10, 0], [0, 0, 1], "red", 0.02, 0.8, 0.3)
    errs, sig = [], []
    for k in range(30):
        sc = Scene((SceneCamera("c", cam, Pose.identity("world", "c")),),
                   (wall(800, Constant(np.full(3, 0.55))),), (beam,), Lighting(0.012), Sensor(saturation_mw_mm2=0.02),
                   seed=k)
        h = beam_hits(sc)[0]
        s = detect_spots(render(sc).image, ("red",)).spots[0]
        errs.append(s.u - h.pixel[0])
        sig.append(s.sigma_px)
    ratio = np.std(errs) / np.mean(sig)
    assert 0.6 < ratio < 1.6


def test_glare_and_saturation_bloom_are_rejected_with_reasons():
    cam = webcam_camera()
    # A lamp's white highlight on the wall, a bright green spot that saturates, a huge green
    # bloom (a defocused reflection), and the red spot to find.
    lamp = PointLight(np.array([-250.0, -250.0, 0.0]), intensity_mw_sr=800.0, specular=3.0, shininess=40.0)
    beams = [Beam([60, 40, 0], [0, 0, 1], "red", 0.02, 0.8, 0.3),
             Beam([-60, 20, 0], [0, 0, 1], "green", 2.0, 0.8, 0.3),
             Beam([150, -100, 0], [0, 0, 1], "green", 40.0, 100.0, 0.0)]
    sc = scene(cam, 900.0, beams, lighting=Lighting(0.01, points=(lamp,)))
    res = detect_spots(render(sc).image)
    hits = beam_hits(sc)
    reds = res.of_color("red")
    assert len(reds) == 1
    assert np.hypot(reds[0].u - hits[0].pixel[0], reds[0].v - hits[0].pixel[1]) < 0.3
    greens = res.of_color("green")
    assert len(greens) == 1 and greens[0].saturated
    # Saturated on the highlight's gradient, its centre is biased a little (clipping is uneven).
    assert np.hypot(greens[0].u - hits[1].pixel[0], greens[0].v - hits[1].pixel[1]) < 1.0
    assert any("too large" in r.reason for r in res.rejected)


def test_bad_input():
    with pytest.raises(InputError, match=r"RGB image of shape \(H, W, 3\)"):
        detect_spots(np.zeros((10, 10), np.uint8))
    with pytest.raises(InputError, match="unknown laser colour"):
        detect_spots(np.zeros((10, 10, 3), np.uint8), ("blue",))
    with pytest.raises(InputError, match="method"):
        detect_spots(np.zeros((10, 10, 3), np.uint8), method="magic")
    with pytest.raises(InputError, match="flat"):
        detect_spots(np.zeros((20, 20, 3), np.uint8), method="template", template=np.ones((5, 5)))
    assert synthesize_template(1.5).shape[0] % 2 == 1


def test_refine_centre_on_an_exact_gaussian():
    yy, xx = np.mgrid[0:41, 0:41]
    img = (100 * np.exp(-((xx - 20.3) ** 2 + (yy - 19.8) ** 2) / (2 * 1.6**2))).astype(np.float32)
    u, v, sig, peak, radius, elong = refine_centre(img, 20, 20, 1.0)
    assert abs(u - 20.3) < 1e-3 and abs(v - 19.8) < 1e-3
    assert radius == pytest.approx(1.6, rel=0.25)
    assert elong < 1.2
