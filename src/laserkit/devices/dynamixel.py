"""Dynamixel servos (Protocol 1.0) on the official ``dynamixel-sdk``.

A :class:`DynamixelBus` owns one serial port (a U2D2 / USB2Dynamixel ``/dev/ttyUSB0``, or the
pseudo-terminal of :class:`laserkit.sim.dynamixel_bus.EmulatedDynamixelBus`) and the servos on it::

    with DynamixelBus("/dev/ttyUSB0", 1_000_000) as bus:
        arm = [bus.servo(i) for i in (1, 2, 3)]          # ping, read the model, pick its control table
        bus.set_torque([1, 2, 3], True)
        bus.move_to([1, 2, 3], [0.1, -0.2, 0.3], speed_rad_s=1.0)   # one SYNC_WRITE
        angles_rad = bus.wait_until_stopped([1, 2, 3], timeout_s=5.0)
        status = bus.read_status(2)                       # ServoStatus, error bits included

Units: angles in radians (0 at the centre tick, positive counter-clockwise seen from the horn),
speeds in rad/s, load and torque limit as signed / unsigned fractions of the maximum torque,
temperature in deg C, voltage in V. Models: AX-12/AX-12A (12) and MX-64 with Protocol 1.0
firmware (310). An MX-64 with 2.0 firmware (311) is recognised and refused with a DeviceError
that says how to flash the Protocol 1.0 firmware (see docs/dynamixel.md for why).

Errors: a servo that does not answer raises :class:`~laserkit.errors.DeviceTimeoutError`; a
corrupted status packet is retried ``retries`` times, then raises
:class:`~laserkit.errors.ProtocolError`; error bits in a status packet raise a
:class:`ServoError` subclass per bit (:class:`ServoOverloadError`, :class:`ServoAngleLimitError`,
...) whose message names the servo and the bits. Every transaction is bounded by
``(retries + 1) * (answer_timeout_s + transmission time)``.

Changes to the SDK's behaviour are contained in :class:`_PortHandler` (a subclass used by this
bus only, nothing is patched globally): a configurable answer timeout instead of the fixed
``LATENCY_TIMER`` (16 ms, giving 34 ms, tight on a loaded machine), a monotonic clock instead of
``time.time()``, and waiting in ``select()`` instead of spinning on a non-blocking read.
"""

from __future__ import annotations

import math
import select
import threading
import time
from collections.abc import Callable, Iterable, Sequence
from types import TracebackType
from typing import Any

import dynamixel_sdk as sdk
import numpy as np
import serial
from numpy.typing import ArrayLike, NDArray

from laserkit.devices.dynamixel_tables import (
    ERRBIT_CHECKSUM,
    ERRBIT_OVERHEAT,
    ERRBIT_OVERLOAD,
    ERRBIT_VOLTAGE,
    MX_64_2,
    TABLES,
    ControlTable,
    ServoAngleLimitError,
    ServoChecksumError,
    ServoError,
    ServoInputVoltageError,
    ServoInstructionError,
    ServoOverheatingError,
    ServoOverloadError,
    ServoRangeError,
    ServoStatus,
    check_servo_id,
    servo_error,
)
from laserkit.errors import DeviceError, DeviceTimeoutError, InputError, ProtocolError

__all__ = [
    "DynamixelBus",
    "Servo",
    "ServoStatus",
    "ServoError",
    "ServoInputVoltageError",
    "ServoAngleLimitError",
    "ServoOverheatingError",
    "ServoRangeError",
    "ServoChecksumError",
    "ServoOverloadError",
    "ServoInstructionError",
    "servo_error",
    "SUPPORTED_BAUDRATES",
]

#: Baud rates dynamixel-sdk's PortHandler accepts (``PortHandler.getCFlagBaud``).
SUPPORTED_BAUDRATES = (
    9600, 19200, 38400, 57600, 115200, 230400, 460800, 500000, 576000, 921600,
    1000000, 1152000, 2000000, 2500000, 3000000, 3500000, 4000000,
)  # fmt: skip

_ALL_BITS = 0x7F
#: Bits describing a lasting condition of the servo, reported in every status packet while it lasts.
_CONDITION_BITS = ERRBIT_VOLTAGE | ERRBIT_OVERHEAT | ERRBIT_OVERLOAD
#: Bits about the instruction just sent, reported in its status packet only.
_COMMAND_BITS = _ALL_BITS & ~_CONDITION_BITS
_MAX_ID = 253
# Control table block read by read_status: torque_enable (24) .. moving (46), same on AX-12 and MX-64.
_STATUS_START, _STATUS_END = 24, 47
# EEPROM block read when a servo is attached: model number (0) .. shutdown (18).
_EEPROM_END = 19
# Control table items cached by Servo (item -> attribute).
_CACHED_ITEMS = {
    "cw_angle_limit": "cw_limit_ticks",
    "ccw_angle_limit": "ccw_limit_ticks",
    "max_torque": "max_torque",
    "status_return_level": "status_return_level",
}


