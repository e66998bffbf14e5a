import math

import numpy as np
import pytest

from laserkit.errors import EstimationError, InputError
from laserkit.robot.arm import published_arm
from laserkit.robot.dh import DHChain, DHJoint, chain_from_rows, dh_matrix
from laserkit.robot.pointing import (
    REASONS,
    Beam,
    UnreachableError,
    beam_in_base,
    beam_miss,
    point_beam,
    supports_analytic,
)

D = math.radians
ARM = published_arm()


def rot_y(a):
    m = np.eye(4)
    m[:3, :3] = [[math.cos(a), 0, math.sin(a)], [0, 1, 0], [-math.sin(a), 0, math.cos(a)]]
    return m


def random_targets(chain, beam, rng, n, r_min=20.0, r_max=900.0):
    """Postures uniform within the limits and a target on each beam, r_min..r_max mm in front."""
    lo, hi = chain.lower_rad, chain.upper_rad
    q = lo + rng.random((n, chain.n_joints)) * (hi - lo)
    o, d = beam_in_base(chain, q, beam)
    return q, o + rng.uniform(r_min, r_max, (n, 1)) * d


def margin(chain, q):
    lo, hi = chain.lower_rad, chain.upper_rad
    return float(np.min(np.minimum(q - lo, hi - q) / (hi - lo)))


def assert_points_at(chain, beam, sol, p, tol=1e-6):
    miss, t = beam_miss(chain, sol.joints_rad, p, beam)
    assert miss < tol and sol.residual_mm < tol
    assert t > 0 and sol.range_mm == pytest.approx(float(t))  # toward the target, not away
    assert chain.within_limits(sol.joints_rad)


# ---------------------------------------------------------------- published arm, analytic
def test_round_trip_over_workspace_all_policies(rng):
    q_true, P = random_targets(ARM.chain, ARM.beam, rng, 100)
    worst = 0.0
    for qt, p in zip(q_true, P, strict=True):
        # the generating posture is a solution: "fixed" at its shoulder angle (ties between the
        # two yaw branches broken by the current posture) and "nearest" to it find exactly it
        fixed = ARM.aim(p, free_value_rad=qt[1], current_rad=qt)
        near = ARM.aim(p, current_rad=qt)
        best = ARM.aim(p)
        for sol in (fixed, near, best):
            assert sol.method == "analytic"
            assert_points_at(ARM.chain, ARM.beam, sol, p)
            worst = max(worst, sol.residual_mm)
        np.testing.assert_allclose(fixed.joints_rad, qt, atol=1e-9)
        np.testing.assert_allclose(near.joints_rad, qt, atol=1e-6)
        assert margin(ARM.chain, best.joints_rad) >= margin(ARM.chain, qt) - 1e-12
    assert worst < 1e-9


def test_cartesian_grid_is_reached_or_refused_with_a_reason():
    xs = np.arange(-600, 601, 300.0)
    zs = np.arange(-300, 601, 225.0)
    reached, reasons = 0, set()
    for x in xs:
        for y in xs:
            for z in zs:
                p = np.array([x, y, z])
                try:
                    sol = ARM.aim(p)
                except UnreachableError as exc:
                    assert exc.reason in REASONS
                    reasons.add(exc.reason)
                    continue
                assert_points_at(ARM.chain, ARM.beam, sol, p)
                reached += 1
    assert reached >= 0.9 * xs.size**2 * zs.size


def test_published_solution_in_closed_form():
    # theta0 = atan2(Py, Px), theta2 = -atan2(Pz - 100 - 100 cos t1, r - 50 - 100 sin t1) - t1
    p = np.array([250.0, 120.0, 60.0])
    t1 = D(25)
    sol = ARM.aim(p, free_value_rad=t1)
    r = math.hypot(p[0], p[1])
    t2 = -math.atan2(p[2] - 100 - 100 * math.cos(t1), r - 50 - 100 * math.sin(t1)) - t1
    np.testing.assert_allclose(sol.joints_rad, [math.atan2(p[1], p[0]), t1, t2], atol=1e-12)


