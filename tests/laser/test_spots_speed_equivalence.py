"""The colour-excess detector's binned pre-screen (large uint8 frames) against the detection rule
written out at full resolution, and against the synthetic spots' true positions.

The reference below is independent of the detector's code: the colour excess, its 3x3 box sums,
the thresholds and the per-component maxima are computed with numpy over the whole frame; only
OpenCV's area resize (the 4x any-pooling) and its labelling, whose order the detector's candidate
list follows, are shared.
"""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from laserkit.laser import excess_search
from laserkit.laser.colour import LASER_RGB, _LazyExcess
from laserkit.laser.spot_noise import _noise_models
from laserkit.laser.spots import SpotParams, detect_spots

GAIN = 10000.0 / 255.0  # electrons per DN of the simulated sensor
CH = {"red": 0, "green": 1}
COLORS = ("green", "red")


# ---------------------------------------------------------------------------------- frames
def render(shape, background, spot_list, seed, blur_px=0.7, read_dn=0.2):
    """uint8 RGB frame: ``background`` (H, W) grey level in DN blurred like a lens, Gaussian spots
    ``(u, v, amplitude_dn, sigma_px, colour)`` (amplitude of the main channel, before clipping),
    photon and read noise, quantised and clipped."""
    H, W = shape
    sig = np.repeat(cv2.GaussianBlur(background.astype(np.float32), (0, 0), blur_px)[:, :, None], 3, axis=2)
    for u, v, amp, s, color in spot_list:
        r = int(np.ceil(5 * s)) + 2
        y0, y1, x0, x1 = max(int(v) - r, 0), min(int(v) + r + 1, H), max(int(u) - r, 0), min(int(u) + r + 1, W)
        yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float32)
        g = np.exp(-((xx - u) ** 2 + (yy - v) ** 2) / (2 * s * s))
        sig[y0:y1, x0:x1] += amp * g[:, :, None] * np.asarray(LASER_RGB[color], np.float32)
    rng = np.random.default_rng(seed)
    sig += np.sqrt(sig / np.float32(GAIN) + np.float32(read_dn**2)) * rng.standard_normal(sig.shape, np.float32)
    return np.clip(np.rint(sig), 0, 255).astype(np.uint8)


