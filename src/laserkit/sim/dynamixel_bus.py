"""An emulated Dynamixel bus (Protocol 1.0) on a pseudo-terminal.

:class:`EmulatedDynamixelBus` answers the real ``dynamixel-sdk`` byte for byte, as a chain of
servos behind a U2D2 would: PING, READ_DATA, WRITE_DATA, REG_WRITE + ACTION, RESET and
SYNC_WRITE; checksums (a bad instruction checksum is answered with the checksum error bit);
status return level 0/1/2 and return delay time; a full control table per model (EEPROM and
RAM, read-only items, ranges, lock); joint-mode motion toward the goal at the moving-speed limit
(0 = no-load speed); CW/CCW angle limits (angle-limit error bit); torque limit, an injectable
external load that trips the overload bit and the alarm shutdown (torque limit set to 0); live
temperature and voltage with their limits. An MX-64 with 2.0 firmware (model 311) answers a
Protocol 2.0 PING only (or Protocol 1.0 READs of its model number when its Protocol Type item
is 1), so the driver's recognition path can be tested.

Fault injection for tests: :meth:`~EmulatedDynamixelBus.corrupt_next` (bad checksum or truncated
status packets), :meth:`~EmulatedDynamixelBus.set_absent` (a servo that does not answer),
:meth:`~EmulatedDynamixelBus.set_answer_delay`, :meth:`~EmulatedDynamixelBus.set_external_load`,
:meth:`~EmulatedDynamixelBus.set_obstacle`, :meth:`~EmulatedDynamixelBus.damage_next_instructions`
(answered with the checksum error bit), temperature and voltage.

Time: motion is computed exactly (piecewise linear) from ``clock()``, a monotonic clock by
default; pass a :class:`ManualClock` to make a test deterministic (positions change only when the
test advances the clock). Answer delays always use the real monotonic clock.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

import dynamixel_sdk as sdk

from laserkit.devices.dynamixel_tables import (
    AX_12A,
    ERRBIT_ANGLE,
    ERRBIT_CHECKSUM,
    ERRBIT_INSTRUCTION,
    ERRBIT_OVERHEAT,
    ERRBIT_OVERLOAD,
    ERRBIT_RANGE,
    ERRBIT_VOLTAGE,
    MX_64,
    MX_64_2,
    TABLES,
    ControlTable,
)
from laserkit.errors import InputError
from laserkit.sim.pty_device import PtyDevice

__all__ = ["EmulatedDynamixelBus", "ManualClock", "checksum", "instruction_packet", "status_packet", "MODELS"]

BROADCAST_ID = 0xFE
INST_PING, INST_READ, INST_WRITE, INST_REG_WRITE, INST_ACTION, INST_RESET = 1, 2, 3, 4, 5, 6
INST_SYNC_WRITE, INST_BULK_READ = 0x83, 0x92
_P2_STATUS = 0x55

#: Model names accepted by :class:`EmulatedDynamixelBus` (model numbers are accepted too).
MODELS: dict[str, ControlTable] = {
    "AX-12": AX_12A,
    "AX-12A": AX_12A,
    "MX-64": MX_64,
    "MX-64(2.0)": MX_64_2,
}

_INLINE_DELAY_S = 0.005  # answer delays below this are slept in the device thread, longer ones are queued
_RX_STALE_S = 0.1  # a partial packet older than this is dropped byte by byte (the servo's receive timeout)
_CORRUPT_MODES = ("checksum", "truncate")


def checksum(body: bytes | bytearray) -> int:
    """Protocol 1.0 checksum of ``ID, LENGTH, INSTRUCTION/ERROR, PARAMS...``: ``~sum & 0xFF``."""
    return ~sum(body) & 0xFF


def instruction_packet(servo_id: int, instruction: int, params: bytes | bytearray = b"") -> bytes:
    """``FF FF ID LEN INST PARAMS CHKSUM`` with ``LEN = len(params) + 2``."""
    body = bytes([servo_id, len(params) + 2, instruction]) + bytes(params)
    return b"\xff\xff" + body + bytes([checksum(body)])


def status_packet(servo_id: int, error: int, params: bytes | bytearray = b"") -> bytes:
    """``FF FF ID LEN ERR PARAMS CHKSUM`` with ``LEN = len(params) + 2``."""
    return instruction_packet(servo_id, error, params)


class ManualClock:
    """A clock that moves only when told to (seconds); pass it as ``clock=`` for deterministic motion."""

    def __init__(self, t0: float = 0.0) -> None:
        self._t = float(t0)
        self._lock = threading.Lock()

    def __call__(self) -> float:
        return self._t

    def advance(self, dt: float) -> float:
        """Move the time forward by ``dt`` seconds (>= 0); returns the new time."""
        if not math.isfinite(dt) or dt < 0:
            raise InputError(f"ManualClock.advance: dt must be finite and >= 0, got {dt!r}")
        with self._lock:
            self._t += float(dt)
            return self._t


@dataclass
class _Servo:
    table: ControlTable
    mem: bytearray
    pos: float  # ticks, exact
    last_t: float
    external_load: float = 0.0  # signed fraction of max torque the servo must output (+ CCW)
    temperature_c: float = 35.0
    voltage_v: float = 12.0
    overload: bool = False  # latched until torque_limit is written non-zero
    obstacle: float | None = None  # ticks
    obstacle_side: float = 0.0  # +1: the object lies at higher ticks than the servo (blocks CCW motion)
    absent: bool = False
    extra_delay_s: float = 0.0
    pending: tuple[int, bytes] | None = None  # REG_WRITE (address, data)
    counters: dict[str, int] = field(default_factory=dict)

    # -- memory
    def get(self, name: str) -> int:
        f = self.table.field(name)
        return int.from_bytes(self.mem[f.address : f.end], "little")

    def put(self, name: str, value: int) -> None:
        f = self.table.field(name)
        self.mem[f.address : f.end] = int(value).to_bytes(f.size, "little")

    @property
    def protocol(self) -> int:
        return self.get("protocol_type") if self.table.has("protocol_type") else 1

    @property
    def shutdown(self) -> int:
        return self.get("shutdown") if self.table.has("shutdown") else 0

    @property
    def blocked(self) -> bool:
        """Pushing against the obstacle (at it, and the goal is beyond it)."""
        if self.obstacle is None or not self.torque_active or self.pos != self.obstacle:
            return False
        return (self.get("goal_position") - self.pos) * self.obstacle_side > 0

    @property
    def torque_active(self) -> bool:
        return self.table.supported and bool(self.get("torque_enable")) and self.get("torque_limit") > 0

    def joint_mode(self) -> bool:
        return not (self.get("cw_angle_limit") == 0 and self.get("ccw_angle_limit") == 0)

    def speed_ticks_s(self) -> float:
        t = self.table
        units = self.get("moving_speed") & 0x3FF
        rpm = t.no_load_rpm if units == 0 else min(units * t.speed_unit_rpm, t.no_load_rpm)
        return rpm / 60.0 * t.ticks_per_rev

    def conditions(self) -> int:
        """Error bits of lasting conditions (voltage, temperature, latched overload)."""
        bits = ERRBIT_OVERLOAD if self.overload else 0
        if self.table.has("temperature_limit") and self.temperature_c > self.get("temperature_limit"):
            bits |= ERRBIT_OVERHEAT
        if self.table.has("min_voltage_limit"):
            v10 = round(self.voltage_v * 10)
            if not self.get("min_voltage_limit") <= v10 <= self.get("max_voltage_limit"):
                bits |= ERRBIT_VOLTAGE
        return bits


class EmulatedDynamixelBus(PtyDevice):
    """Several emulated Dynamixel servos on one pty (open ``.port`` with the real SDK).

    Parameters
    ----------
    servos : mapping
        id -> model: a name of :data:`MODELS` (``"AX-12A"``, ``"MX-64"``, ``"MX-64(2.0)"``) or a
        model number (12, 310, 311).
    clock : callable, optional
        ``clock() -> seconds``, monotonic; drives motion. Default ``time.monotonic``.
    initial_angles_rad : mapping, optional
        id -> starting angle, rad (default: the centre tick, 0 rad). Goal = start.

    Notes
    -----
    Every servo starts as after power-up with factory settings (torque off, torque limit = max
    torque, status return level 2, return delay 250 = 500 us), 35 deg C and 12.0 V.
    """

    def __init__(
        self,
        servos: Mapping[int, str | int],
        *,
        clock: Callable[[], float] | None = None,
        initial_angles_rad: Mapping[int, float] | None = None,
    ) -> None:
        self._clock = clock or time.monotonic
        self._lock = threading.RLock()
        self._servos: dict[int, _Servo] = {}
        self._rx = bytearray()
        self._rx_since: float | None = None
        self._queue: list[tuple[float, bytes]] = []
        self._corrupt: list[tuple[int | None, str]] = []
        self._damage: list[int | None] = []
        #: The last 256 packets, ``("rx" | "tx", bytes)``: instruction packets as received (one per
        #: packet, also those with a bad checksum) and status packets as sent (after corruption).
        self.trace: deque[tuple[str, bytes]] = deque(maxlen=256)
        self.stats: dict[str, int] = dict.fromkeys(
            ("instructions", "bad_checksums", "status_packets", "corrupted", "dropped", "p2_packets"), 0
        )
        if not servos:
            raise InputError("EmulatedDynamixelBus: give at least one servo (id -> model)")
        start = dict(initial_angles_rad or {})
        for sid, model in servos.items():
            self._add(sid, model, start.pop(sid, 0.0))
        if start:
            raise InputError(f"EmulatedDynamixelBus: initial_angles_rad for unknown ids {sorted(start)}")
        super().__init__()

    # ------------------------------------------------------------------ servos
    def _add(self, sid: int, model: str | int, angle_rad: float) -> None:
        if not isinstance(sid, int) or isinstance(sid, bool) or not 0 <= sid <= 253:
            raise InputError(f"EmulatedDynamixelBus: servo id must be in 0..253, got {sid!r}")
        table = MODELS.get(model) if isinstance(model, str) else TABLES.get(model)
        if table is None:
            raise InputError(
                f"EmulatedDynamixelBus: unknown model {model!r} for servo {sid}; "
                f"use one of {sorted(MODELS)} or model numbers {sorted(TABLES)}"
            )
        s = _Servo(table=table, mem=table.default_memory(), pos=0.0, last_t=self._clock())
        s.put("id", sid)
        ticks = int(table.angle_to_ticks(angle_rad))
        s.pos = float(ticks)
        s.put("goal_position", ticks)
        s.put("present_position", ticks)
        if table.has("torque_limit"):
            s.put("torque_limit", s.get("max_torque"))
        self._refresh(s)
        self._servos[sid] = s

    def _servo(self, sid: int) -> _Servo:
        try:
            return self._servos[sid]
        except KeyError:
            raise InputError(f"EmulatedDynamixelBus: no servo with id {sid} (have {sorted(self._servos)})") from None

    # ------------------------------------------------------------------ fault injection and inspection
    def corrupt_next(self, n: int = 1, *, servo_id: int | None = None, mode: str = "checksum") -> None:
        """Corrupt the next ``n`` status packets (of ``servo_id``, or of any servo).

        ``mode``: ``"checksum"`` (wrong checksum byte) or ``"truncate"`` (last byte missing, so
        the SDK waits for it until its timeout).
        """
        if mode not in _CORRUPT_MODES:
            raise InputError(f"corrupt_next: mode must be one of {_CORRUPT_MODES}, got {mode!r}")
        if not isinstance(n, int) or n < 0:
            raise InputError(f"corrupt_next: n must be a non-negative integer, got {n!r}")
        with self._lock:
            self._corrupt.extend([(servo_id, mode)] * n)

    def damage_next_instructions(self, n: int = 1, *, servo_id: int | None = None) -> None:
        """Treat the next ``n`` instruction packets (to ``servo_id``, or to any id) as received with
        a bad checksum, as after noise on the line: the servo answers with the checksum error bit."""
        if not isinstance(n, int) or n < 0:
            raise InputError(f"damage_next_instructions: n must be a non-negative integer, got {n!r}")
        with self._lock:
            self._damage.extend([servo_id] * n)

    def clear_faults(self) -> None:
        """Forget pending corruptions, absences and delays."""
        with self._lock:
            self._corrupt.clear()
            self._damage.clear()
            for s in self._servos.values():
                s.absent, s.extra_delay_s = False, 0.0

    def set_absent(self, servo_id: int, absent: bool = True) -> None:
        """An absent servo ignores everything (unplugged, wrong baud rate): no answers, no effect."""
        with self._lock:
            self._servo(servo_id).absent = bool(absent)

    def set_answer_delay(self, servo_id: int, delay_s: float) -> None:
        """Extra delay before this servo's status packets, seconds (on top of the return delay time)."""
        if not math.isfinite(delay_s) or delay_s < 0:
            raise InputError(f"set_answer_delay: delay_s must be >= 0, got {delay_s!r}")
        with self._lock:
            self._servo(servo_id).extra_delay_s = float(delay_s)

    def set_external_load(self, servo_id: int, fraction: float) -> None:
        """Torque the servo must output to hold its position, signed fraction of max torque (+ CCW).

        Above the torque limit (while torque is on) the servo latches the overload error and,
        with the factory Shutdown setting, sets its torque limit to 0.
        """
        if not math.isfinite(fraction) or abs(fraction) > 10:
            raise InputError(f"set_external_load: fraction must be finite and |f| <= 10, got {fraction!r}")
        with self._lock:
            s = self._servo(servo_id)
            self._update(s)
            s.external_load = float(fraction)

    def set_obstacle(self, servo_id: int, angle_rad: float | None) -> None:
        """Something the servo cannot move past (a gripped object); None removes it.

        The object lies on the side of ``angle_rad`` away from the servo's present position: the
        servo cannot move past it in that direction and moves freely back. Pushing against it,
        the servo stops there, keeps ``moving`` = 1 and reports a load equal to its torque limit
        (no overload is raised).
        """
        with self._lock:
            s = self._servo(servo_id)
            self._update(s)
            if angle_rad is None:
                s.obstacle = None
                return
            ticks = float(angle_rad) / s.table.rad_per_tick + s.table.centre_tick
            if not math.isfinite(ticks) or ticks == s.pos:
                raise InputError(f"set_obstacle: angle_rad must be finite and not the present angle, got {angle_rad}")
            s.obstacle, s.obstacle_side = ticks, math.copysign(1.0, ticks - s.pos)

    def set_temperature(self, servo_id: int, celsius: float) -> None:
        """Internal temperature, deg C (above the temperature limit: overheating bit)."""
        if not math.isfinite(celsius) or not -40 <= celsius <= 255:
            raise InputError(f"set_temperature: expected -40..255 deg C, got {celsius!r}")
        with self._lock:
            self._servo(servo_id).temperature_c = float(celsius)

    def set_voltage(self, servo_id: int, volts: float) -> None:
        """Supply voltage, V (outside the voltage limits: input voltage bit)."""
        if not math.isfinite(volts) or not 0 <= volts <= 25.5:
            raise InputError(f"set_voltage: expected 0..25.5 V, got {volts!r}")
        with self._lock:
            self._servo(servo_id).voltage_v = float(volts)

    def set_position(self, servo_id: int, angle_rad: float) -> None:
        """Put the horn at an angle by hand (rad); with torque on the servo then heads back to its goal."""
        with self._lock:
            s = self._servo(servo_id)
            self._update(s)
            s.pos = float(s.table.angle_to_ticks(angle_rad))

    def position_rad(self, servo_id: int) -> float:
        """Exact (unrounded) position now, rad."""
        with self._lock:
            s = self._servo(servo_id)
            self._update(s)
            return (s.pos - s.table.centre_tick) * s.table.rad_per_tick

    def register(self, servo_id: int, name: str) -> int:
        """A control table item's value now (raw units)."""
        with self._lock:
            s = self._servo(servo_id)
            self._update(s)
            self._refresh(s)
            return s.get(name)

    def set_register(self, servo_id: int, name: str, value: int) -> None:
        """Change an item behind the driver's back (no range check; like another tool would)."""
        with self._lock:
            s = self._servo(servo_id)
            self._update(s)
            f = s.table.field(name)
            if not 0 <= int(value) < 1 << (8 * f.size):
                raise InputError(f"set_register: {name} holds {f.size} bytes, got {value!r}")
            s.put(name, int(value))

    def servo_ids(self) -> list[int]:
        with self._lock:
            return sorted(self._servos)

    # ------------------------------------------------------------------ physics
    def _update(self, s: _Servo) -> None:
        """Advance the servo to clock() (exact piecewise-linear motion, alarms)."""
        now = self._clock()
        dt = max(0.0, now - s.last_t)
        s.last_t = now
        if not s.table.supported:
            return
        if s.torque_active and abs(s.external_load) > s.get("torque_limit") / 1023.0:
            s.overload = True
        if s.conditions() & s.shutdown:
            s.put("torque_limit", 0)  # alarm shutdown (e-manual: Torque Limit becomes 0)
        if not s.torque_active or not s.joint_mode() or dt == 0.0:
            return
        goal = float(s.get("goal_position"))
        target = goal
        if s.obstacle is not None and (goal - s.obstacle) * s.obstacle_side > 0:
            # the goal is beyond the object: stop at it (if not already past it)
            if (s.obstacle - s.pos) * s.obstacle_side >= 0:
                target = s.obstacle
        step = s.speed_ticks_s() * dt
        d = target - s.pos
        s.pos = target if abs(d) <= step else s.pos + math.copysign(step, d)

    def _refresh(self, s: _Servo) -> None:
        """Write the live values into the control table memory."""
        t = s.table
        s.put("present_position", min(max(int(round(s.pos)), 0), t.ticks - 1))
        if t.has("present_temperature"):
            s.put("present_temperature", min(max(int(round(s.temperature_c)), 0), 255))
        if t.has("present_voltage"):
            s.put("present_voltage", min(max(int(round(s.voltage_v * 10)), 0), 255))
        if not t.supported:
            return
        goal = s.get("goal_position")
        moving = s.torque_active and s.joint_mode() and (s.pos != goal)
        s.put("moving", int(moving))
        # instantaneous speed: the speed limit while heading for the goal, 0 when there or blocked
        rpm = s.speed_ticks_s() / t.ticks_per_rev * 60.0 if moving and not s.blocked else 0.0
        units = min(int(round(rpm / t.speed_unit_rpm)), 1023)
        s.put("present_speed", units | (0x400 if goal < s.pos and units else 0))
        if s.torque_active:
            limit = s.get("torque_limit") / 1023.0
            if s.blocked:
                load = math.copysign(limit, goal - s.pos)
            else:
                load = max(-limit, min(limit, s.external_load))
        else:
            load = 0.0
        s.put("present_load", t.fraction_to_load(load))
        s.put("registered", int(s.pending is not None))
        if t.has("realtime_tick"):
            s.put("realtime_tick", int(self._clock() * 1000.0) % 32768)

    # ------------------------------------------------------------------ writes
    def _check_write(self, s: _Servo, address: int, data: bytes) -> tuple[int, bytearray | None]:
        """Validate a write; returns (error bits, new memory or None if refused)."""
        t = s.table
        end = address + len(data)
        if not data or end > t.memory_size:
            return ERRBIT_RANGE, None
        fields = t.fields_in(address, end)
        covered = {a for f in fields for a in range(f.address, f.end)}
        if any(a not in covered for a in range(address, end)):
            return ERRBIT_RANGE, None  # reserved addresses
        new = bytearray(s.mem)
        new[address:end] = data
        locked = t.has("lock") and s.get("lock") == 1
        for f in fields:
            value = int.from_bytes(new[f.address : f.end], "little")
            if not f.writable or (locked and not 24 <= f.address <= 35):
                return ERRBIT_RANGE, None
            if not f.lo <= value <= f.hi:
                return ERRBIT_RANGE, None
        if t.supported:

            def val(name: str) -> int:
                f = t.field(name)
                return int.from_bytes(new[f.address : f.end], "little")

            joint = not (val("cw_angle_limit") == 0 and val("ccw_angle_limit") == 0)
            names = {f.name for f in fields}
            if joint and "moving_speed" in names and val("moving_speed") > 1023:
                return ERRBIT_RANGE, None
            if (
                joint
                and "goal_position" in names
                and not val("cw_angle_limit") <= val("goal_position") <= val("ccw_angle_limit")
            ):
                return ERRBIT_ANGLE, None
        if "id" in {f.name for f in fields}:
            new_id = new[t.field("id").address]
            if new_id != s.get("id") and new_id in self._servos:
                return ERRBIT_RANGE, None  # the emulator refuses to create an id clash
        return 0, new

    def _commit(self, s: _Servo, new: bytearray, address: int, end: int) -> None:
        old_id = s.get("id")
        s.mem = new
        written = {f.name for f in s.table.fields_in(address, end)}
        if "torque_limit" in written and s.get("torque_limit") > 0:
            s.overload = False  # "once error conditions are resolved and Torque Limit is changed to non-zero"
        new_id = s.get("id")
        if new_id != old_id:
            del self._servos[old_id]
            self._servos[new_id] = s

    def _write(self, s: _Servo, address: int, data: bytes) -> int:
        err, new = self._check_write(s, address, data)
        if new is not None:
            self._commit(s, new, address, address + len(data))
        return err

    # ------------------------------------------------------------------ packets
    def _answer(self, s: _Servo, error: int, params: bytes = b"") -> tuple[float, bytes]:
        error |= s.conditions()
        if error & s.shutdown and s.table.has("torque_limit"):
            s.put("torque_limit", 0)
        pkt = bytearray(status_packet(s.get("id"), error & 0x7F, params))
        for k, (who, mode) in enumerate(self._corrupt):
            if who is None or who == s.get("id"):
                del self._corrupt[k]
                self.stats["corrupted"] += 1
                if mode == "checksum":
                    pkt[-1] ^= 0xFF
                else:
                    del pkt[-1]
                break
        self.stats["status_packets"] += 1
        self.trace.append(("tx", bytes(pkt)))
        delay = s.get("return_delay_time") * 2e-6 + s.extra_delay_s
        return delay, bytes(pkt)

    def _targets(self, sid: int, protocol: int) -> list[_Servo]:
        if sid == BROADCAST_ID:
            return [s for s in self._servos.values() if not s.absent and s.protocol == protocol]
        s = self._servos.get(sid)
        if s is None or s.absent or s.protocol != protocol:
            if s is not None and s.absent:
                self.stats["dropped"] += 1
            return []
        return [s]

    def _handle_p1(self, sid: int, ins: int, params: bytes, good: bool) -> list[tuple[float, bytes]]:
        targets = self._targets(sid, 1)
        if not targets:
            return []
        for s in targets:
            self._update(s)
        unicast = sid != BROADCAST_ID
        s = targets[0]
        level = s.get("status_return_level")
        out: list[tuple[float, bytes]] = []

        def reply(error: int, data: bytes = b"", *, needs: int = 2) -> None:
            if unicast and (ins == INST_PING or level >= needs):
                out.append(self._answer(s, error, data))

        if not good:
            self.stats["bad_checksums"] += 1
            reply(ERRBIT_CHECKSUM, needs=1 if ins == INST_READ else 2)
            return out
        self.stats["instructions"] += 1
        if ins == INST_PING:
            reply(0)
        elif ins == INST_READ:
            if len(params) != 2:
                reply(ERRBIT_INSTRUCTION, needs=1)
            elif params[1] == 0 or params[0] + params[1] > s.table.memory_size:
                reply(ERRBIT_RANGE, needs=1)
            else:
                self._refresh(s)
                reply(0, bytes(s.mem[params[0] : params[0] + params[1]]), needs=1)
        elif ins in (INST_WRITE, INST_REG_WRITE):
            err = ERRBIT_INSTRUCTION
            for t in targets:
                if len(params) < 2:
                    break
                if ins == INST_WRITE:
                    err = self._write(t, params[0], bytes(params[1:]))
                else:
                    err, new = self._check_write(t, params[0], bytes(params[1:]))
                    if new is not None:
                        t.pending = (params[0], bytes(params[1:]))
            reply(err)
        elif ins == INST_ACTION:
            err = 0
            for t in targets:
                if t.pending is None:
                    err = ERRBIT_INSTRUCTION
                    continue
                address, data = t.pending
                t.pending = None
                self._write(t, address, data)
            reply(err)
        elif ins == INST_RESET:
            reply(0)
            for t in targets:
                self._factory_reset(t)
        elif ins == INST_SYNC_WRITE:
            self._sync_write(sid, params)
        elif ins == INST_BULK_READ:
            pass  # not emulated (MX only): no answer
        else:
            reply(ERRBIT_INSTRUCTION)
        return out

    def _sync_write(self, sid: int, params: bytes) -> None:
        if sid != BROADCAST_ID or len(params) < 2:
            return
        address, length = params[0], params[1]
        body = params[2:]
        if length == 0 or len(body) % (length + 1):
            return  # malformed: real servos ignore it too
        for k in range(0, len(body), length + 1):
            for s in self._targets(body[k], 1) if body[k] != BROADCAST_ID else []:
                self._update(s)
                self._write(s, address, bytes(body[k + 1 : k + 1 + length]))

    def _factory_reset(self, s: _Servo) -> None:
        old_id = s.get("id")
        s.mem = s.table.default_memory()
        ticks = int(round(s.pos))
        s.put("goal_position", ticks)
        if s.table.has("torque_limit"):
            s.put("torque_limit", s.get("max_torque"))
        s.overload, s.pending = False, None
        if 1 not in self._servos or self._servos[1] is s:
            del self._servos[old_id]
            self._servos[1] = s
        else:
            s.put("id", old_id)  # the emulator refuses to create an id clash
        self._refresh(s)

    def _handle_p2(self, packet: bytes) -> list[tuple[float, bytes]]:
        """Protocol 2.0: only PING, answered by servos in Protocol 2.0 mode (MX-64 2.0 firmware)."""
        self.stats["p2_packets"] += 1
        crc = sdk.Protocol2PacketHandler().updateCRC(0, list(packet[:-2]), len(packet) - 2)
        if crc != (packet[-2] | packet[-1] << 8) or packet[7] != INST_PING or packet[4] == BROADCAST_ID:
            return []
        targets = self._targets(packet[4], 2)
        if not targets:
            return []
        s = targets[0]
        t = s.table
        params = [0x00] + list(t.model_number.to_bytes(2, "little")) + [s.get("firmware_version")]
        body = [0xFF, 0xFF, 0xFD, 0x00, packet[4], len(params) + 3, 0x00, _P2_STATUS] + params
        crc = sdk.Protocol2PacketHandler().updateCRC(0, body, len(body))
        self.stats["status_packets"] += 1
        pkt = bytes(body + [crc & 0xFF, crc >> 8])
        self.trace.append(("tx", pkt))
        return [(s.get("return_delay_time") * 2e-6 + s.extra_delay_s, pkt)]

    def _parse(self) -> list[tuple[float, bytes]]:
        """Consume complete packets from the receive buffer."""
        out: list[tuple[float, bytes]] = []
        rx = self._rx
        while True:
            start = rx.find(b"\xff\xff")
            if start < 0:
                del rx[: len(rx) - 1 if rx.endswith(b"\xff") else len(rx)]  # keep a trailing FF
                break
            del rx[:start]
            if len(rx) < 4:
                break
            if rx[2] == 0xFF:
                del rx[0]  # FF FF FF: the header is the last two
                continue
            if rx[2] == 0xFD and rx[3] == 0x00:  # Protocol 2.0 header FF FF FD 00
                if len(rx) < 7:
                    break
                total = 7 + (rx[5] | rx[6] << 8)
                if total > 1024:
                    del rx[0]
                    continue
                if len(rx) < total:
                    break
                self.trace.append(("rx", bytes(rx[:total])))
                out += self._handle_p2(bytes(rx[:total]))
                del rx[:total]
                continue
            length = rx[3]
            if length < 2:
                del rx[:2]
                continue
            total = length + 4
            if len(rx) < total:
                break
            pkt = bytes(rx[:total])
            del rx[:total]
            self.trace.append(("rx", pkt))
            good = checksum(pkt[2:-1]) == pkt[-1]
            for k, who in enumerate(self._damage):
                if good and (who is None or who == pkt[2]):
                    del self._damage[k]
                    good = False
                    break
            out += self._handle_p1(pkt[2], pkt[4], pkt[5:-1], good)
        self._rx_since = time.monotonic() if rx else None
        return out

    # ------------------------------------------------------------------ PtyDevice hooks
    def on_bytes(self, data: bytes) -> None:
        with self._lock:
            self._rx += data
            answers = self._parse()
        self._send(answers)

    def on_idle(self) -> None:
        now = time.monotonic()
        with self._lock:
            due = [p for t, p in self._queue if t <= now]
            self._queue = [(t, p) for t, p in self._queue if t > now]
            answers: list[tuple[float, bytes]] = []
            if self._rx_since is not None and now - self._rx_since > _RX_STALE_S:
                del self._rx[0]  # a packet that never completed: resynchronise
                answers = self._parse()
        for p in due:
            self.write(p)
        self._send(answers)

    def _send(self, answers: list[tuple[float, bytes]]) -> None:
        t0 = time.monotonic()
        for delay, pkt in answers:
            if delay < _INLINE_DELAY_S:
                # The servo's return delay (500 us by factory): the host is waiting on a
                # half-duplex bus anyway, so the device thread simply waits too.
                wait = t0 + delay - time.monotonic()
                if wait > 0:
                    time.sleep(wait)
                self.write(pkt)
            else:
                with self._lock:
                    self._queue.append((t0 + delay, pkt))