# ---------------------------------------------------------------------------- port handler
class _PortHandler(sdk.PortHandler):
    """dynamixel-sdk's PortHandler with three contained changes (this bus only, nothing patched).

    1. ``setPacketTimeout``: the SDK allows ``2 * LATENCY_TIMER + 2`` ms (34 ms, LATENCY_TIMER
       is a module constant) plus the transmission time for a status packet. On a loaded machine
       (or an emulator sharing the CPU) that is tight, so the allowance is ``answer_timeout_ms``.
    2. ``getCurrentTime``: ``time.monotonic()`` instead of ``time.time()``, so that a clock step
       cannot stretch or cut a timeout.
    3. ``readPort``: the SDK opens the port with ``timeout=0`` and spins on non-blocking reads
       until the status packet arrives, burning a core and holding the GIL (which also slows an
       emulator in the same process). When nothing is waiting, we block in ``select()`` until a
       byte arrives or the packet timeout expires, then read what is there, as the SDK expects.
    """

    def __init__(self, port_name: str, answer_timeout_ms: float) -> None:
        super().__init__(port_name)
        self.answer_timeout_ms = float(answer_timeout_ms)

    def getCurrentTime(self) -> float:  # noqa: N802 - SDK name
        return time.monotonic() * 1000.0

    def setPacketTimeout(self, packet_length: int) -> None:  # noqa: N802 - SDK name
        self.packet_start_time = self.getCurrentTime()
        self.packet_timeout = self.tx_time_per_byte * packet_length + self.answer_timeout_ms

    def readPort(self, length: int) -> bytes:  # noqa: N802 - SDK name
        ser = self.ser
        if ser.in_waiting == 0:
            remaining_ms = self.packet_timeout - (self.getCurrentTime() - self.packet_start_time)
            if remaining_ms > 0:
                try:
                    fd = ser.fileno()
                except (AttributeError, OSError, serial.SerialException):  # not a posix port: spin as the SDK does
                    fd = None
                if fd is not None:
                    select.select([fd], [], [], remaining_ms / 1000.0)
        return ser.read(length)

    def drain(self, quiet_s: float, max_s: float) -> int:
        """Discard incoming bytes until the line has been quiet for ``quiet_s`` (at most ``max_s``).

        Used before retrying after a corrupted or mismatched status packet: a late answer to an
        earlier instruction would otherwise be taken for the answer to the next one (the SDK
        flushes its input only before sending). Returns the number of bytes discarded.
        """
        ser = self.ser
        try:
            fd = ser.fileno()
        except (AttributeError, OSError, serial.SerialException):
            fd = None
        dropped = 0
        deadline = time.monotonic() + max_s
        while (left := deadline - time.monotonic()) > 0:
            if fd is not None:
                if not select.select([fd], [], [], min(quiet_s, left))[0]:
                    break
            else:  # pragma: no cover - not a posix port
                time.sleep(min(quiet_s, left))
                if ser.in_waiting == 0:
                    break
            dropped += len(ser.read(max(ser.in_waiting, 1)))
        return dropped


# ---------------------------------------------------------------------------- helpers
def _le(value: int, size: int) -> list[int]:
    return list(int(value).to_bytes(size, "little"))


def _word(data: Sequence[int], offset: int) -> int:
    return int(data[offset]) | (int(data[offset + 1]) << 8)


