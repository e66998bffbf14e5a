"""The emulated Dynamixel bus at byte level (raw pyserial on its pty, no SDK), against the
packets printed in the ROBOTIS e-manual (Protocol 1.0 page)."""

from __future__ import annotations

import math

import pytest

from laserkit.devices.dynamixel_tables import AX_12A, MX_64
from laserkit.devices.transport import open_serial
from laserkit.errors import InputError
from laserkit.sim.dynamixel_bus import (
    EmulatedDynamixelBus,
    ManualClock,
    checksum,
    instruction_packet,
    status_packet,
)

PING, READ, WRITE, REG_WRITE, ACTION, RESET, SYNC_WRITE = 1, 2, 3, 4, 5, 6, 0x83


def h(text: str) -> bytes:
    return bytes.fromhex(text)


@pytest.fixture
def clock() -> ManualClock:
    return ManualClock()


@pytest.fixture
def emu(clock):
    with EmulatedDynamixelBus({1: "MX-64", 2: "AX-12A"}, clock=clock) as dev:
        yield dev
        assert dev.error is None


@pytest.fixture
def port(emu):
    p = open_serial(emu.port, 1_000_000, timeout_s=2.0)  # bounded waits for answers, never sleeps
    yield p
    p.close()


def xfer(port, packet: bytes, n: int) -> bytes:
    port.write(packet)
    return port.read(n)


def ping_answer(port, sid: int) -> bytes:
    """PING; as the bus answers in order, this also proves nothing was pending before it."""
    return xfer(port, instruction_packet(sid, PING), 6)


# ---------------------------------------------------------------------------- packets
def test_checksum_of_the_e_manual_example():
    # e-manual: ID 1, LEN 5, INST 3, params 0C 64 AA -> checksum ~0x123 & 0xFF = 0xDC
    assert checksum(h("01 05 03 0C 64 AA")) == 0xDC
    assert instruction_packet(1, WRITE, h("0C 64 AA")) == h("FF FF 01 05 03 0C 64 AA DC")


def test_packet_builders_match_e_manual_examples():
    assert instruction_packet(1, PING) == h("FF FF 01 02 01 FB")
    assert instruction_packet(1, READ, h("2B 01")) == h("FF FF 01 04 02 2B 01 CC")
    assert instruction_packet(0xFE, WRITE, h("03 01")) == h("FF FF FE 04 03 03 01 F6")
    assert instruction_packet(1, REG_WRITE, h("1E F4 01")) == h("FF FF 01 05 04 1E F4 01 E2")
    assert instruction_packet(0xFE, ACTION) == h("FF FF FE 02 05 FA")
    assert instruction_packet(0, RESET) == h("FF FF 00 02 06 F7")
    assert status_packet(1, 0x24) == h("FF FF 01 02 24 D8")  # overload + overheating
    assert status_packet(1, 0, h("20")) == h("FF FF 01 03 00 20 DB")
    sync = instruction_packet(0xFE, SYNC_WRITE, h("1E 04 00 10 00 50 01 01 20 02 60 03"))
    assert sync == h("FF FF FE 0E 83 1E 04 00 10 00 50 01 01 20 02 60 03 67")


# ---------------------------------------------------------------------------- instructions
def test_ping_answer_is_the_e_manual_status_packet(emu, port):
    assert ping_answer(port, 1) == h("FF FF 01 02 00 FC")
    assert emu.trace[-2] == ("rx", h("FF FF 01 02 01 FB"))


def test_read_present_temperature_e_manual_example(emu, port):
    emu.set_temperature(1, 32.0)
    assert xfer(port, h("FF FF 01 04 02 2B 01 CC"), 7) == h("FF FF 01 03 00 20 DB")


def test_read_model_numbers(emu, port):
    assert xfer(port, instruction_packet(1, READ, bytes([0, 2])), 8)[5:7] == (310).to_bytes(2, "little")
    assert xfer(port, instruction_packet(2, READ, bytes([0, 2])), 8)[5:7] == (12).to_bytes(2, "little")


def test_bad_instruction_checksum_gets_the_checksum_error_bit(emu, port):
    assert xfer(port, h("FF FF 01 02 01 00"), 6) == status_packet(1, 0x10) == h("FF FF 01 02 10 EC")
    assert emu.stats["bad_checksums"] == 1


def test_garbage_before_a_packet_is_skipped(port):
    assert xfer(port, h("00 13 FF 7E") + instruction_packet(1, PING), 6) == h("FF FF 01 02 00 FC")


