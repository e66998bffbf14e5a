"""Fast stripe profiles and the triangulation table."""

import numpy as np
import pytest

from laserkit.errors import InputError
from laserkit.scan.profiles import SheetLUT, _argmax_rows, extract_profiles, relative_peak, row_band
from laserkit.sim.conveyor import ConveyorRig
from laserkit.triangulation.sheet import triangulate_pixels


def stripes(v_true, H=120, sigma=1.1, peak=150.0, bg=12.0, noise=1.0, seed=0):
    """Frames (F, H, W) with one Gaussian stripe per column at rows v_true (F, W), pixel-integrated."""
    from scipy.special import erf

    F, W = v_true.shape
    rows = np.arange(H)[None, :, None]
    edges_hi = (rows + 0.5 - v_true[:, None, :]) / (np.sqrt(2) * sigma)
    edges_lo = (rows - 0.5 - v_true[:, None, :]) / (np.sqrt(2) * sigma)
    prof = 0.5 * (erf(edges_hi) - erf(edges_lo)) * np.sqrt(2 * np.pi) * sigma
    img = bg + peak * prof + np.random.default_rng(seed).normal(0, noise, (F, H, W))
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


def test_fast_profiles_are_subpixel_accurate():
    rng = np.random.default_rng(1)
    v = 40 + rng.uniform(0, 30, (6, 200))
    frames = stripes(v)
    pr = extract_profiles(frames)
    assert pr.valid.mean() > 0.99
    err = pr.v_px[pr.valid] - v[pr.valid]
    assert np.sqrt(np.mean(err**2)) < 0.03
    assert 40 < np.nanmedian(pr.peak) < 160
    # A band of rows gives full-frame rows.
    pb = extract_profiles(frames, rows=(30, 80))
    np.testing.assert_allclose(pb.v_px[pb.valid], pr.v_px[pb.valid], atol=1e-9)


def test_saturated_stripes_are_centred_from_their_flanks():
    rng = np.random.default_rng(2)
    v = 50 + rng.uniform(0, 1, (4, 300))
    frames = stripes(v, peak=900.0, sigma=1.3, noise=0.5)
    assert (frames == 255).any()
    pr = extract_profiles(frames)
    err = pr.v_px[pr.valid] - v[pr.valid]
    assert pr.valid.mean() > 0.99 and np.sqrt(np.mean(err**2)) < 0.08


def test_no_stripe_is_not_a_stripe():
    frames = np.random.default_rng(0).normal(20, 1.5, (3, 100, 50)).clip(0, 255).astype(np.uint8)
    pr = extract_profiles(frames)
    assert pr.valid.mean() < 0.01
    assert np.isnan(pr.v_px[~pr.valid]).all() and np.isnan(pr.peak[~pr.valid]).all()


def test_packed_argmax_equals_argmax():
    a = np.random.default_rng(3).integers(0, 256, (3, 200, 77), dtype=np.uint8)
    m, val = _argmax_rows(a)
    np.testing.assert_array_equal(m, np.argmax(a, axis=1))
    np.testing.assert_array_equal(val, a.max(axis=1))
    b = a.astype(np.uint16) * 200
    np.testing.assert_array_equal(_argmax_rows(b)[0], np.argmax(b, axis=1))


def test_profile_errors():
    with pytest.raises(InputError, match=r"\(F, H, W\)"):
        extract_profiles(np.zeros((2, 3, 4, 5), np.uint8))
    with pytest.raises(InputError, match="rows"):
        extract_profiles(np.zeros((2, 100, 10), np.uint8), rows=(50, 40))
    with pytest.raises(InputError, match="method"):
        extract_profiles(np.zeros((2, 100, 10), np.uint8), method="magic")


@pytest.fixture(scope="module")
def rig():
    return ConveyorRig.design(120.0)


def test_lut_matches_exact_triangulation(rig):
    rows = rig.band_rows(40.0)
    lut = SheetLUT(rig.camera, rig.sheet_plane_cam, rig.camera_from_belt, rows)
    rng = np.random.default_rng(4)
    v = rng.uniform(rows[0], rows[1] - 1, (3, rig.camera.width))
    got = lut.points(v)
    u = np.broadcast_to(np.arange(rig.camera.width), v.shape)
    exact, ok = triangulate_pixels(np.column_stack([u.ravel(), v.ravel()]), rig.camera, rig.sheet_plane_cam)
    exact_belt = rig.camera_from_belt.inverse().apply(exact[ok])
    np.testing.assert_allclose(got.reshape(-1, 3)[ok], exact_belt, atol=2e-3)
    # On the sheet y = 0 (the scene's laser plane) exactly.
    assert np.nanmax(np.abs(got[..., 1])) < 1e-9
    outside = lut.points(np.full((1, rig.camera.width), float(rows[1] + 5)))
    assert np.isnan(outside).all()
    lo0, hi0 = lut.x_range_mm(0.0)
    lo40, hi40 = lut.x_range_mm(40.0)
    assert lo0 < -80 and hi0 > 80 and lo0 < lo40 < hi40 < hi0   # the view narrows toward the camera
    assert np.isnan(lut.x_range_mm(500.0)[0])
    sp = lut.column_spacing_mm(0.0)
    assert 0.25 < np.nanmin(sp) and np.nanmax(sp) < 0.31


def test_sheet_outside_the_view_is_an_input_error(rig):
    from laserkit.geometry import Plane

    behind = Plane([0.0, 0.0, -1.0], 100.0)   # the plane z = -100: behind the camera
    with pytest.raises(InputError, match="does not cross the camera's view"):
        SheetLUT(rig.camera, behind, rig.camera_from_belt, source="s.yaml")
    with pytest.raises(InputError, match="s.yaml"):
        row_band(rig.camera, behind, rig.camera_from_belt, (-5, 50), source="s.yaml")
    # A plane in view that never reaches the belt's heights.
    far = Plane(rig.sheet_plane_cam.normal, rig.sheet_plane_cam.distance_mm + 500.0)
    with pytest.raises(InputError, match="does not cross the belt"):
        row_band(rig.camera, far, rig.camera_from_belt, (-5, 50))


def test_relative_peak_flags_partial_points():
    z = np.zeros((20, 10))
    z[10:] = 20.0
    pk = np.full((20, 10), 100.0)
    pk[10] = 40.0   # the first frame on the top: the sheet only half on it
    rel = relative_peak(z, pk)
    assert rel[10].max() < 0.5 and rel[12].min() > 0.9 and rel[5].min() > 0.99
    z[3, 3] = np.nan
    assert np.isnan(relative_peak(z, pk)[3, 3])