def printed_equation(p, t1):
    """The equation as printed: theta0 = atan(Py/Px), theta2 = -atan((Pz-100-100cos t1)/(r-50-100 sin t1))."""
    r = math.hypot(p[0], p[1])
    return np.array([math.atan(p[1] / p[0]), t1,
                     -math.atan((p[2] - 100 - 100 * math.cos(t1)) / (r - 50 - 100 * math.sin(t1)))])


def test_printed_equation_differs_by_theta1_and_quadrant():
    p = np.array([300.0, 0.0, 150.0])
    # theta1 = 0: the printed form is right
    assert ARM.residual_mm(printed_equation(p, 0.0), p) < 1e-9
    # theta1 = 30 deg: it misses by 101.7 mm (docs/kinematics.md), ours by nothing
    q_printed = printed_equation(p, D(30))
    q_ours = ARM.aim(p, free_value_rad=D(30)).joints_rad
    assert math.degrees(q_printed[2] - q_ours[2]) == pytest.approx(30.0, abs=1e-9)
    assert ARM.residual_mm(q_printed, p) == pytest.approx(101.66, abs=0.01)
    assert ARM.residual_mm(q_ours, p) < 1e-9
    # behind the robot (Px < 0), atan(Py/Px) turns the arm to the front: it aims at the target's
    # mirror image through the yaw axis
    back = np.array([-300.0, -100.0, 150.0])
    mirror = np.array([300.0, 100.0, 150.0])
    assert ARM.residual_mm(printed_equation(back, 0.0), mirror) < 1e-9
    assert ARM.residual_mm(printed_equation(back, 0.0), back) > 100.0


def test_policies_are_optimal_over_the_free_joint():
    p = np.array([350.0, -80.0, 120.0])
    current = np.radians([-10.0, 40.0, -30.0])
    family = []
    for t1 in np.radians(np.linspace(-90, 90, 181)):
        try:
            family.append(ARM.aim(p, free_value_rad=t1).joints_rad)
        except UnreachableError:
            pass
    assert len(family) > 100
    best_near = ARM.aim(p, current_rad=current).joints_rad
    assert all(np.sum((best_near - current) ** 2) <= np.sum((q - current) ** 2) + 1e-12 for q in family)
    best_margin = ARM.aim(p).joints_rad
    assert all(margin(ARM.chain, best_margin) >= margin(ARM.chain, q) - 1e-12 for q in family)
    fixed = ARM.aim(p, free_value_rad=D(12.5))
    assert fixed.joints_deg[1] == pytest.approx(12.5)


def test_target_on_the_yaw_axis_keeps_the_current_yaw():
    p = np.array([0.0, 0.0, 600.0])
    sol = ARM.aim(p, current_rad=np.radians([33.0, 10.0, -40.0]))
    assert sol.joints_deg[0] == pytest.approx(33.0)
    assert_points_at(ARM.chain, ARM.beam, sol, p)
    assert ARM.aim(p).joints_deg[0] == pytest.approx(0.0)  # middle of the yaw range


def test_numeric_agrees_with_analytic():
    p = np.array([300.0, 50.0, 150.0])
    current = np.radians([0.0, 20.0, -10.0])
    for kw in ({"free_value_rad": D(30)}, {"current_rad": current}, {}):
        a = ARM.aim(p, **kw)
        n = ARM.aim(p, method="numeric", **kw)
        assert n.method == "numeric"
        assert_points_at(ARM.chain, ARM.beam, n, p)
        np.testing.assert_allclose(n.joints_rad, a.joints_rad, atol=D(1e-5))


# ---------------------------------------------------------------- unreachable targets
def test_too_close_inside_the_arm():
    # theta1 = -30 deg puts the elbow at (0, 0, 186.6): a target 8 mm from it lies between the
    # elbow and the laser aperture 68 mm further on, whichever way the arm turns
    with pytest.raises(UnreachableError, match="inside the arm") as exc:
        ARM.aim([5.0, 0.0, 180.0], free_value_rad=D(-30))
    assert exc.value.reason == "too_close"
    assert isinstance(exc.value, EstimationError)
    with pytest.raises(UnreachableError) as exc:
        ARM.aim([5.0, 0.0, 180.0], free_value_rad=D(-30), method="numeric", n_starts=3)
    assert exc.value.reason == "too_close"


