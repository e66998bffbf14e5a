"""The AX-12A gripper driver against the emulated Dynamixel bus (real dynamixel-sdk, real pty).

Time is a ManualClock shared by the emulator and the driver; the driver's pause between polls
advances it (``sleep=clock.advance``), so motions and timeouts are exact and nothing sleeps.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from laserkit.devices.dynamixel import DynamixelBus
from laserkit.devices.gripper import (
    AX_TICK_RAD,
    AxGripper,
    GripperConfig,
    GripperError,
    JawServo,
    cell_gripper_geometry,
)
from laserkit.errors import DeviceError, DeviceTimeoutError, InputError
from laserkit.robot.gripper import GripperRangeError
from laserkit.sim.dynamixel_bus import EmulatedDynamixelBus, ManualClock

CFG = GripperConfig(poll_interval_s=0.01)
ONE = GripperConfig(jaws=(JawServo(11, 0.1, -1, 1.0),), poll_interval_s=0.01)


@pytest.fixture
def clock() -> ManualClock:
    return ManualClock()


@pytest.fixture
def emu(clock):
    with EmulatedDynamixelBus({11: "AX-12A", 12: "AX-12A", 3: "MX-64"}, clock=clock) as dev:
        yield dev
        assert dev.error is None


@pytest.fixture
def bus(emu):
    with DynamixelBus(emu.port, 1_000_000, answer_timeout_s=0.02, retries=2) as b:
        yield b


def make(bus, clock, cfg=CFG) -> AxGripper:
    g = AxGripper(bus, cfg, clock=clock, sleep=clock.advance)
    g.start()
    return g


def put_piece(emu, cfg, length_mm, jaws=None):
    """The piece between the jaws: an obstacle at each servo's contact angle."""
    contact = cfg.servo_angles(cfg.gamma_for(length_mm))
    for j, c in zip(cfg.jaws, contact, strict=True):
        if jaws is None or j.servo_id in jaws:
            emu.set_obstacle(j.servo_id, c)


# ------------------------------------------------------------------------------ mapping
@pytest.mark.parametrize("cfg", [CFG, ONE])
def test_mapping_round_trip(cfg):
    for L in np.linspace(20.0, 99.0, 9):
        gamma = cfg.gamma_for(L)
        angles = cfg.servo_angles(gamma)
        assert cfg.length_from_angles(angles) == pytest.approx(L, abs=1e-9)
        for j, a in zip(cfg.jaws, angles, strict=True):
            assert j.gamma(a, cfg.gamma_ref_rad) == pytest.approx(gamma)
    # gamma_ref maps to zero_rad; the mirrored servo turns the other way
    assert cfg.servo_angles(cfg.gamma_ref_rad) == pytest.approx([j.zero_rad for j in cfg.jaws])
    if len(cfg.jaws) == 2:
        a = cfg.servo_angles(math.radians(100.0))
        assert a[0] == pytest.approx(-a[1]) and a[0] > 0


def test_default_geometry_and_grasp_range():
    g = cell_gripper_geometry()
    lo, hi = g.length_range_mm
    assert lo == pytest.approx(15.6, abs=0.05) and hi == pytest.approx(100.0, abs=1e-9)
    assert CFG.grasp_range_mm == pytest.approx((lo + 3.0, hi - 8.0))
    assert CFG.can_grasp(50.0) and not CFG.can_grasp(95.0) and not CFG.can_grasp(17.0)
    assert not CFG.can_grasp(float("nan"))
    assert CFG.open_length_mm(50.0) == pytest.approx(70.0)
    assert CFG.open_length_mm(90.0) == pytest.approx(100.0)  # capped at the mechanism's range
    assert CFG.open_length_mm(None) == pytest.approx(100.0)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"jaws": ()}, "1 or 2 JawServo"),
        ({"jaws": (JawServo(1), JawServo(1))}, "ids must differ"),
        ({"torque_limit": 0.0}, "torque_limit must be > 0"),
        ({"torque_limit": 1.5}, "<= 1"),
        ({"squeeze_mm": 1.0}, "squeeze_mm"),
        ({"close_speed_rad_s": float("nan")}, "not finite"),
        ({"min_clearance_mm": 90.0}, "no length can be grasped"),
        ({"max_recoveries": -1}, "max_recoveries"),
    ],
)
def test_config_validation(kwargs, match):
    with pytest.raises(InputError, match=match):
        GripperConfig(**kwargs)


