"""The Dynamixel driver: the real dynamixel-sdk against the emulated bus on a pty.

Motion tests use a ManualClock so that positions are exact. A SYNC_WRITE gets no status packet,
so after one the tests do a READ (any round trip) before advancing the clock: the emulator
handles packets in order, so the read proves the write has been applied.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from laserkit.devices.dynamixel import (
    SUPPORTED_BAUDRATES,
    DynamixelBus,
    ServoAngleLimitError,
    ServoChecksumError,
    ServoError,
    ServoInputVoltageError,
    ServoOverheatingError,
    ServoOverloadError,
    ServoStatus,
    servo_error,
)
from laserkit.devices.dynamixel_tables import AX_12A, MX_64, MX_64_2, TABLES
from laserkit.errors import DeviceError, DeviceTimeoutError, InputError, ProtocolError
from laserkit.sim.dynamixel_bus import EmulatedDynamixelBus, ManualClock

ARM = [1, 2, 3]  # MX-64 tracking arm
GRIPPER = [11, 12]  # AX-12A gripper


@pytest.fixture
def clock() -> ManualClock:
    return ManualClock()


@pytest.fixture
def emu(clock):
    servos = {1: "MX-64", 2: "MX-64", 3: "MX-64", 11: "AX-12A", 12: "AX-12A", 20: "MX-64(2.0)"}
    with EmulatedDynamixelBus(servos, clock=clock) as dev:
        yield dev
        assert dev.error is None


@pytest.fixture
def bus(emu):
    with DynamixelBus(emu.port, 1_000_000) as b:
        yield b


@pytest.fixture
def fast_bus(emu):
    """A bus with a short answer timeout and one retry, for tests that expect timeouts."""
    with DynamixelBus(emu.port, 1_000_000, answer_timeout_s=0.02, retries=1) as b:
        yield b


def ticks_per_s(table, speed_rad_s: float) -> float:
    units = table.speed_to_units(speed_rad_s)
    return units * table.speed_unit_rpm / 60.0 * table.ticks_per_rev


# ---------------------------------------------------------------------------- units (no bus)
@pytest.mark.parametrize("table", [AX_12A, MX_64], ids=lambda t: t.name)
def test_angle_tick_round_trip(table):
    ticks = np.arange(table.ticks)
    angles = table.ticks_to_angle(ticks)
    assert np.array_equal(table.angle_to_ticks(angles), ticks)
    assert table.ticks_to_angle(table.centre_tick) == 0.0
    assert np.all(np.diff(angles) > 0)  # ticks grow CCW, angles too


def test_angle_tick_known_values():
    assert AX_12A.centre_tick == 512 and MX_64.centre_tick == 2048
    assert AX_12A.ticks_to_angle(0) == pytest.approx(-math.radians(150.0))
    assert AX_12A.ticks_to_angle(1023) == pytest.approx(math.radians(150.0 - 300.0 / 1024))
    assert MX_64.ticks_to_angle(1024) == pytest.approx(-math.pi / 2)
    assert MX_64.ticks_to_angle(3072) == pytest.approx(math.pi / 2)
    assert int(MX_64.angle_to_ticks(math.radians(0.0879))) == 2049  # 0.088 deg per tick
    assert int(AX_12A.angle_to_ticks(math.radians(0.29))) == 513  # 0.29 deg per tick


def test_angle_out_of_range_is_an_input_error():
    with pytest.raises(InputError, match=r"AX-12A: angle 151\.00 deg is outside the servo range"):
        AX_12A.angle_to_ticks(math.radians(151.0))
    with pytest.raises(InputError, match="must be finite"):
        MX_64.angle_to_ticks([0.0, float("nan")])


def test_speed_units():
    # MX-64: 0.114 rpm per unit; AX-12A: 0.111 rpm per unit; None -> 0 = no speed control
    assert MX_64.speed_to_units(300 * 0.114 * 2 * math.pi / 60) == 300
    assert AX_12A.speed_to_units(300 * 0.111 * 2 * math.pi / 60) == 300
    assert MX_64.speed_to_units(None) == 0
    assert MX_64.speed_to_units(1e-6) == 1  # never 0 (that would mean "maximum")
    assert MX_64.units_to_speed(0x400 | 300) == pytest.approx(-300 * 0.114 * 2 * math.pi / 60)
    with pytest.raises(InputError, match="speed_rad_s must be > 0"):
        MX_64.speed_to_units(-1.0)
    with pytest.raises(InputError, match="exceeds the register maximum"):
        AX_12A.speed_to_units(100.0)


def test_load_units():
    assert AX_12A.load_to_fraction(512) == pytest.approx(512 / 1023)
    assert AX_12A.load_to_fraction(1024 + 512) == pytest.approx(-512 / 1023)
    assert AX_12A.fraction_to_load(-0.5) == 1024 + 512


def test_control_table_addresses_from_the_e_manual():
    for t in (AX_12A, MX_64):
        assert [t.field(n).address for n in ("model_number", "id", "cw_angle_limit", "ccw_angle_limit",
                                             "torque_enable", "goal_position", "moving_speed", "torque_limit",
                                             "present_position", "present_speed", "present_load",
                                             "present_voltage", "present_temperature", "moving")] == [
            0, 3, 6, 8, 24, 30, 32, 34, 36, 38, 40, 42, 43, 46]  # fmt: skip
    assert (AX_12A.model_number, MX_64.model_number, MX_64_2.model_number) == (12, 310, 311)
    assert MX_64_2.field("goal_position").address == 116 and not MX_64_2.supported
    assert AX_12A.field("ccw_angle_limit").default == 1023 and MX_64.field("ccw_angle_limit").default == 4095
    with pytest.raises(InputError, match="has no control table item 'present_current'"):
        AX_12A.field("present_current")
    assert set(TABLES) == {12, 310, 311}


# ---------------------------------------------------------------------------- discovery
def test_ping_and_model_detection(bus):
    assert [bus.ping(i) for i in ARM + GRIPPER] == [310, 310, 310, 12, 12]
    assert [bus.servo(i).model for i in ARM + GRIPPER] == ["MX-64"] * 3 + ["AX-12A"] * 2
    assert bus.servo(11).table is AX_12A and bus.servo(1).table is MX_64
    assert bus.servo(1) is bus.servo(1)
    assert bus.servo(11).mode == "joint"
    assert bus.servo(11).angle_limits_rad == pytest.approx(AX_12A.angle_range_rad)


def test_change_id(emu, fast_bus):
    assert fast_bus.change_id(12, 13).model == "AX-12A"
    assert emu.servo_ids() == [1, 2, 3, 11, 13, 20] and 12 not in fast_bus.servos
    with pytest.raises(DeviceTimeoutError, match="servo 12"):
        fast_bus.ping(12)
    with pytest.raises(DeviceError, match="id 1 is already taken .* servo 13 keeps its id"):
        fast_bus.change_id(13, 1)
    with pytest.raises(InputError, match=r"change ids with DynamixelBus\.change_id"):
        fast_bus.servo(13).write("id", 14)


def test_scan(emu, fast_bus):
    assert fast_bus.scan([0, 1, 2, 11, 40]) == {1: 310, 2: 310, 11: 12}


def test_mx64_with_2_0_firmware_is_refused(emu, bus):
    with pytest.raises(DeviceError, match=r"servo 20 .* MX-64 with 2\.0 firmware \(model 311\), answering Protocol 2"):
        bus.ping(20)
    emu.set_register(20, "protocol_type", 1)  # the 2.0 firmware set to speak Protocol 1.0
    with pytest.raises(DeviceError, match=r"model 311\), answering Protocol 1\.0 .* Firmware Recovery"):
        bus.servo(20)


def test_absent_servo_is_a_bounded_timeout(emu, fast_bus):
    emu.set_absent(2)
    with pytest.raises(DeviceTimeoutError, match=r"servo 2 on .* did not answer PING \(2 attempts of 20 ms\)"):
        fast_bus.ping(2)
    with pytest.raises(DeviceTimeoutError, match="servo 40"):
        fast_bus.servo(40)
    assert fast_bus.ping(1) == 310  # the bus is still usable


def test_servo_that_goes_silent_after_attaching(emu, fast_bus):
    fast_bus.servo(12)
    emu.set_absent(12)
    with pytest.raises(DeviceTimeoutError, match=r"servo 12 \(AX-12A\) .* did not answer READ present_position"):
        fast_bus.servo(12).angle_rad()


def test_late_answers_are_timeouts(emu, fast_bus):
    fast_bus.servo(3)
    emu.set_answer_delay(3, 0.2)  # 10x the answer timeout
    with pytest.raises(DeviceTimeoutError, match="servo 3"):
        fast_bus.read_status(3)
    emu.set_answer_delay(3, 0.0)


def test_delayed_answer_within_the_timeout(emu):
    emu.set_answer_delay(11, 0.01)  # queued by the emulator, sent from its idle loop
    with DynamixelBus(emu.port, answer_timeout_s=1.0) as b:
        assert b.ping(11) == 12


def test_bad_port_names_the_port():
    with pytest.raises(DeviceError, match="/dev/nonexistent-laserkit: cannot open Dynamixel port"):
        DynamixelBus("/dev/nonexistent-laserkit").open()


def test_bad_baud_names_the_port(emu):
    with pytest.raises(DeviceError, match=rf"{emu.port}: baud rate 250000 is not supported"):
        DynamixelBus(emu.port, 250_000).open()
    assert 57600 in SUPPORTED_BAUDRATES and 1_000_000 in SUPPORTED_BAUDRATES


def test_closed_bus(emu):
    b = DynamixelBus(emu.port)
    with pytest.raises(DeviceError, match="bus is not open"):
        b.ping(1)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"port": ""}, "port must be a non-empty string"),
        ({"port": "/dev/x", "baudrate": -1}, "baudrate must be a positive integer"),
        ({"port": "/dev/x", "answer_timeout_s": 0.0}, r"answer_timeout_s must be in \(0, 10\]"),
        ({"port": "/dev/x", "retries": -1}, "retries must be an integer in 0..10"),
    ],
)
def test_constructor_validation(kwargs, match):
    with pytest.raises(InputError, match=match):
        DynamixelBus(**kwargs)


def test_bad_ids(bus):
    with pytest.raises(InputError, match="servo id must be an integer in 0..253"):
        bus.ping(254)
    with pytest.raises(InputError, match="servo ids must be distinct"):
        bus.present_angles([1, 1])
    with pytest.raises(InputError, match="no servo ids given"):
        bus.present_angles([])


# ---------------------------------------------------------------------------- motion
def test_move_converges_at_the_speed_limit(emu, bus, clock):
    servo = bus.servo(1)
    servo.set_torque(True)
    goal, speed = 1.0, 2.0  # rad, rad/s
    servo.move_to(goal, speed)
    v = ticks_per_s(MX_64, speed)  # what the register can express (0.114 rpm steps)
    for t in (0.1, 0.2, 0.3):
        clock.advance(0.1)
        expected = min(v * t * MX_64.rad_per_tick, goal)
        assert servo.angle_rad() == pytest.approx(expected, abs=0.5 * MX_64.rad_per_tick)
    status = servo.status()
    assert status.moving and status.torque_enabled
    assert status.speed_rad_s == pytest.approx(speed, rel=0.01)
    assert status.goal_angle_rad == pytest.approx(goal, abs=0.5 * MX_64.rad_per_tick)
    clock.advance(1.0)
    assert bus.wait_until_stopped([1], timeout_s=5.0)[0] == pytest.approx(goal, abs=0.5 * MX_64.rad_per_tick)
    assert not servo.status().moving and servo.status().speed_rad_s == 0.0


def test_move_with_the_real_clock_and_bounded_polling():
    with EmulatedDynamixelBus({5: "AX-12A"}) as dev, DynamixelBus(dev.port) as b:
        b.set_torque(5, True)
        b.move_to(5, [0.3])  # full speed: ~70 ms of motion
        angles = b.wait_until_stopped([5], timeout_s=10.0)
        assert angles[0] == pytest.approx(0.3, abs=AX_12A.rad_per_tick)
        assert dev.error is None


def test_wait_until_stopped_times_out(emu, bus, clock):
    bus.set_torque(2, True)
    bus.move_to(2, [1.0], 0.5)
    with pytest.raises(DeviceTimeoutError, match=r"servos \[2\] on .* still moving after 0\.05 s"):
        bus.wait_until_stopped(2, timeout_s=0.05)  # the manual clock does not advance


@pytest.mark.parametrize(("ids", "table"), [(ARM, MX_64), (GRIPPER, AX_12A)], ids=["3 MX-64 arm", "2 AX-12 gripper"])
def test_synchronised_move(emu, bus, clock, ids, table):
    goals = np.array([0.6, -0.4, 0.2][: len(ids)])
    speeds = np.abs(goals) / 0.5  # every joint arrives after 0.5 s
    bus.set_torque(ids, True)
    emu.trace.clear()
    bus.move_to(ids, goals, speeds)
    bus.present_angles(ids)  # barrier: the SYNC_WRITE has been applied
    sent = [p for d, p in emu.trace if d == "rx" and p[4] != 0x02]  # all but the READs
    assert len(sent) == 1 and sent[0][2] == 0xFE and sent[0][4] == 0x83  # one broadcast SYNC_WRITE
    assert sent[0][5:7] == bytes([30, 4])  # goal position + moving speed, 4 bytes per servo
    assert sent[0][3] == (4 + 1) * len(ids) + 4  # LEN = (L + 1) * N + 4
    clock.advance(0.25)
    half = bus.present_angles(ids)
    expected = np.array([np.sign(g) * ticks_per_s(table, s) * 0.25 for g, s in zip(goals, speeds, strict=True)])
    assert half == pytest.approx(expected * table.rad_per_tick, abs=0.5 * table.rad_per_tick)
    assert half == pytest.approx(goals / 2, abs=0.02)  # all half way at the same time
    clock.advance(0.5)
    assert bus.wait_until_stopped(ids, timeout_s=5.0) == pytest.approx(goals, abs=0.5 * table.rad_per_tick)


def test_move_to_checks_goals_before_sending(emu, bus):
    bus.servo(11).set_angle_limits(-0.5, 0.5)
    bus.servo(12)
    assert emu.register(11, "cw_angle_limit") == int(AX_12A.angle_to_ticks(-0.5))
    start = len(emu.trace)
    with pytest.raises(InputError, match=r"servo 11 \(AX-12A\): goal 40\.11 deg .* outside its angle limits"):
        bus.move_to(GRIPPER, [0.7, 0.0])
    assert bus.ping(11) == 12  # a barrier: then the trace holds everything sent since `start`
    assert [p[4] for d, p in list(emu.trace)[start:] if d == "rx"] == [1, 2]  # the SDK's ping: PING + READ
    with pytest.raises(InputError, match=r"angles_rad must have shape \(2,\)"):
        bus.move_to(GRIPPER, [0.1, 0.2, 0.3])
    with pytest.raises(InputError, match=r"speed_rad_s must be None, a scalar or shape \(2,\)"):
        bus.move_to(GRIPPER, [0.1, 0.2], [1.0, 1.0, 1.0])


def test_wheel_mode_is_refused(emu, bus):
    emu.set_register(12, "ccw_angle_limit", 0)
    emu.set_register(12, "cw_angle_limit", 0)
    with pytest.raises(DeviceError, match=r"servo 12 \(AX-12A\) is in wheel mode"):
        bus.servo(12).move_to(0.1)


# ---------------------------------------------------------------------------- error bits
def test_angle_limit_error_bit_from_the_servo(emu, bus):
    servo = bus.servo(1)
    emu.set_register(1, "ccw_angle_limit", 2100)  # changed behind the driver's back (stale cache)
    with pytest.raises(ServoAngleLimitError, match=r"servo 1 \(MX-64\) reported angle limit error .* on WRITE goal"):
        servo.move_to(1.0)
    servo.refresh()
    with pytest.raises(InputError, match="outside its angle limits"):
        servo.move_to(1.0)


def test_overload_error_bit_and_recovery(emu, bus, clock):
    servo = bus.servo(11)
    servo.set_torque(True)
    servo.set_torque_limit(0.5)
    emu.set_external_load(11, 0.7)  # more than the 50 % torque limit
    with pytest.raises(ServoOverloadError, match=r"servo 11 \(AX-12A\) reported overload error .*Servo\.recover"):
        servo.angle_rad()
    status = servo.status()  # read_status reports error bits instead of raising
    assert status.errors == ("overload",) and not status.ok
    assert status.torque_limit_fraction == 0.0  # alarm shutdown
    assert status.load_fraction == 0.0 and status.torque_enabled
    status = servo.recover()  # torque limit back to max torque (100 %): 0.7 can be held
    assert status.ok and status.torque_limit_fraction == 1.0
    assert status.load_fraction == pytest.approx(0.7, abs=1e-3)
    emu.set_external_load(11, -1.5)  # more than the servo can ever hold
    with pytest.raises(ServoOverloadError):
        bus.present_angles(GRIPPER)
    assert servo.recover().errors == ("overload",)  # trips again at once


def test_overheating_and_voltage_error_bits(emu, bus):
    emu.set_temperature(3, 85.0)  # MX-64 limit 80
    with pytest.raises(ServoOverheatingError, match=r"servo 3 .* overheating"):
        bus.present_angles([3])
    assert bus.read_status(3).temperature_c == 85.0
    emu.set_temperature(3, 40.0)
    emu.set_voltage(3, 17.0)  # MX-64 max 16.0 V
    with pytest.raises(ServoInputVoltageError, match=r"servo 3 .* input voltage"):
        bus.servo(3).angle_rad()
    assert bus.read_status(3).voltage_v == 17.0


def test_several_bits_give_a_class_deriving_from_each():
    exc = servo_error(4, 0x24, "READ x", "AX-12A")  # e-manual example: overload + overheating
    assert isinstance(exc, ServoOverloadError) and isinstance(exc, ServoOverheatingError)
    assert isinstance(exc, ServoError) and isinstance(exc, ProtocolError) and isinstance(exc, DeviceError)
    assert exc.bits == ("overheating", "overload") and exc.servo_id == 4 and exc.error_byte == 0x24
    assert str(exc).startswith("servo 4 (AX-12A) reported overheating, overload error (error byte 0x24) on READ x")
    assert type(servo_error(4, 0x24)) is type(exc)


def test_range_error_from_a_raw_write(emu, bus):
    with pytest.raises(InputError, match="torque_limit must be an integer in 0..1023"):
        bus.servo(2).write("torque_limit", 2000)  # refused before sending
    with pytest.raises(InputError, match="present_load is read-only"):
        bus.servo(2).write("present_load", 0)
    bus.servo(2).write("led", 1)
    assert bus.servo(2).read("led") == 1 and emu.register(2, "led") == 1


# ---------------------------------------------------------------------------- corrupted packets
def test_corrupted_status_packets_are_retried(emu, bus):
    bus.servo(2)
    emu.corrupt_next(2, servo_id=2)  # 2 bad packets, 3 attempts
    assert bus.servo(2).angle_rad() == 0.0
    assert emu.stats["corrupted"] == 2


def test_persistently_corrupted_status_packets_raise_protocol_error(emu, bus):
    bus.servo(2)
    emu.corrupt_next(3, servo_id=2)
    with pytest.raises(ProtocolError, match=r"servo 2 \(MX-64\) .* corrupted status packet .* \(3 corrupted"):
        bus.servo(2).angle_rad()
    assert bus.servo(2).angle_rad() == 0.0  # recovered once the line is clean


def test_truncated_status_packets_raise_protocol_error(emu, fast_bus):
    fast_bus.servo(12)
    emu.corrupt_next(2, mode="truncate")
    with pytest.raises(ProtocolError, match="corrupted status packet") as info:
        fast_bus.read_status(12)
    assert not isinstance(info.value, (ServoError, DeviceTimeoutError))


def test_checksum_error_bit_is_retried(emu, bus):
    bus.servo(1)
    emu.damage_next_instructions(2, servo_id=1)  # the servo sees 2 damaged instructions, answers bit 4
    assert bus.servo(1).angle_rad() == 0.0
    assert emu.stats["bad_checksums"] == 2
    emu.damage_next_instructions(3, servo_id=1)
    with pytest.raises(ServoChecksumError, match=r"servo 1 \(MX-64\) reported checksum error"):
        bus.servo(1).angle_rad()


# ---------------------------------------------------------------------------- status return level
def test_status_return_level_1(emu, bus):
    servo = bus.servo(12)
    servo.write("status_return_level", 1)
    assert servo.status_return_level == 1
    servo.set_torque(True)  # sent without waiting for an answer
    assert servo.status().torque_enabled  # (the READ also proves the WRITE arrived before it)
    assert emu.register(12, "torque_enable") == 1


def test_status_return_level_0_is_explained(emu, bus):
    emu.set_register(3, "status_return_level", 0)
    with pytest.raises(DeviceError, match="servo 3 .* answers PING but not READ: its status return level"):
        bus.servo(3)


# ---------------------------------------------------------------------------- ServoStatus
def test_servo_status_validation():
    kw = dict(servo_id=1, model="MX-64", angle_rad=0.0, goal_angle_rad=0.0, speed_rad_s=0.0, load_fraction=0.0)
    kw.update(torque_limit_fraction=1.0, torque_enabled=True, temperature_c=30.0, voltage_v=12.0, moving=False)
    assert ServoStatus(**kw, error_byte=0x20).errors == ("overload",)
    with pytest.raises(InputError, match="angle_rad: not finite"):
        ServoStatus(**{**kw, "angle_rad": float("nan")})
    with pytest.raises(InputError, match=r"load_fraction must be in \[-1, 1\]"):
        ServoStatus(**{**kw, "load_fraction": 1.5})
    with pytest.raises(InputError, match="servo id must be an integer"):
        ServoStatus(**{**kw, "servo_id": 300})