def test_write_then_read_back(emu, port):
    assert xfer(port, instruction_packet(1, WRITE, bytes([25, 1])), 6) == status_packet(1, 0)  # LED on
    assert emu.register(1, "led") == 1
    assert xfer(port, instruction_packet(1, READ, bytes([25, 1])), 7) == status_packet(1, 0, b"\x01")


@pytest.mark.parametrize(
    ("params", "why"),
    [
        (bytes([36, 0, 1]), "read-only present_position"),
        (bytes([24, 2]), "torque_enable 2 is out of 0..1"),
        (bytes([45, 0]), "reserved address 45"),
        (bytes([73, 0]), "beyond the AX-12A table"),
        (bytes([34, 0x00, 0x04]), "torque_limit 1024 > 1023"),
    ],
)
def test_invalid_writes_get_the_range_error_bit(emu, port, params, why):
    before = bytes(emu.register(2, n) for n in ("torque_enable",))
    assert xfer(port, instruction_packet(2, WRITE, params), 6) == status_packet(2, 0x08), why
    assert bytes(emu.register(2, n) for n in ("torque_enable",)) == before


def test_goal_outside_angle_limits_gets_the_angle_limit_bit(emu, port):
    emu.set_register(2, "ccw_angle_limit", 600)
    assert xfer(port, instruction_packet(2, WRITE, bytes([30, 0x59, 0x02])), 6) == status_packet(2, 0x02)  # 601
    assert emu.register(2, "goal_position") == 512  # not applied
    assert xfer(port, instruction_packet(2, WRITE, bytes([30, 0x58, 0x02])), 6) == status_packet(2, 0)  # 600


def test_eeprom_is_locked_by_lock(emu, port):
    assert xfer(port, instruction_packet(2, WRITE, bytes([47, 1])), 6) == status_packet(2, 0)
    assert xfer(port, instruction_packet(2, WRITE, bytes([5, 0])), 6) == status_packet(2, 0x08)  # return delay
    assert xfer(port, instruction_packet(2, WRITE, bytes([25, 1])), 6) == status_packet(2, 0)  # RAM 24..35 ok


def test_reg_write_then_action(emu, port, clock):
    assert xfer(port, instruction_packet(1, REG_WRITE, bytes([24, 1])), 6) == status_packet(1, 0)
    assert emu.register(1, "registered") == 1 and emu.register(1, "torque_enable") == 0
    port.write(instruction_packet(0xFE, ACTION))  # broadcast: no answer
    assert ping_answer(port, 1) == status_packet(1, 0)
    assert emu.register(1, "registered") == 0 and emu.register(1, "torque_enable") == 1


def test_action_without_reg_write_is_an_instruction_error(port):
    assert xfer(port, instruction_packet(1, ACTION), 6) == status_packet(1, 0x40)
    assert xfer(port, instruction_packet(1, 0x77), 6) == status_packet(1, 0x40)  # undefined instruction


def test_sync_write_e_manual_example(emu, port):
    # e-manual: goal 0x010 / speed 0x150 to id 0, goal 0x220 / speed 0x360 to id 1
    with EmulatedDynamixelBus({0: "MX-64", 1: "MX-64"}) as dev:
        p = open_serial(dev.port, 1_000_000, timeout_s=2.0)
        try:
            p.write(h("FF FF FE 0E 83 1E 04 00 10 00 50 01 01 20 02 60 03 67"))
            assert xfer(p, instruction_packet(1, PING), 6) == status_packet(1, 0)
        finally:
            p.close()
        assert (dev.register(0, "goal_position"), dev.register(0, "moving_speed")) == (0x010, 0x150)
        assert (dev.register(1, "goal_position"), dev.register(1, "moving_speed")) == (0x220, 0x360)
        assert dev.error is None


def test_factory_reset(emu, port):
    assert xfer(port, instruction_packet(2, WRITE, bytes([5, 10])), 6) == status_packet(2, 0)
    assert xfer(port, instruction_packet(2, RESET), 6) == status_packet(2, 0)
    assert emu.servo_ids() == [1, 2]  # id 1 is taken: the emulator keeps id 2 rather than clash
    assert emu.register(2, "return_delay_time") == 250


# ---------------------------------------------------------------------------- status return level
def test_status_return_level_1_answers_ping_and_read_only(emu, port):
    assert xfer(port, instruction_packet(2, WRITE, bytes([16, 1])), 6) == status_packet(2, 0)
    port.write(instruction_packet(2, WRITE, bytes([25, 1])))  # no answer to a WRITE now...
    assert ping_answer(port, 2) == status_packet(2, 0)  # ...so the next bytes are the PING's answer
    assert emu.register(2, "led") == 1
    assert xfer(port, instruction_packet(2, READ, bytes([25, 1])), 7) == status_packet(2, 0, b"\x01")