def test_jaw_validation():
    with pytest.raises(InputError, match="sign"):
        JawServo(1, 0.0, 0)
    with pytest.raises(InputError, match="ratio must be > 0"):
        JawServo(1, 0.0, 1, 0.0)
    with pytest.raises(InputError, match="0..253"):
        JawServo(300)


# ------------------------------------------------------------------------------ set-up
def test_start_sets_torque_limit_and_torque(emu, bus, clock):
    g = make(bus, clock)
    for i in (11, 12):
        assert emu.register(i, "torque_limit") == round(0.4 * 1023)
        assert emu.register(i, "torque_enable") == 1
    assert g.length_mm() == pytest.approx(70.0, abs=0.5)  # both servos at the centre: gamma = 90 deg


def test_start_refuses_a_servo_that_is_not_an_ax12(bus, clock):
    cfg = GripperConfig(jaws=(JawServo(3), JawServo(12, 0.0, -1)))
    with pytest.raises(GripperError, match="servo 3 .* is a MX-64, expected an AX-12A"):
        AxGripper(bus, cfg, clock=clock, sleep=clock.advance).start()


def test_absent_servo_is_a_bounded_timeout(emu, bus, clock):
    emu.set_absent(12)
    with pytest.raises(DeviceTimeoutError, match="servo 12"):
        AxGripper(bus, CFG, clock=clock, sleep=clock.advance).start()


def test_mapping_outside_the_servo_range_is_refused(bus, clock):
    cfg = GripperConfig(jaws=(JawServo(11, 2.4, 1), JawServo(12, 0.0, -1)))  # 2.4 rad + 30 deg > 150 deg
    with pytest.raises(InputError, match="outside"):
        AxGripper(bus, cfg, clock=clock, sleep=clock.advance).start()


def test_commands_before_start_are_refused(bus, clock):
    with pytest.raises(DeviceError, match="start"):
        AxGripper(bus, CFG, clock=clock, sleep=clock.advance).grasp(50.0)


# ------------------------------------------------------------------------------ grasping
@pytest.mark.parametrize("L", [25.0, 50.0, 88.0])
def test_grasp_detects_the_piece_by_load_and_stall(emu, bus, clock, L):
    g = make(bus, clock)
    assert g.open(L) == pytest.approx(CFG.open_length_mm(L), abs=0.6)
    put_piece(emu, CFG, L)
    r = g.grasp(L)
    assert r.gripped and r.reason == ""
    assert r.measured_length_mm == pytest.approx(L, abs=0.6)  # half a tick per jaw
    assert [abs(x) for x in r.loads] == pytest.approx([0.4, 0.4], abs=0.01)
    # the servos stopped short of their goals, still pushing
    for j in CFG.jaws:
        assert emu.register(j.servo_id, "moving") == 1
    goal = CFG.servo_angles(CFG.gamma_for(L - CFG.squeeze_mm))
    assert emu.position_rad(11) != pytest.approx(goal[0], abs=2 * AX_TICK_RAD)
    h = g.holding()
    assert h.holding and h.measured_length_mm == pytest.approx(L, abs=0.6)


def test_grasp_on_nothing_closes_to_the_goal(emu, bus, clock):
    g = make(bus, clock)
    g.open(50.0)
    r = g.grasp(50.0)
    assert not r.gripped and "without resistance" in r.reason
    assert r.measured_length_mm == pytest.approx(40.0, abs=0.6)  # L - squeeze
    assert r.loads == pytest.approx((0.0, 0.0))


def test_grasp_at_the_wrong_width_is_not_a_grip(emu, bus, clock):
    g = make(bus, clock)
    g.open(50.0)
    put_piece(emu, CFG, 62.0)  # something longer than expected between the jaws
    r = g.grasp(50.0)
    assert not r.gripped and "stalled at 62" in r.reason


def test_grasp_with_one_jaw_blocked(emu, bus, clock):
    g = make(bus, clock)
    g.open(50.0)
    put_piece(emu, CFG, 50.0, jaws={12})
    r = g.grasp(50.0)
    assert not r.gripped and "only some jaws" in r.reason and "[11]" in r.reason


