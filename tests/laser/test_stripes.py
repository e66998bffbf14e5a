"""Stripe extraction against the renderer's exact truth (``sim.truth.sheet_profile``).

Scenes are rendered once at 320x240 (module fixtures); brightness levels and noise draws reuse
a render: laser light is linear in the laser power, so ``base + k * laser_signal`` through the
renderer's own sensor model (``sim.sensor.expose``) is the image of the scene with the power
scaled by k.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import pytest

from laserkit.camera import mono_camera
from laserkit.errors import InputError
from laserkit.geometry import Pose, rot_x, rot_y, rot_z
from laserkit.laser import stripes
from laserkit.laser.stripes import (
    METHODS,
    REASONS,
    StripeCandidates,
    StripeParams,
    StripeResult,
    estimate_noise,
    extract_stripe,
    extract_stripe_batch,
)
from laserkit.sim import (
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
    look_at,
    render,
)
from laserkit.sim.sensor import expose
from laserkit.sim.truth import sheet_profile

SCALE = 0.5  # 320x240 renders keep the module fast


# ---------------------------------------------------------------------------------- scenes
def _scene(kind: str, thickness_mm: float = 0.3, blur_px: float = 0.7, fan_deg: float = 70.0) -> Scene:
    cam = mono_camera().scaled(SCALE)
    pose = look_at([0, -150, 400], [0, 10, 0], up=[0, 1, 0], src="p")
    belt = PlanePatch(Pose.identity("world", "belt"), None, Constant(np.full(3, 0.45)), "belt")
    # A sheet slightly turned about z: the line slants, its subpixel phase sweeps all values.
    sheets = [Sheet([0, 0, 450], [0, 0, -1], [1, 0.04, 0], fan_deg, "red", 10.0, thickness_mm, 0.5, 450, "main")]
    surfaces: list = [belt]
    if kind == "tilted":
        surfaces = [PlanePatch(Pose.from_rt(rot_y(np.radians(25)) @ rot_x(np.radians(10)), [0, 0, 20], "world", "t"),
                               None, Constant(np.full(3, 0.5)), "tilted")]
    elif kind == "boxes":
        surfaces += [Box(Pose.from_rt(rot_z(np.radians(15)), [-70, 0, 12.5], "world", "b1"), (50, 60, 25),
                         Constant(np.full(3, 0.6)), "b1"),
                     Box(Pose.from_rt(rot_z(np.radians(-10)), [55, 5, 30], "world", "b2"), (40, 50, 60),
                         Constant(np.full(3, 0.35)), "b2")]
    elif kind == "heightfield":
        xs = np.linspace(-160, 160, 41)
        X, Y = np.meshgrid(xs, xs)
        Z = 4 + 12 * np.exp(-((X + 60) ** 2 + Y**2) / (2 * 30.0**2)) + 18 * np.exp(-((X - 50) ** 2 + Y**2) / 800.0)
        surfaces = [HeightField(Pose.identity("world", "hf"), (-160, 160), (-160, 160), Z,
                                Noise(np.full(3, 0.5), 0.1, 20.0, seed=3), "hf")]
    elif kind == "reflection":
        # A second, weaker sheet about 20 px away: a reflection of the line.
        sheets.append(Sheet([0, -60, 450], [0, 0, -1], [1, 0, 0], 70.0, "red", 4.0, thickness_mm, 0.5, 450, "ghost"))
    elif kind == "tape":
        # A white tape on the belt, 25 mm beside the line: in bright ambient light a line itself.
        tape = PlanePatch(Pose.from_rt(rot_z(np.radians(-2)), [0, 25, 0.2], "world", "tape"), (400.0, 2.5),
                          Constant(np.full(3, 0.95)), "tape")
        surfaces = [belt, tape]
    sensor = Sensor(mono=True, saturation_mw_mm2=0.06, blur_sigma_px=blur_px)
    light = Lighting(0.045 if kind == "tape" else 0.012)
    return Scene((SceneCamera("p", cam, pose),), tuple(surfaces), tuple(sheets), light, sensor, 0)


@dataclass
class Rendered:
    scene: Scene
    base: np.ndarray  # (H, W) lamp light, blurred
    laser: np.ndarray  # (H, W) laser light
    truth_v: np.ndarray  # (W,) truth row where one truth crossing, NaN elsewhere
    good: np.ndarray  # (W,) columns with one truth crossing, away from jumps and ends
    count: np.ndarray  # (W,) truth crossings per column

    def image(self, peak_dn: float, seed: int = 1, laser_gain: np.ndarray | float = 1.0) -> np.ndarray:
        """Noisy uint8 frame with the median column peak of the laser at ``peak_dn`` (unclipped);
        ``laser_gain`` (W,) scales the laser light per column (a dark object: 0)."""
        col_peak = self.laser.max(axis=0)
        k = peak_dn / 255.0 / np.median(col_peak[col_peak > 0])
        sig = (self.base + k * self.laser * laser_gain)[:, :, None].astype(np.float32)
        return expose(sig, self.scene.sensor, np.random.default_rng(seed))

    def background(self, seed: int = 99) -> np.ndarray:
        return expose(self.base[:, :, None].astype(np.float32), self.scene.sensor, np.random.default_rng(seed))

    def errors(self, res: StripeResult) -> np.ndarray:
        m = self.good & res.valid
        return (res.position_px - self.truth_v)[m]

    def detection_rate(self, res: StripeResult) -> float:
        return float(np.count_nonzero(self.good & res.valid) / np.count_nonzero(self.good))


def _rendered(scene: Scene) -> Rendered:
    r = render(scene)
    u, v, _ = sheet_profile(scene, "main")
    W = scene.cameras[0].model.width
    ui = u.astype(int)
    count = np.bincount(ui, minlength=W)
    truth = np.full(W, np.nan)
    one = count[ui] == 1
    truth[ui[one]] = v[one]
    jump = ~(np.abs(np.diff(truth)) <= 1.5)  # NaN counts as a jump
    near_jump = np.zeros(W, bool)
    near_jump[1:] |= jump
    near_jump[:-1] |= jump
    return Rendered(scene, (r.signal - r.laser_signal)[:, :, 0], r.laser_signal[:, :, 0], truth,
                    np.isfinite(truth) & ~near_jump, count)


_CACHE: dict[tuple, Rendered] = {}


def rendered(kind: str, **kw: float) -> Rendered:
    key = (kind, tuple(sorted(kw.items())))
    if key not in _CACHE:
        _CACHE[key] = _rendered(_scene(kind, **kw))
    return _CACHE[key]


def rms(e: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(e))))


# ---------------------------------------------------------------------------------- smoke and shapes
@pytest.mark.parametrize("method", METHODS)
def test_smoke_every_method(method):
    rd = rendered("flat")
    res = extract_stripe(rd.image(120), method)
    W = rd.laser.shape[1]
    for key in ("position_px", "valid", "peak", "width_px", "saturated", "background"):
        assert getattr(res, key).shape == (W,)
    assert res.method == method and res.axis == 0
    assert res.valid.mean() > 0.98
    assert np.all(np.isnan(res.position_px[~res.valid]))
    assert res.points_px().shape == (np.count_nonzero(res.valid), 2)
    np.testing.assert_array_equal(res.u_px, np.arange(W))
    assert res.noise.shape == () and float(res.noise) > 0


def test_axis_1_is_the_transposed_problem():
    img = rendered("flat").image(120)
    a = extract_stripe(img, "steger")
    b = extract_stripe(img.T, "steger", axis=1)
    assert b.position_px.shape == (img.shape[1],)
    np.testing.assert_array_equal(a.valid, b.valid)
    np.testing.assert_allclose(a.position_px[a.valid], b.position_px[b.valid], atol=1e-9)
    np.testing.assert_allclose(b.points_px(), a.points_px()[:, ::-1], atol=1e-9)
    np.testing.assert_array_equal(b.v_px, np.arange(img.shape[1]))


def test_dtypes_and_colour_channel():
    img = rendered("flat").image(120)
    ref = extract_stripe(img, "cog")
    # uint16 (the same image at 16 bits) and float (scaled) give the same centres.
    r16 = extract_stripe(img.astype(np.uint16) * 257, "cog")
    rf = extract_stripe(img.astype(np.float32) / 255.0, "cog")
    for r in (r16, rf):
        np.testing.assert_array_equal(r.valid, ref.valid)
        np.testing.assert_allclose(r.position_px[r.valid], ref.position_px[ref.valid], atol=1e-5)
    np.testing.assert_allclose(r16.peak[r16.valid], 257 * ref.peak[ref.valid], rtol=1e-6)
    # RGB: the stripe in red, a different image in green and blue.
    rgb = np.stack([img, np.full_like(img, 40), img[::-1]], axis=-1)
    for ch in (0, "r", "red"):
        rc = extract_stripe(rgb, "cog", channel=ch)
        np.testing.assert_array_equal(rc.position_px, ref.position_px)
    # (H, W, 1) is mono.
    np.testing.assert_array_equal(extract_stripe(img[:, :, None], "cog").position_px, ref.position_px)


# ---------------------------------------------------------------------------------- errors
def test_input_errors():
    img = np.zeros((40, 50), np.uint8)
    with pytest.raises(InputError, match=r"expected shape \(H, W\)"):
        extract_stripe(np.zeros(10))
    with pytest.raises(InputError, match=r"got \(2, 40, 50, 3\)"):
        extract_stripe(np.zeros((2, 40, 50, 3)))
    with pytest.raises(InputError, match="choose channel"):
        extract_stripe(np.zeros((40, 50, 3), np.uint8))
    with pytest.raises(InputError, match="channel 'x' unknown"):
        extract_stripe(np.zeros((40, 50, 3), np.uint8), channel="x")
    with pytest.raises(InputError, match="channel must be 0..2"):
        extract_stripe(np.zeros((40, 50, 3), np.uint8), channel=3)
    with pytest.raises(InputError, match="single-channel image"):
        extract_stripe(img, channel=0)
    with pytest.raises(InputError, match="method: expected one of"):
        extract_stripe(img, "centroid")
    with pytest.raises(InputError, match="axis: expected 0"):
        extract_stripe(img, axis=2)
    with pytest.raises(InputError, match=r"background: expected shape \(40, 50\).*got \(40, 49\)"):
        extract_stripe(img, background=np.zeros((40, 49), np.uint8))
    with pytest.raises(InputError, match="NaN or infinite"):
        extract_stripe(np.full((40, 50), np.nan))
    with pytest.raises(InputError, match="dtype bool"):
        extract_stripe(np.zeros((40, 50), bool))
    with pytest.raises(InputError, match="too small"):
        extract_stripe(np.zeros((2, 50), np.uint8))
    with pytest.raises(InputError, match=r"expected shape \(F, H, W\)"):
        extract_stripe_batch(img)
    with pytest.raises(InputError, match="at least one frame"):
        extract_stripe_batch(np.zeros((0, 40, 50), np.uint8))
    with pytest.raises(InputError, match=r"background: expected shape \(40, 50\) or \(3, 40, 50\)"):
        extract_stripe_batch(np.zeros((3, 40, 50), np.uint8), background=np.zeros((2, 40, 50), np.uint8))


@pytest.mark.parametrize("kw, match", [
    ({"min_snr": -1}, "min_snr: expected a finite number >= 0"),
    ({"max_width_px": 0.5}, "max_width_px"),
    ({"noise": 0.0}, r"noise: expected a finite number > 0"),
    ({"min_run": 0}, "min_run: expected an integer >= 1"),
    ({"track_window": 1.5}, "track_window: expected an integer"),
    ({"steger_iterations": True}, "steger_iterations"),
    ({"saturation": "255"}, "saturation: expected a number"),
    ({"max_jump_px": float("nan")}, "max_jump_px"),
])
def test_params_validation(kw, match):
    with pytest.raises(InputError, match=match):
        StripeParams(**kw)


def test_result_validation():
    cands = StripeCandidates(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0), np.zeros(0),
                             np.zeros(0, "<U9"))
    kw = dict(valid=np.array([True, False]), peak=np.zeros(2), width_px=np.zeros(2), saturated=np.zeros(2, bool),
              background=np.zeros(2), candidates=cands, noise=np.array(1.0), threshold=np.array(5.0), axis=0)
    with pytest.raises(InputError, match="valid profile"):
        StripeResult(position_px=np.array([np.nan, np.nan]), method="cog", **kw)
    with pytest.raises(InputError, match="method"):
        StripeResult(position_px=np.array([1.0, np.nan]), method="nope", **kw)
    with pytest.raises(InputError, match=r"width_px: expected shape \(3,\)"):
        StripeResult(position_px=np.array([1.0, np.nan, 2.0]), method="cog",
                     **{**kw, "valid": np.ones(3, bool), "peak": np.zeros(3)})
    with pytest.raises(InputError, match="unknown reason"):
        StripeCandidates(np.zeros(1, np.int64), np.zeros(1, np.int64), np.zeros(1), np.zeros(1), np.array(["bad"]))
    with pytest.raises(InputError, match=r"peak: expected shape \(1,\)"):
        StripeCandidates(np.zeros(1, np.int64), np.zeros(1, np.int64), np.zeros(1), np.zeros(2), np.array(["weaker"]))


# ---------------------------------------------------------------------------------- accuracy
# Realistic SNR: a 120 DN stripe over ~20 DN background with the renderer's shot and read noise.
ACCURACY = {  # method: RMS bound (px) on every scene
    "argmax": 0.35,
    "parabola": 0.09,
    "gaussian": 0.05,
    "cog": 0.05,
    "steger": 0.05,
    "auto": 0.05,
}


@pytest.mark.parametrize("kind", ["flat", "tilted", "boxes", "heightfield", "reflection"])
@pytest.mark.parametrize("method", METHODS)
def test_accuracy_against_truth(kind, method):
    rd = rendered(kind)
    res = extract_stripe(rd.image(120), method)
    e = rd.errors(res)
    assert rd.detection_rate(res) > 0.97
    assert rms(e) < ACCURACY[method], f"{kind} {method}: RMS {rms(e):.4f} px"
    assert np.abs(e).max() < {"argmax": 0.75, "parabola": 0.3}.get(method, 0.2)
    # Never a wrong line: every valid column with a truth is within 1 px of it.
    near = np.isfinite(rd.truth_v) & res.valid
    assert np.all(np.abs(res.position_px[near] - rd.truth_v[near]) < 1.0)


def test_noise_free_signal_is_nearly_exact():
    rd = rendered("tilted")
    for method, tol in (("gaussian", 0.003), ("steger", 0.003), ("cog", 0.012)):
        e = rd.errors(extract_stripe(rd.laser, method))
        assert rms(e) < tol, method


def test_single_step_steger_has_peak_locking_bias():
    rd = rendered("tilted")
    img = rd.laser  # noise-free: only the estimator's bias remains
    classic = rms(rd.errors(extract_stripe(img, "steger", params=StripeParams(steger_iterations=1))))
    newton = rms(rd.errors(extract_stripe(img, "steger")))
    assert classic > 5 * newton and classic > 0.01


@pytest.mark.parametrize("width, methods", [
    ({"thickness_mm": 0.05, "blur_px": 0.3}, ("gaussian", "cog", "auto")),   # FWHM ~1.1 px
    ({"thickness_mm": 6.0}, ("steger", "cog", "auto")),                      # FWHM ~6 px
])
def test_accuracy_thin_and_wide_stripes(width, methods):
    rd = rendered("flat", **width)
    img = rd.image(150)
    fwhm = float(np.nanmedian(extract_stripe(img, "cog").width_px))
    assert (fwhm < 1.6) if width["thickness_mm"] < 1 else (fwhm > 5.0)
    for m in methods:
        res = extract_stripe(img, m)
        assert rd.detection_rate(res) > 0.97
        assert rms(rd.errors(res)) < 0.05, f"{m} at FWHM {fwhm:.2f}: {rms(rd.errors(res)):.4f}"


def test_saturated_stripe():
    rd = rendered("flat")
    img = rd.image(4 * 255)  # four times the full scale
    res = extract_stripe(img, "steger")
    assert res.saturated[res.valid].mean() > 0.95
    assert rd.detection_rate(res) > 0.97
    assert rms(rd.errors(res)) < 0.05
    # The plateau centre alone (argmax) is much worse: the edges carry the subpixel position.
    assert rms(rd.errors(extract_stripe(img, "argmax"))) > 2 * rms(rd.errors(res))
    # A 10-bit sensor in uint16: saturation is at 1023, not at the dtype's maximum.
    img10 = img.astype(np.uint16) * 4 + 3
    r10 = extract_stripe(img10, "steger", params=StripeParams(saturation=1023))
    np.testing.assert_array_equal(r10.saturated, res.saturated)
    assert not extract_stripe(img10, "steger").saturated.any()


# ---------------------------------------------------------------------------------- gaps, peaks, background
def test_gaps_are_invalid_never_invented():
    rd = rendered("flat", fan_deg=30.0)  # the fan lights only the middle of the image
    res = extract_stripe(rd.image(120), "steger")
    lit = rd.count > 0
    assert 0.2 < lit.mean() < 0.8
    assert not np.any(res.valid & ~lit)
    assert np.all(np.isnan(res.position_px[~res.valid]))
    assert np.all(np.isnan(res.peak[~res.valid])) and not np.any(res.saturated[~res.valid])
    assert rd.detection_rate(res) > 0.97
    # A black stretch of the belt that reflects no laser light: a gap inside the line.
    rd = rendered("flat")
    gain = np.ones(rd.laser.shape[1])
    gain[100:130] = 0.0
    res = extract_stripe(rd.image(120, laser_gain=gain), "steger")
    assert not res.valid[100:130].any()
    assert res.valid[:100].all() and res.valid[130:].all()
    # On the boxes, a column next to a box edge can hold real light of the line's end in part
    # of its pixels, where the truth (both bracketing pixel centres on one surface) has none;
    # elsewhere there is no detection without a truth.
    rb = rendered("boxes")
    res_b = extract_stripe(rb.image(120), "steger")
    near_truth = np.convolve(rb.count > 0, np.ones(3), mode="same") > 0
    assert not np.any(res_b.valid & ~near_truth)


def test_pure_noise_gives_nothing(rng):
    img = np.clip(rng.normal(30, 3, (240, 320)), 0, 255).astype(np.uint8)
    res = extract_stripe(img, "steger")
    assert res.valid.sum() == 0
    assert float(res.noise) == pytest.approx(3.0, rel=0.15)
    assert estimate_noise(img) == pytest.approx(3.0, rel=0.15)
    assert estimate_noise(img.T, axis=1) == pytest.approx(estimate_noise(img), rel=1e-12)


def test_reflection_is_a_rejected_candidate():
    rd = rendered("reflection")
    res = extract_stripe(rd.image(120), "steger")
    assert rms(rd.errors(res)) < 0.05
    _, gv, _ = sheet_profile(rd.scene, "ghost")
    c = res.candidates
    weak = c.reason == "weaker"
    assert weak.sum() > 0.9 * res.valid.sum()
    # The rejected candidates lie on the ghost line, with a smaller peak than the kept line.
    assert np.median(np.abs(c.position_px[weak] - np.median(gv))) < 3
    assert np.all(c.peak[weak] < res.peak[c.profile[weak]])
    assert set(c.reason) <= set(REASONS)


def test_brighter_glint_off_the_line_is_rejected_by_continuity():
    rd = rendered("flat")
    img = rd.image(120).astype(np.float64)
    # A glint brighter than the line, 40 px below it, in 6 columns.
    cols = np.arange(150, 156)
    v_glint = rd.truth_v[cols] + 40
    rows = np.arange(img.shape[0])[:, None]
    img[:, cols] += 200 * np.exp(-0.5 * ((rows - v_glint[None, :]) / 1.0) ** 2)
    res = extract_stripe(np.clip(img, 0, 255).astype(np.uint8), "steger")
    np.testing.assert_array_less(np.abs(res.position_px[cols] - rd.truth_v[cols]), 0.2)
    off = res.candidates.reason == "off_track"
    np.testing.assert_array_equal(np.sort(res.candidates.profile[off]), cols)
    np.testing.assert_allclose(res.candidates.position_px[off], v_glint, atol=0.1)


def test_isolated_speck_and_wide_glare_are_rejected():
    rd = rendered("flat", fan_deg=30.0)
    img = rd.image(120).astype(np.float64)
    rows = np.arange(img.shape[0])[:, None]
    # A speck in 2 columns where there is no line, and a 25 px wide glow in others.
    img[:, 10:12] += 120 * np.exp(-0.5 * ((rows - 60.0) / 0.8) ** 2)
    img[:, 20:40] += 80 * np.exp(-0.5 * ((rows - 100.0) / 10.0) ** 2)
    res = extract_stripe(np.clip(img, 0, 255).astype(np.uint8), "steger")
    assert not res.valid[:45].any()
    c = res.candidates
    assert set(c.profile[c.reason == "short_run"]) == {10, 11}
    assert set(range(20, 40)) <= set(c.profile[c.reason == "too_wide"])
    # With min_run=1 the speck is accepted.
    one = extract_stripe(np.clip(img, 0, 255).astype(np.uint8), "steger", params=StripeParams(min_run=1))
    assert one.valid[10:12].all()


def test_background_frame_removes_ambient_structure():
    rd = rendered("tape")
    img, bg = rd.image(80), rd.background()
    # Without the laser-off frame the brighter tape wins: a wrong line in most columns.
    plain = extract_stripe(img, "steger")
    wrong = plain.valid & rd.good & ~(np.abs(plain.position_px - rd.truth_v) < 2)
    assert wrong.sum() > 0.5 * rd.good.sum()
    sub = extract_stripe(img, "steger", background=bg)
    assert rd.detection_rate(sub) > 0.97
    assert rms(rd.errors(sub)) < 0.05
    assert np.abs(sub.background[sub.valid]).mean() < 3  # what is left of the background
    # The background is subtracted in float: the result matches subtracting it by hand.
    manual = extract_stripe(img.astype(np.float32) - bg.astype(np.float32), "steger")
    np.testing.assert_allclose(sub.position_px[sub.valid], manual.position_px[manual.valid], atol=1e-9)


# ---------------------------------------------------------------------------------- batch
@pytest.mark.parametrize("chunk_pixels", [1 << 20, 1])  # one chunk; one frame per chunk
def test_batch_matches_single_frames(chunk_pixels, monkeypatch):
    monkeypatch.setattr(stripes, "_BATCH_PIXELS", chunk_pixels)
    rd = rendered("boxes")
    frames = np.stack([rd.image(p, seed=s) for s, p in enumerate((60, 120, 400))])
    bg = rd.background()
    for background in (None, bg, np.stack([bg] * 3)):
        batch = extract_stripe_batch(frames, "steger", background=background)
        W = frames.shape[2]
        assert batch.position_px.shape == (3, W) and batch.noise.shape == (3,)
        for f in range(3):
            one = extract_stripe(frames[f], "steger", background=None if background is None else bg)
            np.testing.assert_array_equal(batch.valid[f], one.valid)
            np.testing.assert_allclose(batch.position_px[f][one.valid], one.position_px[one.valid], atol=1e-9)
            np.testing.assert_allclose(batch.noise[f], one.noise)
            fc = batch.candidates.frame == f
            np.testing.assert_array_equal(batch.candidates.profile[fc], one.candidates.profile)
    # axis=1 on the transposed stack.
    t = extract_stripe_batch(frames.transpose(0, 2, 1), "steger", axis=1)
    np.testing.assert_allclose(t.position_px, extract_stripe_batch(frames, "steger").position_px, atol=1e-9)


# ---------------------------------------------------------------------------------- real data
def test_real_laser_line_on_chessboard(real_data):
    from laserkit.images import read_image

    img = read_image(real_data / "laser-plane-real" / "laser" / "image001.png")
    # A red line running down the image over a chessboard: red minus green cancels the board.
    diff = img[:, :, 0].astype(np.float32) - img[:, :, 1].astype(np.float32)
    res = extract_stripe(diff, "steger", axis=1)
    assert res.valid.mean() > 0.95
    # On the vertical board (rows 0-549; below, the line bends onto the floor) the line is
    # straight up to lens distortion: a quadratic fits the centres closely.
    v = np.flatnonzero(res.valid[:550])
    assert v.size > 540
    u = res.position_px[v]
    resid = u - np.polyval(np.polyfit(v, u, 2), v)
    assert np.median(np.abs(resid)) < 0.25