def test_status_return_level_0_answers_ping_only(emu, port):
    assert xfer(port, instruction_packet(2, WRITE, bytes([16, 0])), 6) == status_packet(2, 0)
    port.write(instruction_packet(2, READ, bytes([0, 2])))
    assert ping_answer(port, 2) == status_packet(2, 0)


def test_broadcast_gets_no_answer(emu, port):
    port.write(instruction_packet(0xFE, WRITE, bytes([25, 1])))
    assert ping_answer(port, 1) == status_packet(1, 0)
    assert emu.register(1, "led") == emu.register(2, "led") == 1


# ---------------------------------------------------------------------------- motion and alarms
def test_motion_at_moving_speed_with_a_manual_clock(emu, port, clock):
    units = 100  # 11.4 rpm on the MX-64 -> 778.24 ticks/s
    xfer(port, instruction_packet(1, WRITE, bytes([24, 1])), 6)
    xfer(port, instruction_packet(1, WRITE, bytes([30, 0x00, 0x0C, units, 0])), 6)  # goal 3072
    clock.advance(0.5)
    v = units * MX_64.speed_unit_rpm / 60 * 4096
    assert emu.position_rad(1) == pytest.approx((0.5 * v) * MX_64.rad_per_tick, abs=1e-9)
    assert emu.register(1, "moving") == 1
    assert emu.register(1, "present_speed") == units
    clock.advance(2.0)
    assert emu.register(1, "present_position") == 3072
    assert emu.register(1, "moving") == 0 and emu.register(1, "present_speed") == 0


def test_speed_0_means_no_load_speed(emu, port, clock):
    xfer(port, instruction_packet(2, WRITE, bytes([24, 1])), 6)
    xfer(port, instruction_packet(2, WRITE, bytes([30, 0xFF, 0x03, 0, 0])), 6)  # goal 1023, speed 0
    clock.advance(0.1)
    v = AX_12A.no_load_rpm / 60 * AX_12A.ticks_per_rev  # 1208.3 ticks/s
    assert emu.register(2, "present_position") == round(512 + 0.1 * v)


def test_no_motion_with_torque_off(emu, port, clock):
    xfer(port, instruction_packet(1, WRITE, bytes([30, 0x00, 0x0C])), 6)
    clock.advance(1.0)
    assert emu.register(1, "present_position") == 2048 and emu.register(1, "moving") == 0


def test_overload_trips_the_alarm_shutdown(emu, port, clock):
    xfer(port, instruction_packet(2, WRITE, bytes([24, 1])), 6)
    xfer(port, instruction_packet(2, WRITE, bytes([34, 0x00, 0x02])), 6)  # torque limit 512 (50 %)
    emu.set_external_load(2, -0.6)
    assert ping_answer(port, 2) == status_packet(2, 0x20)
    assert emu.register(2, "torque_limit") == 0  # shutdown (factory Shutdown = 0x24)
    assert ping_answer(port, 2) == status_packet(2, 0x20)  # latched
    emu.set_external_load(2, 0.0)
    assert xfer(port, instruction_packet(2, WRITE, bytes([34, 0xFF, 0x03])), 6) == status_packet(2, 0)
    assert ping_answer(port, 2) == status_packet(2, 0)


def test_overload_without_shutdown_is_cleared_by_rewriting_the_torque_limit(emu, port):
    xfer(port, instruction_packet(1, WRITE, bytes([18, 0x04])), 6)  # Shutdown: overheating only
    xfer(port, instruction_packet(1, WRITE, bytes([24, 1])), 6)
    emu.set_external_load(1, 1.2)
    assert ping_answer(port, 1) == status_packet(1, 0x20)
    assert emu.register(1, "torque_limit") == 1023  # no shutdown
    emu.set_external_load(1, 0.0)
    assert ping_answer(port, 1) == status_packet(1, 0x20)  # still latched
    assert xfer(port, instruction_packet(1, WRITE, bytes([34, 0xFF, 0x03])), 6) == status_packet(1, 0)


def test_load_register_direction_bit(emu, port):
    xfer(port, instruction_packet(2, WRITE, bytes([24, 1])), 6)
    emu.set_external_load(2, -0.25)
    assert emu.register(2, "present_load") == 0x400 | round(0.25 * 1023)
    emu.set_external_load(2, 0.25)
    assert emu.register(2, "present_load") == round(0.25 * 1023)