def test_behind_the_beam_origin():
    # the arm's own base: pointing down at it needs the elbow beyond +60 deg; within the limits the
    # beam line passes through it only pointing away
    with pytest.raises(UnreachableError, match=r"theta2 = 71\.57 deg outside") as exc:
        ARM.aim([0.0, 0.0, 50.0])
    assert exc.value.reason == "behind_beam"


def test_outside_the_joint_limits():
    stiff = published_arm(limits_deg=[(-150, 150), (-10, 10), (-30, 30)])
    with pytest.raises(UnreachableError, match=r"theta2 = .* outside \[-30\.00 deg, 30\.00 deg\]") as exc:
        stiff.aim([100.0, 0.0, -500.0])
    assert exc.value.reason == "joint_limits"
    yaw = published_arm(limits_deg=[(-45, 45), (-90, 90), (-150, 60)])
    with pytest.raises(UnreachableError, match="theta0") as exc:
        yaw.aim([0.0, 400.0, 100.0])  # 90 deg to the side, beyond the +-45 deg yaw
    assert exc.value.reason == "joint_limits"


def test_out_of_reach_numeric():
    # two joints about the same vertical axis, beam horizontal at 50 mm height: it sweeps a plane,
    # so a target at 200 mm height is on no beam line
    chain = DHChain((DHJoint(0, 0, 0), DHJoint(0, 0, 0)), "modified",
                    tool=dh_matrix(0, 0, 0, 50) @ rot_y(D(90)))
    with pytest.raises(UnreachableError, match="no posture") as exc:
        point_beam(chain, [300.0, 0.0, 200.0], n_starts=2)
    assert exc.value.reason == "out_of_reach"
    sol = point_beam(chain, [300.0, 100.0, 50.0], n_starts=2)
    assert_points_at(chain, Beam(), sol, np.array([300.0, 100.0, 50.0]))


# ---------------------------------------------------------------- other chains, numeric
def pan_tilt():
    """Standard-DH pan-tilt: pan about z (80 mm up), tilt about a horizontal axis, laser 30 mm out
    along link 2's x axis (tool z = link x)."""
    return chain_from_rows([(90, 0, 80), (0, 30, 0)], convention="standard",
                           limits_deg=[(-170, 170), (-80, 80)], tool=rot_y(D(90)))


def test_numeric_pan_tilt_round_trip(rng):
    chain = pan_tilt()
    assert not supports_analytic(chain)
    _, P = random_targets(chain, Beam(), rng, 6, r_min=100.0)
    for p in P:
        sol = point_beam(chain, p, n_starts=4)
        assert sol.method == "numeric"
        assert_points_at(chain, Beam(), sol, p)


def four_dof():
    """The published arm with a wrist pitch joint (30 mm) before the laser."""
    return chain_from_rows([(0, 0, 100), (-90, 50, 0), (0, 100, 0), (0, 68, 0)], offsets_deg=[0, -90, 180, 90],
                           limits_deg=[(-150, 150), (-90, 90), (-150, 60), (-90, 90)],
                           tool=dh_matrix(D(90), 30, 0, 0))


def test_numeric_four_dof_policies(rng):
    chain = four_dof()
    assert not supports_analytic(chain)
    q_true, P = random_targets(chain, Beam(), rng, 2, r_min=150.0)
    for qt, p in zip(q_true, P, strict=True):
        near = point_beam(chain, p, policy="nearest", current_rad=qt, n_starts=3)
        assert_points_at(chain, Beam(), near, p)
        np.testing.assert_allclose(near.joints_rad, qt, atol=1e-6)  # the generating posture is the nearest
        best = point_beam(chain, p, policy="max_margin", n_starts=3)
        assert_points_at(chain, Beam(), best, p)
        assert margin(chain, best.joints_rad) >= margin(chain, qt) - 1e-9
        fixed = point_beam(chain, p, policy="fixed", free_joint=3, free_value_rad=qt[3], n_starts=3)
        assert_points_at(chain, Beam(), fixed, p)
        assert fixed.joints_rad[3] == qt[3]


