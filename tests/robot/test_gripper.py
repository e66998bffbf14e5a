import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from laserkit.errors import InputError
from laserkit.robot.gripper import GripperRangeError, ParallelGripper

SQRT3 = math.sqrt(3.0)

# Hand computation with the default (assumed) gripper: D1 = 120, D2 = 60, D3 = 20 mm, beta = 60 deg,
# l = 30 mm, gamma in [20, 160] deg.
#   2 D3 cos(beta) = 2 * 20 * 0.5 = 20, so cos(gamma) = (120 - 20 - L) / 60 = (100 - L) / 60
#   D3 sin(beta)   = 20 * sqrt(3)/2 = 10 sqrt(3)
#   L =  70: cos(gamma) =  0.5 -> gamma =  60 deg, H = 60 sqrt(3)/2 + 10 sqrt(3) + 30 = 40 sqrt(3) + 30 = 99.2820
#   L = 100: cos(gamma) =  0   -> gamma =  90 deg, H = 60 + 10 sqrt(3) + 30 = 107.3205
#   L = 130: cos(gamma) = -0.5 -> gamma = 120 deg, H = 40 sqrt(3) + 30 (sin 120 = sin 60)
#   L_min = 100 - 60 cos(20 deg) = 100 - 56.3816 = 43.6184, L_max = 100 + 56.3816 = 156.3816
HAND = [
    (70.0, 60.0, 40 * SQRT3 + 30),
    (100.0, 90.0, 90 + 10 * SQRT3),
    (130.0, 120.0, 40 * SQRT3 + 30),
]


@pytest.mark.parametrize(("length", "gamma_deg", "height"), HAND)
def test_default_gripper_against_hand_computation(length, gamma_deg, height):
    g = ParallelGripper()
    assert math.degrees(g.gamma_for_length(length)) == pytest.approx(gamma_deg, abs=1e-9)
    assert g.height_for_length(length) == pytest.approx(height, abs=1e-9)


def test_default_range_against_hand_computation():
    lo, hi = ParallelGripper().length_range_mm
    c20 = math.cos(math.radians(20.0))
    assert lo == pytest.approx(100 - 60 * c20, abs=1e-12)
    assert hi == pytest.approx(100 + 60 * c20, abs=1e-12)
    assert (round(lo, 4), round(hi, 4)) == (43.6184, 156.3816)


def test_range_from_cos_bound_when_limits_are_open():
    # D1 = 80, D2 = 40, D3 = 10, beta = 90 deg (cos = 0), l = 5, gamma in [0, pi]:
    #   |cos(gamma)| <= 1 gives L in [80 - 40, 80 + 40] = [40, 120]
    #   L = 60: cos(gamma) = (80 - 60) / 40 = 0.5 -> 60 deg, H = 40 sqrt(3)/2 + 10 * 1 + 5 = 20 sqrt(3) + 15
    g = ParallelGripper(80.0, 40.0, 10.0, math.pi / 2, 5.0, 0.0, math.pi)
    assert g.length_range_mm == pytest.approx((40.0, 120.0), abs=1e-12)
    assert math.degrees(g.gamma_for_length(60.0)) == pytest.approx(60.0, abs=1e-9)
    assert g.height_for_length(60.0) == pytest.approx(20 * SQRT3 + 15, abs=1e-9)
    # the ends of the range are graspable: gamma = 0 and pi
    assert g.gamma_for_length(40.0) == pytest.approx(0.0, abs=1e-6)
    assert g.gamma_for_length(120.0) == pytest.approx(math.pi, abs=1e-6)


def test_vectorised_shapes():
    g = ParallelGripper()
    lengths = np.array([70.0, 100.0, 130.0])
    gam = g.gamma_for_length(lengths)
    h = g.height_for_length(lengths)
    assert gam.shape == (3,) and h.shape == (3,)
    np.testing.assert_allclose(np.degrees(gam), [60.0, 90.0, 120.0], atol=1e-9)
    np.testing.assert_allclose(h, [row[2] for row in HAND], atol=1e-9)
    assert isinstance(g.gamma_for_length(70.0), float)
    np.testing.assert_array_equal(g.can_grip([10.0, 70.0, 200.0, np.nan]), [False, True, False, False])
    assert g.can_grip(70.0) is True


@pytest.mark.parametrize(("length", "match"), [(200.0, "too long"), (20.0, "too short"), (156.5, "too long")])
def test_pieces_outside_the_range_are_rejected(length, match):
    g = ParallelGripper()
    with pytest.raises(GripperRangeError, match=match) as info:
        g.gamma_for_length(length)
    assert info.value.length_mm == length
    assert info.value.range_mm == pytest.approx(g.length_range_mm)
    with pytest.raises(GripperRangeError, match="43.62 to 156.38 mm"):
        g.height_for_length(length)
    assert isinstance(info.value, InputError)


def test_one_bad_length_in_an_array_is_named():
    with pytest.raises(GripperRangeError, match="170.00 mm is too long"):
        ParallelGripper().height_for_length([70.0, 170.0, 80.0])


@pytest.mark.parametrize("bad", [math.nan, math.inf, -5.0, 0.0])
def test_non_physical_lengths(bad):
    with pytest.raises(InputError, match="finite and > 0"):
        ParallelGripper().gamma_for_length(bad)


def test_bad_shapes_and_types():
    g = ParallelGripper()
    with pytest.raises(InputError, match=r"shape \(N,\)"):
        g.gamma_for_length(np.ones((2, 2)) * 70)
    with pytest.raises(InputError, match="expected a number"):
        g.gamma_for_length("long")


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"d2_mm": 0.0}, "D2 > 0"),
        ({"d1_mm": -1.0}, "D1 > 0"),
        ({"beta_rad": 4.0}, "beta_rad"),
        ({"gamma_min_rad": 1.0, "gamma_max_rad": 0.5}, "gamma_min_rad < gamma_max_rad"),
        ({"gamma_max_rad": 3.5}, "<= pi"),
        ({"l_mm": math.nan}, "not finite"),
        ({"d1_mm": "x"}, "expected a number"),
        ({"d1_mm": 10.0, "d2_mm": 20.0, "d3_mm": 0.0, "gamma_max_rad": 0.5}, "no positive piece length"),
    ],
)
def test_invalid_geometry(kwargs, match):
    with pytest.raises(InputError, match=match):
        ParallelGripper(**kwargs)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(st.floats(min_value=0.0, max_value=1.0))
def test_length_gamma_round_trip(u):
    g = ParallelGripper()
    lo, hi = g.length_range_mm
    L = lo + u * (hi - lo)
    gamma = g.gamma_for_length(L)
    assert g.gamma_min_rad - 1e-12 <= gamma <= g.gamma_max_rad + 1e-12
    assert g.length_for_gamma(gamma) == pytest.approx(L, abs=1e-9)
    # the published height formula, independently
    assert g.height_for_length(L) == pytest.approx(60 * math.sin(gamma) + 10 * SQRT3 + 30, abs=1e-9)