# ---------------------------------------------------------------------------- servo
class Servo:
    """One servo on a :class:`DynamixelBus` (get it from :meth:`DynamixelBus.servo`).

    The EEPROM values the driver relies on (angle limits, status return level, max torque) are
    read when the servo is attached and cached; :meth:`refresh` reads them again.

    Attributes
    ----------
    id : int
    table : ControlTable
        The model's control table and units.
    """

    def __init__(self, bus: DynamixelBus, servo_id: int, table: ControlTable) -> None:
        self.bus = bus
        self.id = servo_id
        self.table = table
        self.status_return_level = 2
        self.cw_limit_ticks = 0
        self.ccw_limit_ticks = table.ticks - 1
        self.max_torque = 1023

    def __repr__(self) -> str:
        return f"Servo(id={self.id}, model={self.model!r}, port={self.bus.port!r})"

    @property
    def model(self) -> str:
        return self.table.name

    @property
    def model_number(self) -> int:
        return self.table.model_number

    # ------------------------------------------------------------------ cached EEPROM
    def refresh(self) -> None:
        """Read the EEPROM block (addresses 0..18) again and update the cached values.

        Condition error bits (overload, overheating, voltage) do not raise here, so that a servo
        in alarm can still be attached, inspected with :meth:`status` and recovered.
        """
        data = self.bus._read(self, 0, _EEPROM_END, "READ EEPROM 0..18", conditions=False)
        t = self.table
        self.cw_limit_ticks = _word(data, t.field("cw_angle_limit").address)
        self.ccw_limit_ticks = _word(data, t.field("ccw_angle_limit").address)
        self.max_torque = _word(data, t.field("max_torque").address)
        self.status_return_level = int(data[t.field("status_return_level").address])

    @property
    def mode(self) -> str:
        """``"joint"``, ``"wheel"`` (both angle limits 0) or ``"multi-turn"`` (MX: both 4095)."""
        if self.cw_limit_ticks == 0 and self.ccw_limit_ticks == 0:
            return "wheel"
        top = self.table.ticks - 1
        if self.table.ticks == 4096 and self.cw_limit_ticks == top and self.ccw_limit_ticks == top:
            return "multi-turn"
        return "joint"

    @property
    def angle_limits_rad(self) -> tuple[float, float]:
        """(CW limit, CCW limit), rad, as cached."""
        t = self.table
        return float(t.ticks_to_angle(self.cw_limit_ticks)), float(t.ticks_to_angle(self.ccw_limit_ticks))

    def goal_ticks(self, angle_rad: float) -> int:
        """Goal ticks for an angle, checked against the servo range and the cached angle limits.

        Raises
        ------
        InputError
            Outside the range or the limits (nothing is sent).
        DeviceError
            The servo is not in joint mode.
        """
        if self.mode != "joint":
            raise DeviceError(
                f"servo {self.id} ({self.model}) is in {self.mode} mode (cw_angle_limit={self.cw_limit_ticks}, "
                f"ccw_angle_limit={self.ccw_limit_ticks}): set joint-mode limits with Servo.set_angle_limits()"
            )
        ticks = int(self.table.angle_to_ticks(angle_rad))
        if not self.cw_limit_ticks <= ticks <= self.ccw_limit_ticks:
            lo, hi = self.angle_limits_rad
            raise InputError(
                f"servo {self.id} ({self.model}): goal {math.degrees(angle_rad):.2f} deg ({angle_rad:.4f} rad) is "
                f"outside its angle limits [{math.degrees(lo):.2f}, {math.degrees(hi):.2f}] deg"
            )
        return ticks

    # ------------------------------------------------------------------ commands
    def move_to(self, angle_rad: float, speed_rad_s: float | None = None) -> None:
        """Write goal position and moving speed in one WRITE_DATA (the servo's status packet
        reports e.g. an angle-limit error as :class:`ServoAngleLimitError`).

        Parameters
        ----------
        angle_rad : float
            Goal, rad.
        speed_rad_s : float or None
            Speed limit, rad/s; None: as fast as the servo can.
        """
        ticks = self.goal_ticks(angle_rad)
        units = self.table.speed_to_units(speed_rad_s)
        addr = self.table.field("goal_position").address
        self.bus._write(self, addr, _le(ticks, 2) + _le(units, 2), "WRITE goal_position+moving_speed")

    def angle_rad(self) -> float:
        """Present position, rad."""
        f = self.table.field("present_position")
        data = self.bus._read(self, f.address, 2, "READ present_position")
        return float(self.table.ticks_to_angle(_word(data, 0)))

    def status(self) -> ServoStatus:
        """See :meth:`DynamixelBus.read_status`."""
        return self.bus.read_status(self.id)

    def set_torque(self, enabled: bool) -> None:
        """Torque on or off (WRITE_DATA torque_enable)."""
        self.write("torque_enable", 1 if enabled else 0)

    def set_torque_limit(self, fraction: float) -> None:
        """Torque limit as a fraction of the maximum torque, in (0, 1]."""
        f = float(fraction)
        if not math.isfinite(f) or not 0.0 < f <= 1.0:
            raise InputError(f"servo {self.id}: torque limit fraction must be in (0, 1], got {fraction!r}")
        self.write("torque_limit", max(1, int(round(f * 1023))))

    def set_angle_limits(self, cw_rad: float, ccw_rad: float) -> None:
        """Write the CW/CCW angle limits (EEPROM) and update the cache.

        Parameters
        ----------
        cw_rad, ccw_rad : float
            Lowest and highest allowed goal, rad (``cw_rad < ccw_rad``).
        """
        t = self.table
        cw, ccw = (int(v) for v in t.angle_to_ticks([cw_rad, ccw_rad]))
        if not cw < ccw:
            raise InputError(f"servo {self.id}: need cw_rad < ccw_rad, got {cw_rad} and {ccw_rad}")
        addr = t.field("cw_angle_limit").address
        self.bus._write(self, addr, _le(cw, 2) + _le(ccw, 2), "WRITE cw/ccw_angle_limit")
        self.cw_limit_ticks, self.ccw_limit_ticks = cw, ccw

    def recover(self) -> ServoStatus:
        """Recover from an alarm shutdown: torque limit back to max torque, torque on.

        Returns the status read afterwards; error bits of conditions that still hold (the load
        is still too high, still too hot) are in ``status.errors``.
        """
        self.bus._write(self, self.table.field("torque_limit").address, _le(self.max_torque, 2),
                        "WRITE torque_limit", conditions=False)  # fmt: skip
        self.bus._write(self, self.table.field("torque_enable").address, [1], "WRITE torque_enable",
                        conditions=False)  # fmt: skip
        return self.status()

    # ------------------------------------------------------------------ raw items
    def read(self, name: str) -> int:
        """Raw value of a control table item (``"present_temperature"``, ...)."""
        f = self.table.field(name)
        data = self.bus._read(self, f.address, f.size, f"READ {name}")
        return int.from_bytes(bytes(data), "little")

    def write(self, name: str, value: int) -> None:
        """Write a raw value to a control table item, checked against its range first."""
        f = self.table.field(name)
        if not f.writable:
            raise InputError(f"servo {self.id} ({self.model}): {name} is read-only")
        if name == "id":
            raise InputError(f"servo {self.id}: change ids with DynamixelBus.change_id(), not Servo.write('id')")
        if not isinstance(value, (int, np.integer)) or isinstance(value, bool) or not f.lo <= value <= f.hi:
            raise InputError(
                f"servo {self.id} ({self.model}): {name} must be an integer in {f.lo}..{f.hi}, got {value!r}"
            )
        self.bus._write(self, f.address, _le(int(value), f.size), f"WRITE {name}")
        cached = _CACHED_ITEMS.get(name)
        if cached is not None:
            setattr(self, cached, int(value))