def test_overheating_and_voltage_bits(emu, port):
    emu.set_temperature(2, 75.0)  # AX-12A limit 70
    emu.set_voltage(2, 5.5)  # AX-12A min 6.0 V
    assert ping_answer(port, 2) == status_packet(2, 0x04 | 0x01)
    assert emu.register(2, "present_voltage") == 55 and emu.register(2, "present_temperature") == 75


def test_obstacle_stops_the_servo_and_loads_it(emu, port, clock):
    xfer(port, instruction_packet(2, WRITE, bytes([24, 1])), 6)
    emu.set_obstacle(2, math.radians(10.0))
    xfer(port, instruction_packet(2, WRITE, bytes([30, 0xFF, 0x03])), 6)
    clock.advance(2.0)
    assert emu.position_rad(2) == pytest.approx(math.radians(10.0))
    assert emu.register(2, "moving") == 1
    assert emu.register(2, "present_load") == 1023  # pushing CCW at the full torque limit
    xfer(port, instruction_packet(2, WRITE, bytes([30, 0x00, 0x02])), 6)  # back to 512: free
    clock.advance(2.0)
    assert emu.register(2, "present_position") == 512 and emu.register(2, "present_load") == 0


# ---------------------------------------------------------------------------- faults
def test_corrupt_next_flips_the_checksum(emu, port):
    emu.corrupt_next(1, servo_id=1)
    bad = ping_answer(port, 1)
    assert bad[:5] == h("FF FF 01 02 00") and bad[5] != checksum(bad[2:5])
    assert ping_answer(port, 1) == status_packet(1, 0)
    assert emu.trace[-3] == ("tx", bad)


def test_corrupt_next_truncate_drops_the_last_byte(emu, port):
    emu.corrupt_next(1, mode="truncate")
    assert xfer(port, instruction_packet(2, PING), 5) == h("FF FF 02 02 00")
    assert ping_answer(port, 2) == status_packet(2, 0)


def test_absent_servo_does_not_answer(emu, port):
    emu.set_absent(1)
    port.write(instruction_packet(1, WRITE, bytes([25, 1])))
    assert ping_answer(port, 2) == status_packet(2, 0)
    assert emu.register(1, "led") == 0 and emu.stats["dropped"] == 1
    emu.set_absent(1, False)
    assert ping_answer(port, 1) == status_packet(1, 0)


def test_model_311_answers_protocol_2_ping_only():
    import dynamixel_sdk as sdk

    with EmulatedDynamixelBus({4: "MX-64(2.0)"}) as dev:
        p = open_serial(dev.port, 1_000_000, timeout_s=2.0)
        try:
            ph2 = sdk.Protocol2PacketHandler()
            ping = [0xFF, 0xFF, 0xFD, 0x00, 4, 3, 0, 1]
            crc = ph2.updateCRC(0, ping, len(ping))
            p.write(bytes(ping + [crc & 0xFF, crc >> 8]))
            answer = p.read(14)
            assert answer[:8] == h("FF FF FD 00 04 07 00 55") and answer[9:11] == (311).to_bytes(2, "little")
            assert ph2.updateCRC(0, list(answer[:-2]), 12) == answer[12] | answer[13] << 8
            dev.set_register(4, "protocol_type", 1)  # now it speaks Protocol 1.0 (2.0 control table)
            assert xfer(p, instruction_packet(4, READ, bytes([0, 2])), 8)[5:7] == (311).to_bytes(2, "little")
        finally:
            p.close()
        assert dev.error is None


# ---------------------------------------------------------------------------- API errors
def test_constructor_and_injection_errors(emu):
    with pytest.raises(InputError, match="unknown model 'XL-320'"):
        EmulatedDynamixelBus({1: "XL-320"})
    with pytest.raises(InputError, match="servo id must be in 0..253"):
        EmulatedDynamixelBus({300: "AX-12A"})
    with pytest.raises(InputError, match="at least one servo"):
        EmulatedDynamixelBus({})
    with pytest.raises(InputError, match="no servo with id 9"):
        emu.set_absent(9)
    with pytest.raises(InputError, match="mode must be one of"):
        emu.corrupt_next(1, mode="noise")
    with pytest.raises(InputError, match="has no control table item 'goal'"):
        emu.register(1, "goal")
    with pytest.raises(InputError, match="dt must be finite and >= 0"):
        ManualClock().advance(-1.0)


def test_damaged_instruction_is_answered_with_the_checksum_bit(emu, port):
    emu.damage_next_instructions(1, servo_id=2)
    assert ping_answer(port, 1) == status_packet(1, 0)  # other ids unaffected
    assert ping_answer(port, 2) == status_packet(2, 0x10)
    assert ping_answer(port, 2) == status_packet(2, 0)