def test_analytic_handles_offsets_directions_and_an_offset_beam(rng):
    # other lengths, alpha_1 = +90 deg, reversed joints, a beam leaving the tool off-axis but in the
    # arm's plane (tool x-z plane): still the published structure
    joints = (DHJoint(0, 0, 80, D(10), -1, D(-160), D(160), "yaw"),
              DHJoint(D(90), 40, 0, D(-90), -1, D(-80), D(80), "shoulder"),
              DHJoint(0, 120, 0, D(180), 1, D(-150), D(70), "elbow"))
    chain = DHChain(joints, "modified", dh_matrix(D(90), 0, 0, 50))
    beam = Beam([12.0, 0.0, 5.0], [0.25, 0.0, 1.0])
    assert supports_analytic(chain, beam)
    assert not supports_analytic(chain, Beam([0.0, 3.0, 0.0]))  # off the plane
    q_true, P = random_targets(chain, beam, rng, 30)
    for qt, p in zip(q_true, P, strict=True):
        sol = point_beam(chain, p, beam, policy="fixed", free_joint=1, free_value_rad=qt[1])
        assert sol.method == "analytic"
        assert_points_at(chain, beam, sol, p, tol=1e-9)
        assert_points_at(chain, beam, point_beam(chain, p, beam), p, tol=1e-9)
    p = P[0]
    a = point_beam(chain, p, beam, policy="fixed", free_joint=1, free_value_rad=q_true[0, 1])
    n = point_beam(chain, p, beam, policy="fixed", free_joint=1, free_value_rad=q_true[0, 1], method="numeric")
    np.testing.assert_allclose(n.joints_rad, a.joints_rad, atol=1e-7)


# ---------------------------------------------------------------- inputs
def test_input_errors():
    p = [300.0, 0.0, 100.0]
    with pytest.raises(InputError, match="policy"):
        ARM.aim(p, policy="closest")
    with pytest.raises(InputError, match="needs current_rad"):
        point_beam(ARM.chain, p, policy="nearest")
    with pytest.raises(InputError, match="needs free_joint"):
        point_beam(ARM.chain, p, policy="fixed")
    with pytest.raises(InputError, match=r"theta1: 95\.00 deg is outside its limits"):
        ARM.aim(p, free_value_rad=D(95))
    with pytest.raises(InputError, match="published arm's structure"):
        point_beam(pan_tilt(), p, method="analytic")
    with pytest.raises(InputError, match=r"target_base_mm"):
        ARM.aim([1.0, 2.0])
    with pytest.raises(InputError, match="NaN"):
        ARM.aim([1.0, float("nan"), 2.0])
    with pytest.raises(InputError, match=r"current_rad: expected shape \(3,\)"):
        ARM.aim(p, current_rad=[0.0, 0.0])
    with pytest.raises(InputError, match="zero vector"):
        Beam(direction=[0.0, 0.0, 0.0])
    with pytest.raises(InputError, match="min_range_mm"):
        ARM.aim(p, min_range_mm=-1.0)


def test_min_range_and_beam_helpers():
    q = np.zeros(3)
    o, d = beam_in_base(ARM.chain, q, ARM.beam)
    np.testing.assert_allclose(o, [118.0, 0.0, 200.0], atol=1e-12)
    np.testing.assert_allclose(d, [1.0, 0.0, 0.0], atol=1e-12)
    miss, t = beam_miss(ARM.chain, np.zeros((2, 3)), [[218.0, 3.0, 204.0], [18.0, 0.0, 200.0]], ARM.beam)
    np.testing.assert_allclose(miss, [5.0, 0.0], atol=1e-12)
    np.testing.assert_allclose(t, [100.0, -100.0], atol=1e-12)
    assert np.allclose(Beam(direction=[0, 0, 2]).direction, [0, 0, 1])
    # a target 100 mm in front of the aperture is refused when 150 mm are required
    target = [218.0, 0.0, 200.0]
    assert ARM.aim(target, free_value_rad=0.0).range_mm == pytest.approx(100.0)
    with pytest.raises(UnreachableError):
        ARM.aim(target, free_value_rad=0.0, min_range_mm=150.0)