def test_lost_piece_is_seen_by_holding(emu, bus, clock):
    g = make(bus, clock)
    g.open(40.0)
    put_piece(emu, CFG, 40.0)
    assert g.grasp(40.0).gripped
    for j in CFG.jaws:
        emu.set_obstacle(j.servo_id, None)  # the piece slips out
    clock.advance(0.5)
    h = g.holding()
    assert not h.holding and "no longer pushing" in h.reason


def test_release_opens_around_the_last_piece(emu, bus, clock):
    g = make(bus, clock)
    g.open(40.0)
    put_piece(emu, CFG, 40.0)
    assert g.grasp(40.0).gripped
    for j in CFG.jaws:
        emu.set_obstacle(j.servo_id, None)
    assert g.release() == pytest.approx(60.0, abs=0.6)


def test_out_of_range_length_sends_nothing(emu, bus, clock):
    g = make(bus, clock)
    before = [emu.register(i, "goal_position") for i in (11, 12)]
    with pytest.raises(GripperRangeError, match="cannot grasp a piece of 97.00 mm"):
        g.grasp(97.0)
    with pytest.raises(GripperRangeError):
        g.grasp(10.0)
    assert [emu.register(i, "goal_position") for i in (11, 12)] == before


def test_single_servo_gripper(emu, bus, clock):
    g = make(bus, clock, ONE)
    g.open(45.0)
    put_piece(emu, ONE, 45.0)
    r = g.grasp(45.0)
    assert r.gripped and r.measured_length_mm == pytest.approx(45.0, abs=0.6)
    assert len(r.loads) == 1


# ------------------------------------------------------------------------------ faults
def test_corrupted_status_packets_during_a_grasp_are_retried(emu, bus, clock):
    g = make(bus, clock)
    g.open(50.0)
    put_piece(emu, CFG, 50.0)
    emu.corrupt_next(2)  # the bus makes 3 attempts per READ
    assert g.grasp(50.0).gripped
    assert emu.stats["corrupted"] == 2


def test_latched_overload_alarm_is_recovered(emu, bus, clock):
    g = make(bus, clock)
    g.open(50.0)
    put_piece(emu, CFG, 50.0)
    emu.set_external_load(11, 0.9)  # a jam trips the overload alarm (torque limit -> 0) ...
    assert "overload" in g.statuses()[0].errors
    emu.set_external_load(11, 0.0)  # ... and clears; the alarm stays latched
    assert emu.register(11, "torque_limit") == 0
    r = g.grasp(50.0)
    assert r.gripped and r.recoveries == 1 and g.recoveries == 1
    assert emu.register(11, "torque_limit") == round(0.4 * 1023)


def test_persistent_overload_raises_gripper_error(emu, bus, clock):
    g = make(bus, clock)
    g.open(50.0)
    emu.set_external_load(12, 0.9)
    with pytest.raises(GripperError, match="servo 12 .* persists after 1 recoveries"):
        g.grasp(50.0)


def test_a_servo_that_neither_stalls_nor_arrives_times_out(emu, bus, clock):
    g = make(bus, clock)
    g.open(50.0)
    emu.set_register(11, "torque_enable", 0)  # torque off behind the driver's back: the jaw does not move
    t0 = clock()
    with pytest.raises(DeviceTimeoutError, match="neither stalled on the piece nor reached"):
        g.grasp(50.0)
    travel = abs(CFG.servo_angles(CFG.gamma_for(40.0))[0] - CFG.servo_angles(CFG.gamma_for(70.0))[0])
    bound = CFG.timeout_factor * travel / CFG.close_speed_rad_s + CFG.timeout_margin_s
    assert clock() - t0 == pytest.approx(bound, abs=0.05)


def test_open_times_out_when_blocked(emu, bus, clock):
    g = make(bus, clock)
    emu.set_register(12, "torque_enable", 0)
    with pytest.raises(DeviceTimeoutError, match=r"servos \[12\] .* did not reach their goals \(open\)"):
        g.open(None)


def test_servo_going_silent_during_a_grasp(emu, bus, clock):
    g = make(bus, clock)
    g.open(50.0)
    emu.set_absent(11)
    with pytest.raises(DeviceTimeoutError, match="servo 11"):
        g.grasp(50.0)