# ---------------------------------------------------------------------------- bus
class DynamixelBus:
    """A Dynamixel Protocol 1.0 bus on one serial port.

    Parameters
    ----------
    port : str
        Device path: ``/dev/ttyUSB0`` (U2D2, USB2Dynamixel), ``COM3``, or an emulator's pty.
    baudrate : int
        Bits per second; must match the servos' baud rate item (AX-12 factory: 1 000 000,
        MX-64 factory: 57 600). One of :data:`SUPPORTED_BAUDRATES`.
    answer_timeout_s : float
        Time allowed for a status packet to arrive, on top of its transmission time, seconds.
    retries : int
        Extra attempts after a timeout, a corrupted status packet or a checksum error bit.
    probe_protocol2 : bool
        When a servo does not answer, send one Protocol 2.0 PING to recognise an MX-64 with
        2.0 firmware (and say so) instead of reporting a plain timeout.

    Notes
    -----
    Thread-safe: one transaction at a time (a re-entrant lock). Use as a context manager, or call
    :meth:`open` and :meth:`close`.
    """

    def __init__(
        self,
        port: str,
        baudrate: int = 1_000_000,
        *,
        answer_timeout_s: float = 0.05,
        retries: int = 2,
        probe_protocol2: bool = True,
    ) -> None:
        if not isinstance(port, str) or not port:
            raise InputError(f"DynamixelBus port must be a non-empty string, got {port!r}")
        if not isinstance(baudrate, (int, np.integer)) or isinstance(baudrate, bool) or baudrate <= 0:
            raise InputError(f"DynamixelBus baudrate must be a positive integer, got {baudrate!r}")
        t = float(answer_timeout_s)
        if not math.isfinite(t) or not 0 < t <= 10:
            raise InputError(f"DynamixelBus answer_timeout_s must be in (0, 10] s, got {answer_timeout_s!r}")
        if not isinstance(retries, int) or isinstance(retries, bool) or not 0 <= retries <= 10:
            raise InputError(f"DynamixelBus retries must be an integer in 0..10, got {retries!r}")
        self.port = port
        self.baudrate = int(baudrate)
        self.answer_timeout_s = t
        self.retries = retries
        self.probe_protocol2 = bool(probe_protocol2)
        self._ph = sdk.PacketHandler(1.0)
        self._handler: _PortHandler | None = None
        self._lock = threading.RLock()
        self._servos: dict[int, Servo] = {}

    def __repr__(self) -> str:
        state = "open" if self.is_open else "closed"
        return f"DynamixelBus({self.port!r}, {self.baudrate}, {state}, servos={sorted(self._servos)})"

    # ------------------------------------------------------------------ port
    @property
    def is_open(self) -> bool:
        return self._handler is not None

    def open(self) -> DynamixelBus:
        """Open the port through the SDK's PortHandler.

        Raises
        ------
        DeviceError
            The port cannot be opened or the baud rate is not supported (names the port).
        """
        if self._handler is not None:
            return self
        if self.baudrate not in SUPPORTED_BAUDRATES:
            raise DeviceError(
                f"{self.port}: baud rate {self.baudrate} is not supported by dynamixel-sdk's PortHandler; "
                f"use one of {', '.join(map(str, SUPPORTED_BAUDRATES))}"
            )
        handler = _PortHandler(self.port, self.answer_timeout_s * 1000.0)
        try:
            ok = handler.setBaudRate(self.baudrate)  # opens the port (serial.Serial, timeout=0)
        except (serial.SerialException, OSError, ValueError) as exc:
            raise DeviceError(f"{self.port}: cannot open Dynamixel port at {self.baudrate} baud: {exc}") from None
        if not ok:  # pragma: no cover - baud checked above
            raise DeviceError(f"{self.port}: cannot set baud rate {self.baudrate}")
        self._handler = handler
        return self

    def close(self) -> None:
        """Close the port (servos keep their state; torque is not switched off)."""
        with self._lock:
            if self._handler is not None:
                try:
                    self._handler.closePort()
                except (serial.SerialException, OSError):
                    pass
                self._handler = None
            self._servos.clear()

    def __enter__(self) -> DynamixelBus:
        return self.open()

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    def _port(self) -> _PortHandler:
        if self._handler is None:
            raise DeviceError(f"{self.port}: Dynamixel bus is not open (use 'with DynamixelBus(...)' or .open())")
        return self._handler

    # ------------------------------------------------------------------ transactions
    @property
    def attempt_timeout_s(self) -> float:
        """Upper bound of one attempt of a short transaction (answer timeout + 64 bytes on the wire), s."""
        return self.answer_timeout_s + 64 * 10.0 / self.baudrate

    def _txrx(
        self,
        servo_id: int,
        what: str,
        call: Callable[[_PortHandler], tuple[Any, int, int]],
        *,
        conditions: bool = True,
        expect_len: int | None = None,
        model: str = "",
        retries: int | None = None,
    ) -> tuple[Any, int]:
        """Run one SDK transaction with retries; map the SDK's result codes to our errors.

        ``call(port) -> (value, comm_result, error_byte)``. Returns ``(value, error_byte)``.
        Command bits (angle limit, range, checksum after the retries, instruction) always raise;
        condition bits (voltage, overheating, overload) raise only with ``conditions``.
        """
        n = (self.retries if retries is None else retries) + 1
        raise_bits = _COMMAND_BITS | (_CONDITION_BITS if conditions else 0)
        timeouts = corrupted = 0
        with self._lock:
            port = self._port()
            for attempt in range(n):
                if attempt and corrupted:
                    port.drain(quiet_s=self.answer_timeout_s / 2, max_s=2 * self.answer_timeout_s)
                try:
                    value, result, error = call(port)
                except (serial.SerialException, OSError) as exc:
                    raise DeviceError(
                        f"{self.port}: serial I/O failed during {what} on servo {servo_id}: {exc}"
                    ) from None
                except IndexError:
                    # The SDK's ping / readNByteTxRx index into the data without checking its
                    # length: a late status packet of the same id (no data) makes them raise.
                    value, result, error = None, sdk.COMM_RX_CORRUPT, 0
                finally:
                    port.is_using = False  # the SDK leaves it set when a read raises
                if result == sdk.COMM_SUCCESS:
                    if error & ERRBIT_CHECKSUM and attempt < n - 1:
                        corrupted += 1  # our instruction was damaged on the wire: send it again
                        continue
                    if error & raise_bits:
                        raise servo_error(servo_id, error, what, model)
                    if expect_len is None or len(value) == expect_len:
                        return value, error
                    result = sdk.COMM_RX_CORRUPT  # a stale or foreign packet of the wrong length
                if result == sdk.COMM_RX_TIMEOUT:
                    timeouts += 1
                elif result == sdk.COMM_RX_CORRUPT:
                    corrupted += 1
                else:
                    raise DeviceError(
                        f"{self.port}: {what} on servo {servo_id} failed: {self._ph.getTxRxResult(result)}"
                    )
        who = f"servo {servo_id}" + (f" ({model})" if model else "")
        if corrupted == 0:
            raise DeviceTimeoutError(
                f"{who} on {self.port} did not answer {what} ({n} attempts of {self.answer_timeout_s * 1000:.0f} ms): "
                f"check the id, the baud rate ({self.baudrate}), power and wiring"
            )
        raise ProtocolError(
            f"{who} on {self.port}: corrupted status packet on {what} ({corrupted} corrupted, {timeouts} timed out "
            f"in {n} attempts): check wiring, termination and that no two servos share id {servo_id}"
        )

    def _read(self, servo: Servo, address: int, length: int, what: str, *, conditions: bool = True) -> list[int]:
        return self._read_with_error(servo, address, length, what, conditions=conditions)[0]

    def _read_with_error(
        self, servo: Servo, address: int, length: int, what: str, *, conditions: bool = True
    ) -> tuple[list[int], int]:
        """READ_DATA; returns (bytes, error byte of the status packet)."""
        if servo.status_return_level < 1:
            raise DeviceError(
                f"servo {servo.id} ({servo.model}) has status return level 0 and answers PING only: "
                "write status_return_level 1 or 2 to read it"
            )
        sid = servo.id
        data, error = self._txrx(
            sid, what, lambda p: self._ph.readTxRx(p, sid, address, length),
            conditions=conditions, expect_len=length, model=servo.model,
        )  # fmt: skip
        return [int(b) for b in data], int(error)

    def _write(self, servo: Servo, address: int, data: list[int], what: str, *, conditions: bool = True) -> None:
        sid = servo.id
        if servo.status_return_level >= 2:
            self._txrx(sid, what, lambda p: (None, *self._ph.writeTxRx(p, sid, address, len(data), data)),
                       conditions=conditions, model=servo.model)  # fmt: skip
            return
        # Status return level 0/1: the servo does not answer writes; send once, unconfirmed.
        with self._lock:
            port = self._port()
            try:
                result = self._ph.writeTxOnly(port, sid, address, len(data), data)
            except (serial.SerialException, OSError) as exc:
                raise DeviceError(f"{self.port}: serial I/O failed during {what} on servo {sid}: {exc}") from None
            finally:
                port.is_using = False
        if result != sdk.COMM_SUCCESS:
            raise DeviceError(f"{self.port}: {what} on servo {sid} failed: {self._ph.getTxRxResult(result)}")

    # ------------------------------------------------------------------ discovery
    def ping(self, servo_id: int) -> int:
        """PING a servo and read its model number (the SDK's ``ping``).

        Error bits in the answer are not raised (a servo in overload still answers); see
        :meth:`read_status`.

        Returns
        -------
        int
            The model number (12 AX-12A, 310 MX-64, ...).

        Raises
        ------
        DeviceTimeoutError
            No answer within ``(retries + 1) * attempt_timeout_s`` (plus one PING-only and one
            Protocol 2.0 probe of one attempt each).
        DeviceError
            The servo answers PING but not READ (status return level 0), or it is an MX-64 with
            2.0 firmware (model 311): the message says what to do.
        """
        sid = check_servo_id(servo_id)
        try:
            model, _ = self._txrx(sid, "PING", lambda p: self._ph.ping(p, sid), conditions=False)
        except DeviceTimeoutError as exc:
            self._diagnose_silent(sid, exc)
            raise
        if model == MX_64_2.model_number:
            raise DeviceError(_refuse_mx64_2(sid, self.port, "Protocol 1.0 (its Protocol Type item is 1)"))
        return int(model)

    def _diagnose_silent(self, sid: int, exc: DeviceTimeoutError) -> None:
        """After a ping timeout: does the servo answer a bare PING (status return level 0), or
        Protocol 2.0 (MX-64 with 2.0 firmware)? Raise the more useful error if so."""

        def bare_ping(p: _PortHandler) -> tuple[Any, int, int]:
            return self._ph.txRxPacket(p, [0, 0, sid, 2, sdk.INST_PING, 0])  # HEADER HEADER ID LEN INST CHKSUM

        try:
            self._txrx(sid, "PING (bare)", bare_ping, conditions=False, retries=0)
        except (DeviceTimeoutError, ProtocolError):
            pass
        else:
            raise DeviceError(
                f"servo {sid} on {self.port} answers PING but not READ: its status return level (address 16) is 0; "
                "write 1 or 2 there (e.g. with DYNAMIXEL Wizard 2.0)"
            ) from exc
        if not self.probe_protocol2:
            return
        ph2 = sdk.PacketHandler(2.0)
        try:
            model, _ = self._txrx(sid, "PING (Protocol 2.0)", lambda p: ph2.ping(p, sid), conditions=False, retries=0)
        except (DeviceTimeoutError, ProtocolError):
            return
        if model == MX_64_2.model_number:
            raise DeviceError(_refuse_mx64_2(sid, self.port, "Protocol 2.0")) from exc
        raise DeviceError(
            f"servo {sid} on {self.port} answers Protocol 2.0 only (model {model}); laserkit drives Protocol 1.0 servos"
        ) from exc

    def scan(self, ids: Iterable[int] = range(_MAX_ID + 1)) -> dict[int, int]:
        """PING ids one by one (one attempt each, no Protocol 2.0 probe).

        Returns
        -------
        dict
            id -> model number of the servos that answered. Takes about ``attempt_timeout_s`` per
            absent id (12.7 s for all 254 ids with the default timeout).
        """
        found: dict[int, int] = {}
        for sid in (check_servo_id(i) for i in ids):

            def ping(p: _PortHandler, sid: int = sid) -> tuple[Any, int, int]:
                return self._ph.ping(p, sid)

            try:
                model, _ = self._txrx(sid, "PING", ping, conditions=False, retries=0)
            except (DeviceTimeoutError, ProtocolError):
                continue
            found[sid] = int(model)
        return found

    def servo(self, servo_id: int) -> Servo:
        """The servo with this id, attached on first use.

        Attaching pings it, picks the control table from its model number and reads its EEPROM
        block (angle limits, status return level, max torque).

        Raises
        ------
        DeviceTimeoutError
            It does not answer.
        DeviceError
            Its model is not supported (names the model number and what is supported).
        """
        sid = check_servo_id(servo_id)
        with self._lock:
            if sid in self._servos:
                return self._servos[sid]
            model = self.ping(sid)
            table = TABLES.get(model)
            if table is None or not table.supported:
                supported = ", ".join(f"{t.name} ({t.model_number})" for t in TABLES.values() if t.supported)
                raise DeviceError(
                    f"servo {sid} on {self.port}: model number {model} is not supported (supported: {supported})"
                )
            servo = Servo(self, sid, table)
            servo.refresh()
            self._servos[sid] = servo
            return servo

    def change_id(self, old_id: int, new_id: int) -> Servo:
        """Give a servo a new id (EEPROM item 3) and attach it under that id.

        The WRITE is sent without waiting for its status packet (which may come from either id);
        the line is drained (about ``answer_timeout_s``), then the servo is pinged at its new id.

        Raises
        ------
        DeviceError
            Another servo already answers at ``new_id``.
        DeviceTimeoutError
            The servo does not answer at its new id.
        """
        old, new = check_servo_id(old_id), check_servo_id(new_id)
        with self._lock:
            servo = self.servo(old)
            if new == old:
                return servo
            try:
                model, _ = self._txrx(new, "PING", lambda p: self._ph.ping(p, new), conditions=False, retries=0)
            except (DeviceTimeoutError, ProtocolError):
                pass
            else:
                raise DeviceError(f"{self.port}: id {new} is already taken (model {model}); servo {old} keeps its id")
            port = self._port()
            try:
                result = self._ph.writeTxOnly(port, old, servo.table.field("id").address, 1, [new])
            except (serial.SerialException, OSError) as exc:
                raise DeviceError(f"{self.port}: serial I/O failed during WRITE id on servo {old}: {exc}") from None
            finally:
                port.is_using = False
            if result != sdk.COMM_SUCCESS:
                raise DeviceError(f"{self.port}: WRITE id on servo {old} failed: {self._ph.getTxRxResult(result)}")
            del self._servos[old]
            # swallow the WRITE's status packet (from either id) before talking to the new id
            port.drain(quiet_s=self.answer_timeout_s, max_s=4 * self.answer_timeout_s)
            return self.servo(new)

    @property
    def servos(self) -> dict[int, Servo]:
        """The attached servos by id (a copy)."""
        return dict(self._servos)

    # ------------------------------------------------------------------ group operations
    def _ids(self, ids: int | Iterable[int]) -> list[int]:
        lst = [ids] if isinstance(ids, (int, np.integer)) else list(ids)
        out = [check_servo_id(i) for i in lst]
        if not out:
            raise InputError("no servo ids given")
        if len(set(out)) != len(out):
            raise InputError(f"servo ids must be distinct, got {out}")
        return out

    def move_to(
        self,
        ids: int | Iterable[int],
        angles_rad: ArrayLike,
        speed_rad_s: float | ArrayLike | None = None,
    ) -> None:
        """Move servos together: one SYNC_WRITE of goal position + moving speed (one servo: WRITE).

        Parameters
        ----------
        ids : int or sequence of int, length N
        angles_rad : array_like, shape (N,)
            Goals, rad. Checked against each servo's range and cached angle limits first
            (InputError, nothing sent), because a SYNC_WRITE gets no status packet that could
            report an angle-limit error.
        speed_rad_s : None, float or array_like of shape (N,)
            Speed limits, rad/s; None: as fast as the servos can. Scale the speeds by each
            joint's travel for the joints to arrive together.
        """
        sids = self._ids(ids)
        goals = np.asarray(angles_rad, dtype=np.float64).reshape(-1)
        if goals.shape != (len(sids),):
            raise InputError(f"move_to: angles_rad must have shape ({len(sids)},), got {np.shape(angles_rad)}")
        if speed_rad_s is None or np.ndim(speed_rad_s) == 0:
            speeds: list[float | None] = [None if speed_rad_s is None else float(speed_rad_s)] * len(sids)  # type: ignore[arg-type]
        else:
            arr = np.asarray(speed_rad_s, dtype=np.float64).reshape(-1)
            if arr.shape != (len(sids),):
                raise InputError(
                    f"move_to: speed_rad_s must be None, a scalar or shape ({len(sids)},), got {arr.shape}"
                )
            speeds = [float(v) for v in arr]
        servos = [self.servo(s) for s in sids]
        if len(servos) == 1:
            servos[0].move_to(float(goals[0]), speeds[0])
            return
        params = []
        for s, g, v in zip(servos, goals, speeds, strict=True):
            ticks = s.goal_ticks(float(g))
            units = s.table.speed_to_units(v)
            params.append((s, _le(ticks, 2) + _le(units, 2)))
        self._sync_write(params, "goal_position", 4, "SYNC_WRITE goal_position+moving_speed")

    def _sync_write(self, params: list[tuple[Servo, list[int]]], item: str, length: int, what: str) -> None:
        addresses = {s.table.field(item).address for s, _ in params}
        if len(addresses) != 1:  # pragma: no cover - all supported tables agree
            raise DeviceError(f"{what}: servos disagree on the address of {item}: {sorted(addresses)}")
        with self._lock:
            port = self._port()
            group = sdk.GroupSyncWrite(port, self._ph, addresses.pop(), length)
            for s, data in params:
                if not group.addParam(s.id, data):  # pragma: no cover - ids are distinct, lengths right
                    raise DeviceError(f"{what}: cannot add servo {s.id}")
            try:
                result = group.txPacket()
            except (serial.SerialException, OSError) as exc:
                raise DeviceError(f"{self.port}: serial I/O failed during {what}: {exc}") from None
            finally:
                port.is_using = False
        if result != sdk.COMM_SUCCESS:
            raise DeviceError(f"{self.port}: {what} failed: {self._ph.getTxRxResult(result)}")

    def present_angles(self, ids: int | Iterable[int]) -> NDArray[np.float64]:
        """Present positions, rad, shape (N,) (one READ per servo: Protocol 1.0 has no sync read)."""
        return np.array([self.servo(s).angle_rad() for s in self._ids(ids)], dtype=np.float64)

    def set_torque(self, ids: int | Iterable[int], enabled: bool) -> None:
        """Torque on or off, one confirmed WRITE per servo."""
        for s in self._ids(ids):
            self.servo(s).set_torque(enabled)

    def read_status(self, servo_id: int) -> ServoStatus:
        """Read a servo's state in one READ (addresses 24..46).

        Error bits do not raise here: they are returned in ``ServoStatus.errors`` (a servo in
        overload or overheating reports it in every status packet).
        """
        s = self.servo(servo_id)
        d, error = self._read_with_error(s, _STATUS_START, _STATUS_END - _STATUS_START, "READ status 24..46",
                                         conditions=False)  # fmt: skip
        t = s.table

        def at(name: str) -> int:
            f = t.field(name)
            off = f.address - _STATUS_START
            return int(d[off]) if f.size == 1 else _word(d, off)

        return ServoStatus(
            servo_id=s.id,
            model=s.model,
            angle_rad=float(t.ticks_to_angle(at("present_position"))),
            goal_angle_rad=float(t.ticks_to_angle(at("goal_position"))),
            speed_rad_s=t.units_to_speed(at("present_speed")),
            load_fraction=t.load_to_fraction(at("present_load")),
            torque_limit_fraction=min(at("torque_limit"), 1023) / 1023.0,
            torque_enabled=bool(at("torque_enable")),
            temperature_c=float(at("present_temperature")),
            voltage_v=at("present_voltage") / 10.0,
            moving=bool(at("moving")),
            error_byte=error & _ALL_BITS,
        )

    def wait_until_stopped(self, ids: int | Iterable[int], timeout_s: float = 5.0) -> NDArray[np.float64]:
        """Poll the ``moving`` flags until all servos have stopped, then return their angles.

        Parameters
        ----------
        ids : int or sequence of int, length N
        timeout_s : float
            Give up after this long, seconds.

        Returns
        -------
        ndarray, shape (N,)
            Present positions, rad.

        Raises
        ------
        DeviceTimeoutError
            Still moving after ``timeout_s`` (names the servos).
        ServoError
            A servo reports an error bit (e.g. overload when it hit something).
        """
        sids = self._ids(ids)
        t = float(timeout_s)
        if not math.isfinite(t) or t <= 0:
            raise InputError(f"wait_until_stopped: timeout_s must be > 0, got {timeout_s!r}")
        deadline = time.monotonic() + t
        pending = list(sids)
        while True:
            pending = [s for s in pending if self.servo(s).read("moving")]
            if not pending:
                return self.present_angles(sids)
            if time.monotonic() > deadline:
                raise DeviceTimeoutError(f"servos {pending} on {self.port} still moving after {t:.2f} s")


def _refuse_mx64_2(sid: int, port: str, how: str) -> str:
    return (
        f"servo {sid} on {port} is an MX-64 with 2.0 firmware (model 311), answering {how}: its control table "
        "differs (goal position at 116, 4 bytes) and laserkit drives MX-64 with Protocol 1.0 firmware only. "
        "Flash the Protocol 1.0 firmware with DYNAMIXEL Wizard 2.0 (Tools > Firmware Recovery, model MX-64, "
        "firmware 'MX-64 Protocol 1.0'), or use an MX-64 sold with Protocol 1.0 firmware"
    )