def textured(shape, level=84.0, shading=12.0):
    """A grey wall with smooth shading and a fine grey texture (it cancels in the colour excess)."""
    H, W = shape
    yy, xx = np.mgrid[0:H, 0:W].astype(np.float32)
    rng = np.random.default_rng(1)
    fine = cv2.resize(rng.normal(0, 3, (H // 8, W // 8)).astype(np.float32), (W, H), interpolation=cv2.INTER_CUBIC)
    return level + shading * np.sin(xx / 310.0) * np.cos(yy / 260.0) + fine


def chessboard(shape, square_px=96, dark=30.0, light=190.0):
    H, W = shape
    yy, xx = np.mgrid[0:H, 0:W]
    return np.where(((yy // square_px) + (xx // square_px)) % 2 == 0, dark, light).astype(np.float32)


# Spots of both colours and several sizes: bright, moderate, faint (a little above the
# detection threshold, about 8-10 DN peak for 1 px radius), one saturated, a red and a green one
# 3 px apart, and some at the image's edges and corners.
SPOTS = [
    (300.4, 250.7, 120.0, 1.2, "green"), (820.1, 260.3, 60.0, 1.0, "red"), (1400.6, 300.2, 25.0, 1.6, "green"),
    (2100.3, 330.8, 14.0, 1.0, "red"), (500.2, 900.9, 11.0, 1.0, "green"), (1000.7, 950.4, 10.5, 1.3, "red"),
    (1600.5, 1000.1, 9.5, 1.5, "green"), (2300.9, 980.6, 12.0, 1.1, "red"), (700.3, 1500.5, 900.0, 1.5, "green"),
    (1300.3, 1500.6, 150.0, 1.2, "green"), (1302.9, 1502.1, 150.0, 1.2, "red"), (1900.5, 1600.4, 40.0, 2.5, "red"),
    (2.4, 700.3, 80.0, 1.2, "green"), (2589.6, 1200.2, 80.0, 1.2, "red"), (1500.2, 1.3, 80.0, 1.2, "red"),
    (900.7, 1942.4, 80.0, 1.2, "green"), (1.1, 1.6, 80.0, 1.0, "red"), (2590.2, 1942.1, 80.0, 1.0, "green"),
]
SHAPE = (1944, 2592)


@pytest.fixture(scope="module")
def frames():
    """A flat wall (one noise level: the darkest-level threshold everywhere), a shaded one
    (photon noise growing with brightness and no read noise: every pixel against its own
    brightness's noise), the same with read noise (a darkest-level threshold high enough for
    few pixels to pass it: back to one threshold), a chessboard, and noise alone."""
    return {
        "flat": render(SHAPE, textured(SHAPE, shading=2.0), SPOTS, seed=2),
        "shaded": render(SHAPE, textured(SHAPE), SPOTS, seed=3),
        "shaded_read_noise": render(SHAPE, textured(SHAPE), SPOTS, seed=7, read_dn=2.5),
        "chessboard": render(SHAPE, chessboard(SHAPE), SPOTS, seed=4),
        "noise_only": render(SHAPE, np.full(SHAPE, 84.0, np.float32), [], seed=5),
    }


BRANCH = {"flat": "dark", "shaded": "bright", "shaded_read_noise": "dark", "chessboard": "bright"}


# ---------------------------------------------------------------------------------- reference
def box3(a):
    """3x3 sums, the border reflected without repeating the edge (OpenCV's default border)."""
    p = np.pad(a, 1, mode="reflect")
    H, W = a.shape
    return sum(p[i:i + H, j:j + W] for i in range(3) for j in range(3))


def reference_dmap(img, c):
    """3x3 box sums of the colour excess C - (O1 + O2) / 2, the half rounded to even (as
    OpenCV rounds it in the detector)."""
    f = img.astype(np.int32)
    o = [k for k in range(3) if k != CH[c]]
    s = f[:, :, o[0]] + f[:, :, o[1]]
    return box3(f[:, :, CH[c]] - (s // 2 + ((s & 3) == 3)))


def reference_candidates(img, colors, noise_model, params):
    """The excess detector's candidate rule over the whole frame at full resolution."""
    H, W = img.shape[:2]
    k3 = 3.0 * params.threshold_sigma
    pool = 4 if H * W > 1_000_000 else 1
    grey = np.rint(img.astype(np.int32).sum(axis=2) / 3.0)
    out = []
    for c in colors:
        d3 = reference_dmap(img, c)
        nm = noise_model[c]
        t0 = max(k3 * float(nm.sigma(0.0)), 3.0 * params.min_peak_dn)
        above = d3 > t0
        if nm.b > 0 and above.sum() > 1e-3 * H * W:
            bright = box3(grey) / 9.0
            above = d3 > np.maximum(k3 * np.sqrt(np.maximum(nm.a + nm.b * bright, 0.09)), 3.0 * params.min_peak_dn)
        mask = above.astype(np.uint8) * 255
        small = cv2.resize(mask, (W // pool, H // pool), interpolation=cv2.INTER_AREA) if pool > 1 else mask
        n, labels = cv2.connectedComponents((small > 0).astype(np.uint8), connectivity=8)
        for k in range(1, n):
            ys, xs = np.nonzero(labels == k)
            y0, y1 = ys.min() * pool, min((ys.max() + 2) * pool, H)
            x0, x1 = xs.min() * pool, min((xs.max() + 2) * pool, W)
            block = np.where(above[y0:y1, x0:x1], d3[y0:y1, x0:x1], np.iinfo(np.int32).min)
            j, i = np.unravel_index(np.argmax(block), block.shape)
            v, u = y0 + j, x0 + i
            b_loc = img[max(v - 1, 0):v + 2, max(u - 1, 0):u + 2].astype(np.float64).mean()
            if d3[v, u] > k3 * float(nm.sigma(b_loc)):
                out.append((c, int(v), int(u), int(d3[v, u]), t0))
    return out


def detector_candidates(img, colors=COLORS, params=None):
    params = params or SpotParams()
    nm = _noise_models(img, colors)
    got = excess_search._excess_candidates(img, colors, {c: _LazyExcess(img, c) for c in colors}, nm, params)
    return [(c, int(v), int(u)) for c, v, u in got], nm


# ---------------------------------------------------------------------------------- tests
@pytest.mark.parametrize("name", list(BRANCH))
def test_binned_prescreen_finds_the_full_resolution_candidates(frames, name, monkeypatch):
    img = frames[name]
    # Both colours take the binned path, not the whole-frame fallback.
    calls = []
    monkeypatch.setattr(excess_search, "_fullres_peaks", lambda *a, **k: calls.append(a) or [])
    got, nm = detector_candidates(img)
    monkeypatch.undo()
    assert not calls
    ref = reference_candidates(img, COLORS, nm, SpotParams())
    assert got == [r[:3] for r in ref]  # same peaks, same order
    assert len(got) >= 15
    # The frame exercises the branch it is meant to.
    H, W = img.shape[:2]
    for c in COLORS:
        t0 = max(18.0 * float(nm[c].sigma(0.0)), 9.0)
        bright = nm[c].b > 0 and (reference_dmap(img, c) > t0).sum() > 1e-3 * H * W
        assert bright == (BRANCH[name] == "bright"), c
    assert (nm["green"].b > 0) == (name != "flat")


def test_near_threshold_noise_maxima(frames):
    """Pure noise and a low threshold: many maxima just above it. The pre-screen does not see all
    of them (a 4x4 window holds 7 pixels' noise besides the 3x3's), but what it reports is the
    full-resolution rule's, in its order."""
    img = frames["noise_only"]
    params = SpotParams(threshold_sigma=4.5)
    got, nm = detector_candidates(img, params=params)
    ref = reference_candidates(img, COLORS, nm, params)
    assert len(ref) > 20
    ref3 = [r[:3] for r in ref]
    assert set(got) <= set(ref3)
    assert got == [r for r in ref3 if r in set(got)]
    # Maxima clearly above the threshold are all found; near it, most.
    assert {r[:3] for r in ref if r[3] > 1.25 * r[4]} <= set(got)
    assert len(got) >= 0.5 * len(ref)


@pytest.mark.parametrize("shape", [(480, 640), (1946, 2590)])  # small; sides not multiples of 4
@pytest.mark.parametrize("shading", [2.0, 12.0])
def test_full_resolution_path_matches_the_reference(shape, shading):
    H, W = shape
    sp = [(u * W / 2592, v * H / 1944, a, s, c) for u, v, a, s, c in SPOTS]
    img = render(shape, textured(shape, shading=shading), sp, seed=6)
    got, nm = detector_candidates(img)
    assert got == [r[:3] for r in reference_candidates(img, COLORS, nm, SpotParams())]


@pytest.mark.parametrize("name", list(BRANCH))
def test_detections_equal_the_full_resolution_path_and_the_truth(frames, name, monkeypatch):
    img = frames[name]
    fast = detect_spots(img, COLORS)
    monkeypatch.setattr(excess_search, "_BINNED_MIN_PX", 10**12)
    full = detect_spots(img, COLORS)
    assert fast == full
    # Every spot bright enough to stand well clear of the threshold is found where it is.
    for u, v, amp, _, color in SPOTS:
        if amp < 40 or min(u, v, SHAPE[1] - 1 - u, SHAPE[0] - 1 - v) < 4:
            continue
        best = min(fast.of_color(color), key=lambda q: np.hypot(q.u - u, q.v - v))
        # Within 4 predicted sigmas (a saturated spot's clipped top: 1 px).
        tol = 1.0 if amp > 500 else max(4.0 * best.sigma_px, 0.05)
        assert np.hypot(best.u - u, best.v - v) < tol, (u, v, color, best)


# ---------------------------------------------------------------------------------- noise figures
def reference_noise_model(img, color):
    """The brightness-dependent noise model as a loop over 12 equal-count brightness bins."""
    H, W = img.shape[:2]
    step = max(1, int(np.sqrt(H * W / 30_000)))
    sub = img[::step, ::step].astype(np.float32)
    o = [k for k in range(3) if k != CH[color]]
    e = sub[:, :, CH[color]] - 0.5 * (sub[:, :, o[0]] + sub[:, :, o[1]])
    bright = sub.mean(axis=2)
    d = (e[:, 1:] - e[:, :-1]).ravel() / np.sqrt(2.0)
    bm = 0.5 * (bright[:, 1:] + bright[:, :-1]).ravel()
    xs, vs = [], []
    for chunk in np.array_split(np.argsort(bm, kind="stable"), 12):
        if chunk.size >= 50:
            dd = d[chunk]
            xs.append(float(bm[chunk[chunk.size // 2]]))
            vs.append((float(np.median(np.abs(dd - np.median(dd)))) / 0.6745) ** 2)
    if not xs:
        return 0.09, 0.0
    xs, vs = np.array(xs), np.array(vs)
    if len(xs) >= 3 and np.ptp(xs) > 20.0:
        b, a = np.polyfit(xs, vs, 1)
        b = max(float(b), 0.0)
        a = float(np.median(vs - b * xs))
    else:
        a, b = float(np.median(vs)), 0.0
    return max(a, 0.09), b


def reference_noise_sigma(img, color):
    H, W = img.shape[:2]
    step = max(1, int(np.sqrt(H * W / 40_000)))
    sub = img[0:H:step, 0:W:step].astype(np.float32)
    o = [k for k in range(3) if k != CH[color]]
    e = sub[:, :, CH[color]] - 0.5 * (sub[:, :, o[0]] + sub[:, :, o[1]])
    d = (e[:, 1:] - e[:, :-1]).ravel()
    return max(float(np.median(np.abs(d - np.median(d)))) / 0.6745 / np.sqrt(2.0), 0.3)


def test_noise_figures_are_the_per_bin_medians_to_the_bit(frames):
    from laserkit.laser.spot_noise import _noise_sigmas

    rng = np.random.default_rng(0)
    imgs = [frames["shaded"], frames["chessboard"], render((480, 640), textured((480, 640)), [], seed=8)]
    for h, w in ((7, 9), (30, 40), (61, 250), (200, 333)):  # bins of fewer than 50 samples, uneven bins
        level, spread = rng.uniform(20, 200), rng.uniform(0.3, 20)
        imgs.append(np.clip(rng.normal(level, spread, (h, w, 3)), 0, 255).astype(np.uint8))
    imgs.append(rng.integers(0, 65535, (120, 170, 3)).astype(np.uint16))
    imgs.append((rng.random((90, 110, 3)) * 200).astype(np.float32))
    for img in imgs:
        models = _noise_models(img, COLORS)
        for c in COLORS:
            assert (models[c].a, models[c].b) == reference_noise_model(img, c), (img.shape, img.dtype, c)
        if img.dtype == np.uint8:
            assert _noise_sigmas(img, COLORS) == {c: reference_noise_sigma(img, c) for c in COLORS}


# ---------------------------------------------------------------------------------- the pieces
def reference_threshold(img, c, nm, bright, params=None):
    params = params or SpotParams()
    k3 = 3.0 * params.threshold_sigma
    t0 = max(k3 * float(nm.sigma(0.0)), 3.0 * params.min_peak_dn)
    if not bright:
        return t0
    grey = np.rint(img.astype(np.int32).sum(axis=2) / 3.0)
    b = (box3(grey) / 9.0).astype(np.float32)
    return np.maximum(k3 * np.sqrt(np.maximum(nm.a + nm.b * b, 0.09)), 3.0 * params.min_peak_dn)


@pytest.mark.parametrize("bright", [False, True])
def test_cell_counts_at_full_resolution(frames, bright):
    """The vectorised per-cell check against the whole-frame map, on cells all over the frame
    and on every edge and corner (where the 3x3 filters reflect the border)."""
    img = frames["chessboard"]
    H, W = img.shape[:2]
    hc, wc = H // 4, W // 4
    rng = np.random.default_rng(1)
    edge = [(0, x) for x in range(wc)] + [(hc - 1, x) for x in range(wc)]
    edge += [(y, 0) for y in range(hc)] + [(y, wc - 1) for y in range(hc)]
    yx = np.array(edge + [tuple(p) for p in rng.integers(0, [hc, wc], (3000, 2))])
    cells = yx[:, 0] * wc + yx[:, 1]
    nm = _noise_models(img, COLORS)
    for c in COLORS:
        thr = reference_threshold(img, c, nm[c], bright)
        above = reference_dmap(img, c) > thr
        want = above.reshape(hc, 4, wc, 4).sum(axis=(1, 3))[yx[:, 0], yx[:, 1]]
        t0 = reference_threshold(img, c, nm[c], False)
        rule = excess_search._Rule(t0, 18.0, 9.0, nm[c], bright)
        got = excess_search._cells_above(img, c, cells, rule)
        assert np.array_equal(got, want), c
        assert want.sum() > 20  # the frame has pixels above threshold in these cells


def blob_frame():
    """Single hot green pixels, each inside its own 4x4 cell, on a flat grey 1024x1024 frame:
    component A is cells (10, 10), (10, 11), (10, 12) and (11, 10); component B, cell (12, 12),
    lies in the row of cells after A's box but touches none of A's cells, and is brighter; a
    row of 30 cells makes one long component."""
    H = W = 1024
    rng = np.random.default_rng(2)
    img = np.clip(np.rint(84 + rng.normal(0, 1.5, (H, W, 3))), 0, 255).astype(np.uint8)
    hot = {(10, 10): 100, (10, 11): 90, (10, 12): 80, (11, 10): 70, (12, 12): 160}
    hot.update({(100, 50 + k): 40 + 2 * k for k in range(30)})
    for (cy, cx), value in hot.items():
        img[4 * cy + 1, 4 * cx + 2] = (84, 84 + value, 84)
    return img


def test_component_blocks_follow_the_pooled_labels():
    """The block of each component is its bounding box and one cell more below and to the
    right (so a brighter maximum of another component there is taken, as the whole-frame
    path does)."""
    img = blob_frame()
    got, nm = detector_candidates(img, ("green",))
    ref = reference_candidates(img, ("green",), nm, SpotParams())
    assert got == [r[:3] for r in ref]
    # B's maximum is also A's (found in A's block, as in the whole-frame path).
    assert got[0] == got[1] and got[0][1] // 4 == 12 and got[0][2] // 4 == 12


def test_components_are_followed_beyond_the_flagged_cells():
    """Flag one cell of the long component only: the search grows into its other cells and
    finds the component's maximum, with the same box as the whole-frame path."""
    img = blob_frame()
    nm = _noise_models(img, ("green",))
    (want,) = [r[1:3] for r in reference_candidates(img, ("green",), nm, SpotParams()) if r[1] // 4 == 100]
    t0 = reference_threshold(img, "green", nm["green"], False)
    rule = excess_search._Rule(t0, 18.0, 9.0, nm["green"])
    ps = excess_search._Prescreen(img, {"green": excess_search._prescreen_cut(rule)})
    ps.flagged["green"][:] = 0
    ps.flagged["green"][100, 50] = 255
    peaks = excess_search._binned_peaks(img, ps, "green", rule, check_count=False)
    assert [(v, u) for v, u, _ in peaks][-1:] == [want]
    assert len(peaks) == 1
