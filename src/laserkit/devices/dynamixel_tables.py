"""Dynamixel Protocol 1.0 definitions: control tables, units, error bits and their exceptions.

One :class:`ControlTable` per model, transcribed from the ROBOTIS e-manual:

=============  =====  ========  ==================================================
model          code   protocol  status
=============  =====  ========  ==================================================
AX-12 / AX-12A   12   1.0       supported (0..1023 ticks over 300 deg, centre 512)
MX-64 (1.0)     310   1.0       supported (0..4095 ticks over 360 deg, centre 2048)
MX-64 (2.0)     311   2.0       recognised and refused (other control table)
=============  =====  ========  ==================================================

The exceptions for status-packet error bits (:class:`ServoError` and one subclass per bit) and
the :class:`ServoStatus` value live here too; :mod:`laserkit.devices.dynamixel` re-exports them.

The same tables drive :mod:`laserkit.devices.dynamixel` (the driver) and
:mod:`laserkit.sim.dynamixel_bus` (the emulator); the tests check addresses and packets against
literal values from the e-manual so that a mistake here cannot hide behind that symmetry.

Angle convention: ``angle_rad = (ticks - centre_tick) * rad_per_tick``, positive counter-clockwise
seen from the horn (ticks grow CCW). One tick is ``range_deg / ticks`` (300/1024 deg for the AX,
360/4096 deg for the MX), so the centre tick is exactly 0 rad.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike, NDArray

from laserkit.errors import InputError, ProtocolError

__all__ = [
    "Field",
    "ControlTable",
    "AX_12A",
    "MX_64",
    "MX_64_2",
    "TABLES",
    "ERROR_BITS",
    "ERRBIT_VOLTAGE",
    "ERRBIT_ANGLE",
    "ERRBIT_OVERHEAT",
    "ERRBIT_RANGE",
    "ERRBIT_CHECKSUM",
    "ERRBIT_OVERLOAD",
    "ERRBIT_INSTRUCTION",
    "error_bit_names",
    "check_servo_id",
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
]

# Status packet error byte, Protocol 1.0 (e-manual "Protocol 1.0 / Status Packet / Error").
ERRBIT_VOLTAGE = 0x01
ERRBIT_ANGLE = 0x02
ERRBIT_OVERHEAT = 0x04
ERRBIT_RANGE = 0x08
ERRBIT_CHECKSUM = 0x10
ERRBIT_OVERLOAD = 0x20
ERRBIT_INSTRUCTION = 0x40

#: bit -> name, in bit order.
ERROR_BITS: dict[int, str] = {
    ERRBIT_VOLTAGE: "input voltage",
    ERRBIT_ANGLE: "angle limit",
    ERRBIT_OVERHEAT: "overheating",
    ERRBIT_RANGE: "range",
    ERRBIT_CHECKSUM: "checksum",
    ERRBIT_OVERLOAD: "overload",
    ERRBIT_INSTRUCTION: "instruction",
}

_DIRECTION_BIT = 0x400  # bit 10 of present speed / present load / wheel-mode speed: 1 = CW


def error_bit_names(error: int) -> tuple[str, ...]:
    """Names of the bits set in a Protocol 1.0 error byte, in bit order."""
    return tuple(name for bit, name in ERROR_BITS.items() if error & bit)


@dataclass(frozen=True)
class Field:
    """One item of a control table.

    Parameters
    ----------
    name : str
        snake_case name (``"goal_position"``).
    address : int
        First byte.
    size : int
        1, 2 or 4 bytes, little endian.
    writable : bool
        False for read-only items (model number, present values, ...).
    eeprom : bool
        True for the EEPROM area (kept over power cycles, locked by ``lock``).
    default : int
        Initial value (for the emulator; ``-1`` where the e-manual gives none and the value is
        derived at power-up, e.g. goal position = present position).
    lo, hi : int
        Valid range for writing, inclusive.
    """

    name: str
    address: int
    size: int
    writable: bool
    eeprom: bool
    default: int
    lo: int = 0
    hi: int = 0

    def __post_init__(self) -> None:
        if self.size not in (1, 2, 4):
            raise InputError(f"control table field {self.name}: size must be 1, 2 or 4, got {self.size}")
        if self.address < 0:
            raise InputError(f"control table field {self.name}: negative address {self.address}")
        if self.writable and not self.lo <= self.hi:
            raise InputError(f"control table field {self.name}: empty range [{self.lo}, {self.hi}]")

    @property
    def end(self) -> int:
        """One past the last byte."""
        return self.address + self.size


def _f(name: str, address: int, size: int, access: str, area: str, default: int, lo: int = 0, hi: int = 0) -> Field:
    return Field(name, address, size, access == "RW", area == "EEPROM", default, lo, hi)


@dataclass(frozen=True)
class ControlTable:
    """Control table and units of one Dynamixel model.

    Parameters
    ----------
    model_number : int
        Value of the model number item (address 0).
    name : str
        Model name.
    protocol : float
        1.0 or 2.0 (the packet protocol the firmware speaks by default).
    fields : tuple of Field
        The items, sorted by address.
    memory_size : int
        Bytes of the table (one past the last item).
    ticks : int
        Position resolution in joint mode: positions are ``0 .. ticks - 1``.
    range_deg : float
        Angle spanned by ``ticks`` ticks, degrees.
    centre_tick : int
        Tick of the 0 rad position.
    speed_unit_rpm : float
        rpm per unit of moving speed and present speed (joint mode).
    no_load_rpm : float
        No-load speed at 12 V, rpm: what moving speed 0 ("no speed control") gives, and the
        ceiling of any moving speed.
    supported : bool
        Whether the driver can operate this model (False: recognised only).
    """

    model_number: int
    name: str
    protocol: float
    fields: tuple[Field, ...] = field(repr=False)
    ticks: int
    range_deg: float
    centre_tick: int
    speed_unit_rpm: float
    no_load_rpm: float
    supported: bool = True

    def __post_init__(self) -> None:
        fs = tuple(sorted(self.fields, key=lambda f: f.address))
        for a, b in zip(fs, fs[1:], strict=False):
            if b.address < a.end:
                raise InputError(f"{self.name} control table: {a.name} and {b.name} overlap")
        object.__setattr__(self, "fields", fs)
        object.__setattr__(self, "_by_name", {f.name: f for f in fs})

    # ------------------------------------------------------------------ items
    @property
    def memory_size(self) -> int:
        """Bytes of the table (one past the last item)."""
        return self.fields[-1].end

    def field(self, name: str) -> Field:
        """The item called ``name``; InputError listing the valid names otherwise."""
        by_name: dict[str, Field] = object.__getattribute__(self, "_by_name")
        try:
            return by_name[name]
        except KeyError:
            raise InputError(f"{self.name} has no control table item {name!r}; valid: {', '.join(by_name)}") from None

    def has(self, name: str) -> bool:
        return name in object.__getattribute__(self, "_by_name")

    def fields_in(self, start: int, end: int) -> list[Field]:
        """Items overlapping the byte range ``[start, end)``."""
        return [f for f in self.fields if f.address < end and f.end > start]

    def default_memory(self) -> bytearray:
        """The table as it is after power-up, ``memory_size`` bytes (emulator use).

        Items without a factory value (``default == -1``) are left 0; the emulator sets them.
        """
        mem = bytearray(self.memory_size)
        for f in self.fields:
            if f.default >= 0:
                mem[f.address : f.end] = int(f.default).to_bytes(f.size, "little")
        return mem

    # ------------------------------------------------------------------ units
    @property
    def rad_per_tick(self) -> float:
        """Radians per position tick."""
        return float(np.radians(self.range_deg) / self.ticks)

    @property
    def ticks_per_rev(self) -> float:
        """Position ticks per full revolution (1228.8 for the AX, 4096 for the MX)."""
        return self.ticks * 360.0 / self.range_deg

    @property
    def max_speed_rad_s(self) -> float:
        """No-load speed, rad/s (moving speed 0 or anything faster gives this)."""
        return self.no_load_rpm * 2.0 * np.pi / 60.0

    @property
    def angle_range_rad(self) -> tuple[float, float]:
        """(angle of tick 0, angle of the last tick), rad."""
        return float(self.ticks_to_angle(0)), float(self.ticks_to_angle(self.ticks - 1))

    def angle_to_ticks(self, angle_rad: ArrayLike) -> NDArray[np.int64]:
        """Angles to goal-position ticks (nearest tick).

        Parameters
        ----------
        angle_rad : array_like, any shape
            rad, 0 at the centre tick, positive CCW.

        Returns
        -------
        ndarray of int64, same shape
            Ticks in ``0 .. ticks - 1``.

        Raises
        ------
        InputError
            An angle is not finite or outside the servo's range.
        """
        a = np.asarray(angle_rad, dtype=np.float64)
        if not np.all(np.isfinite(a)):
            raise InputError(f"{self.name}: angles must be finite, got {a}")
        t = np.rint(a / self.rad_per_tick + self.centre_tick).astype(np.int64)
        bad = (t < 0) | (t > self.ticks - 1)
        if np.any(bad):
            lo, hi = self.angle_range_rad
            raise InputError(
                f"{self.name}: angle {np.degrees(a[bad]).ravel()[0]:.2f} deg is outside the servo range "
                f"[{np.degrees(lo):.2f}, {np.degrees(hi):.2f}] deg"
            )
        return t

    def ticks_to_angle(self, ticks: ArrayLike) -> float | NDArray[np.float64]:
        """Position ticks to angles, rad (a float for a scalar, else an array of the same shape)."""
        a = (np.asarray(ticks, dtype=np.float64) - self.centre_tick) * self.rad_per_tick
        return float(a) if a.ndim == 0 else a

    def speed_to_units(self, speed_rad_s: float | None) -> int:
        """Moving speed (joint mode) in register units.

        Parameters
        ----------
        speed_rad_s : float or None
            Speed limit of the move, rad/s (> 0). None: as fast as the servo can (register 0).

        Returns
        -------
        int
            1 .. 1023 (or 0 for None). Speeds above the no-load speed are accepted; the servo
            cannot exceed its no-load speed anyway.

        Raises
        ------
        InputError
            Not finite, not positive, or above what the register can express.
        """
        if speed_rad_s is None:
            return 0
        s = float(speed_rad_s)
        if not np.isfinite(s) or s <= 0:
            raise InputError(f"{self.name}: speed_rad_s must be > 0 (or None for maximum), got {speed_rad_s!r}")
        units = int(round(s * 60.0 / (2.0 * np.pi) / self.speed_unit_rpm))
        if units > 1023:
            top = 1023 * self.speed_unit_rpm * 2 * np.pi / 60
            raise InputError(f"{self.name}: speed {s:.3f} rad/s exceeds the register maximum {top:.3f} rad/s")
        return max(units, 1)

    def units_to_speed(self, units: int, *, signed: bool = True) -> float:
        """Present speed (or moving speed) register to rad/s.

        With ``signed`` the direction bit (bit 10, 1 = CW) gives a negative speed; moving speed 0
        is *not* translated to the no-load speed here (see :attr:`max_speed_rad_s`).
        """
        u = int(units)
        mag = u & 0x3FF
        sign = -1.0 if (signed and u & _DIRECTION_BIT) else 1.0
        return sign * mag * self.speed_unit_rpm * 2.0 * np.pi / 60.0

    @staticmethod
    def load_to_fraction(units: int) -> float:
        """Present load register to a signed fraction of the maximum torque (+ CCW, - CW)."""
        u = int(units)
        mag = (u & 0x3FF) / 1023.0
        return -mag if u & _DIRECTION_BIT else mag

    @staticmethod
    def fraction_to_load(fraction: float) -> int:
        """Signed load fraction (+ CCW) to the present-load register (emulator use)."""
        mag = min(int(round(abs(fraction) * 1023.0)), 1023)
        return mag | (_DIRECTION_BIT if fraction < 0 and mag else 0)


# ---------------------------------------------------------------------------- AX-12 / AX-12A
# e-manual docs/en/dxl/ax/ax-12a: control table of EEPROM and RAM areas; ranges from the AX-12
# user's manual table "Control Table Data Range and Length for Writing".
AX_12A = ControlTable(
    model_number=12,
    name="AX-12A",
    protocol=1.0,
    fields=(
        _f("model_number", 0, 2, "R", "EEPROM", 12),
        _f("firmware_version", 2, 1, "R", "EEPROM", 24),
        _f("id", 3, 1, "RW", "EEPROM", 1, 0, 253),
        _f("baud_rate", 4, 1, "RW", "EEPROM", 1, 0, 254),
        _f("return_delay_time", 5, 1, "RW", "EEPROM", 250, 0, 254),
        _f("cw_angle_limit", 6, 2, "RW", "EEPROM", 0, 0, 1023),
        _f("ccw_angle_limit", 8, 2, "RW", "EEPROM", 1023, 0, 1023),
        _f("temperature_limit", 11, 1, "RW", "EEPROM", 70, 0, 150),
        _f("min_voltage_limit", 12, 1, "RW", "EEPROM", 60, 50, 250),
        _f("max_voltage_limit", 13, 1, "RW", "EEPROM", 140, 50, 250),
        _f("max_torque", 14, 2, "RW", "EEPROM", 1023, 0, 1023),
        _f("status_return_level", 16, 1, "RW", "EEPROM", 2, 0, 2),
        _f("alarm_led", 17, 1, "RW", "EEPROM", 36, 0, 127),
        _f("shutdown", 18, 1, "RW", "EEPROM", 36, 0, 127),
        _f("torque_enable", 24, 1, "RW", "RAM", 0, 0, 1),
        _f("led", 25, 1, "RW", "RAM", 0, 0, 1),
        _f("cw_compliance_margin", 26, 1, "RW", "RAM", 1, 0, 255),
        _f("ccw_compliance_margin", 27, 1, "RW", "RAM", 1, 0, 255),
        _f("cw_compliance_slope", 28, 1, "RW", "RAM", 32, 0, 254),
        _f("ccw_compliance_slope", 29, 1, "RW", "RAM", 32, 0, 254),
        _f("goal_position", 30, 2, "RW", "RAM", -1, 0, 1023),
        _f("moving_speed", 32, 2, "RW", "RAM", 0, 0, 2047),
        _f("torque_limit", 34, 2, "RW", "RAM", -1, 0, 1023),
        _f("present_position", 36, 2, "R", "RAM", -1),
        _f("present_speed", 38, 2, "R", "RAM", 0),
        _f("present_load", 40, 2, "R", "RAM", 0),
        _f("present_voltage", 42, 1, "R", "RAM", -1),
        _f("present_temperature", 43, 1, "R", "RAM", -1),
        _f("registered", 44, 1, "R", "RAM", 0),
        _f("moving", 46, 1, "R", "RAM", 0),
        _f("lock", 47, 1, "RW", "RAM", 0, 0, 1),
        _f("punch", 48, 2, "RW", "RAM", 32, 0, 1023),
    ),
    ticks=1024,
    range_deg=300.0,
    centre_tick=512,
    speed_unit_rpm=0.111,
    no_load_rpm=59.0,
)

# ---------------------------------------------------------------------------- MX-64 (Protocol 1.0 firmware)
# e-manual docs/en/dxl/mx/mx-64 (MX-64T/R/AT/AR).
MX_64 = ControlTable(
    model_number=310,
    name="MX-64",
    protocol=1.0,
    fields=(
        _f("model_number", 0, 2, "R", "EEPROM", 310),
        _f("firmware_version", 2, 1, "R", "EEPROM", 38),
        _f("id", 3, 1, "RW", "EEPROM", 1, 0, 253),
        _f("baud_rate", 4, 1, "RW", "EEPROM", 34, 0, 254),
        _f("return_delay_time", 5, 1, "RW", "EEPROM", 250, 0, 254),
        _f("cw_angle_limit", 6, 2, "RW", "EEPROM", 0, 0, 4095),
        _f("ccw_angle_limit", 8, 2, "RW", "EEPROM", 4095, 0, 4095),
        _f("temperature_limit", 11, 1, "RW", "EEPROM", 80, 0, 99),
        _f("min_voltage_limit", 12, 1, "RW", "EEPROM", 60, 50, 160),
        _f("max_voltage_limit", 13, 1, "RW", "EEPROM", 160, 50, 160),
        _f("max_torque", 14, 2, "RW", "EEPROM", 1023, 0, 1023),
        _f("status_return_level", 16, 1, "RW", "EEPROM", 2, 0, 2),
        _f("alarm_led", 17, 1, "RW", "EEPROM", 36, 0, 127),
        _f("shutdown", 18, 1, "RW", "EEPROM", 36, 0, 127),
        _f("multi_turn_offset", 20, 2, "RW", "EEPROM", 0, 0, 0xFFFF),
        _f("resolution_divider", 22, 1, "RW", "EEPROM", 1, 1, 4),
        _f("torque_enable", 24, 1, "RW", "RAM", 0, 0, 1),
        _f("led", 25, 1, "RW", "RAM", 0, 0, 1),
        _f("d_gain", 26, 1, "RW", "RAM", 0, 0, 254),
        _f("i_gain", 27, 1, "RW", "RAM", 0, 0, 254),
        _f("p_gain", 28, 1, "RW", "RAM", 32, 0, 254),
        _f("goal_position", 30, 2, "RW", "RAM", -1, 0, 4095),
        _f("moving_speed", 32, 2, "RW", "RAM", 0, 0, 2047),
        _f("torque_limit", 34, 2, "RW", "RAM", -1, 0, 1023),
        _f("present_position", 36, 2, "R", "RAM", -1),
        _f("present_speed", 38, 2, "R", "RAM", 0),
        _f("present_load", 40, 2, "R", "RAM", 0),
        _f("present_voltage", 42, 1, "R", "RAM", -1),
        _f("present_temperature", 43, 1, "R", "RAM", -1),
        _f("registered", 44, 1, "R", "RAM", 0),
        _f("moving", 46, 1, "R", "RAM", 0),
        _f("lock", 47, 1, "RW", "RAM", 0, 0, 1),
        _f("punch", 48, 2, "RW", "RAM", 0, 0, 1023),
        _f("realtime_tick", 50, 2, "R", "RAM", 0),
        _f("current", 68, 2, "RW", "RAM", 2048, 0, 4095),
        _f("torque_ctrl_mode_enable", 70, 1, "RW", "RAM", 0, 0, 1),
        _f("goal_torque", 71, 2, "RW", "RAM", 0, 0, 2047),
        _f("goal_acceleration", 73, 1, "RW", "RAM", 0, 0, 254),
    ),
    ticks=4096,
    range_deg=360.0,
    centre_tick=2048,
    speed_unit_rpm=0.114,
    no_load_rpm=63.0,
)

# ---------------------------------------------------------------------------- MX-64 (2.0 firmware)
# e-manual docs/en/dxl/mx/mx-64-2. Only the items needed to recognise the servo (and for the
# emulator to answer a Protocol 2.0 PING or a Protocol 1.0 READ of the model number when
# Protocol Type (13) is 1); laserkit does not drive this control table.
MX_64_2 = ControlTable(
    model_number=311,
    name="MX-64(2.0)",
    protocol=2.0,
    fields=(
        _f("model_number", 0, 2, "R", "EEPROM", 311),
        _f("model_information", 2, 4, "R", "EEPROM", 0),
        _f("firmware_version", 6, 1, "R", "EEPROM", 45),
        _f("id", 7, 1, "RW", "EEPROM", 1, 0, 252),
        _f("baud_rate", 8, 1, "RW", "EEPROM", 1, 0, 7),
        _f("return_delay_time", 9, 1, "RW", "EEPROM", 250, 0, 254),
        _f("drive_mode", 10, 1, "RW", "EEPROM", 0, 0, 5),
        _f("operating_mode", 11, 1, "RW", "EEPROM", 3, 0, 16),
        _f("secondary_id", 12, 1, "RW", "EEPROM", 255, 0, 255),
        _f("protocol_type", 13, 1, "RW", "EEPROM", 2, 1, 2),
        _f("torque_enable", 64, 1, "RW", "RAM", 0, 0, 1),
        _f("led", 65, 1, "RW", "RAM", 0, 0, 1),
        _f("status_return_level", 68, 1, "RW", "RAM", 2, 0, 2),
        _f("registered", 69, 1, "R", "RAM", 0),
        _f("hardware_error_status", 70, 1, "R", "RAM", 0),
        _f("goal_position", 116, 4, "RW", "RAM", 2048, 0, 4095),
        _f("moving", 122, 1, "R", "RAM", 0),
        _f("present_position", 132, 4, "R", "RAM", 2048),
        _f("present_input_voltage", 144, 2, "R", "RAM", 120),
        _f("present_temperature", 146, 1, "R", "RAM", 30),
    ),
    ticks=4096,
    range_deg=360.0,
    centre_tick=2048,
    speed_unit_rpm=0.229,
    no_load_rpm=63.0,
    supported=False,
)

#: model number -> table.
TABLES: dict[int, ControlTable] = {t.model_number: t for t in (AX_12A, MX_64, MX_64_2)}


# ---------------------------------------------------------------------------- ids
_MAX_ID = 253
_ALL_BITS = 0x7F


def check_servo_id(servo_id: object) -> int:
    """The id as an int; InputError unless it is an integer in 0..253."""
    if not isinstance(servo_id, (int, np.integer)) or isinstance(servo_id, bool) or not 0 <= servo_id <= _MAX_ID:
        raise InputError(f"servo id must be an integer in 0..{_MAX_ID}, got {servo_id!r}")
    return int(servo_id)


# ---------------------------------------------------------------------------- errors
class ServoError(ProtocolError):
    """A servo answered with error bits set in its status packet.

    Attributes
    ----------
    servo_id : int
    error_byte : int
        The status packet's error byte.
    bits : tuple of str
        Names of the bits set (``"overload"``, ``"angle limit"``, ...).
    """

    def __init__(self, message: str, *, servo_id: int, error_byte: int) -> None:
        super().__init__(message)
        self.servo_id = servo_id
        self.error_byte = error_byte
        self.bits = error_bit_names(error_byte)


class ServoInputVoltageError(ServoError):
    """Bit 0: the supply voltage is outside the servo's voltage limits."""


class ServoAngleLimitError(ServoError):
    """Bit 1: a goal position outside the CW/CCW angle limits was written."""


class ServoOverheatingError(ServoError):
    """Bit 2: the internal temperature exceeds the temperature limit."""


class ServoRangeError(ServoError):
    """Bit 3: a written value is outside the item's range (or the item is read-only/locked)."""


class ServoChecksumError(ServoError):
    """Bit 4: the servo received an instruction packet with a bad checksum."""


class ServoOverloadError(ServoError):
    """Bit 5: the load cannot be held with the torque limit (alarm shutdown: torque limit is now 0)."""


class ServoInstructionError(ServoError):
    """Bit 6: undefined instruction, or ACTION without a REG_WRITE."""


_BIT_CLASSES: dict[int, type[ServoError]] = {
    ERRBIT_VOLTAGE: ServoInputVoltageError,
    ERRBIT_ANGLE: ServoAngleLimitError,
    ERRBIT_OVERHEAT: ServoOverheatingError,
    ERRBIT_RANGE: ServoRangeError,
    ERRBIT_CHECKSUM: ServoChecksumError,
    ERRBIT_OVERLOAD: ServoOverloadError,
    ERRBIT_INSTRUCTION: ServoInstructionError,
}
_COMBINED: dict[int, type[ServoError]] = {}

_HINTS = {
    ERRBIT_VOLTAGE: "check the supply voltage against min/max_voltage_limit",
    ERRBIT_ANGLE: "the goal is outside cw/ccw_angle_limit",
    ERRBIT_OVERHEAT: "let the servo cool down, then Servo.recover()",
    ERRBIT_OVERLOAD: "remove the load, then Servo.recover() (alarm shutdown set torque_limit to 0)",
}


def _error_class(error_byte: int) -> type[ServoError]:
    """The ServoError subclass for an error byte: one class per bit, several bits give a class
    deriving from each (``except ServoOverloadError`` catches overload + overheating too)."""
    bits = [b for b in ERROR_BITS if error_byte & b]
    if len(bits) == 1:
        return _BIT_CLASSES[bits[0]]
    if not bits:
        return ServoError
    key = sum(bits)
    if key not in _COMBINED:
        bases = tuple(_BIT_CLASSES[b] for b in bits)
        name = "".join(c.__name__.removeprefix("Servo").removesuffix("Error") for c in bases)
        _COMBINED[key] = type(f"Servo{name}Error", bases, {"__module__": __name__})
    return _COMBINED[key]


def servo_error(servo_id: int, error_byte: int, context: str = "", model: str = "") -> ServoError:
    """The exception for a status packet's error byte (not raised: returned).

    Parameters
    ----------
    servo_id : int
    error_byte : int
        Protocol 1.0 error byte (bits 0..6).
    context : str
        What was being done (``"WRITE goal_position"``).
    model : str
        Model name, for the message.
    """
    names = error_bit_names(error_byte)
    who = f"servo {servo_id}" + (f" ({model})" if model else "")
    msg = f"{who} reported {', '.join(names) or 'no'} error (error byte 0x{error_byte:02X})"
    if context:
        msg += f" on {context}"
    hints = [h for b, h in _HINTS.items() if error_byte & b]
    if hints:
        msg += ": " + "; ".join(hints)
    return _error_class(error_byte)(msg, servo_id=servo_id, error_byte=error_byte)


# ---------------------------------------------------------------------------- status
@dataclass(frozen=True)
class ServoStatus:
    """One servo's state, read in a single transaction (control table addresses 24..46).

    Parameters
    ----------
    servo_id : int
    model : str
    angle_rad : float
        Present position, rad (0 at the centre tick, + CCW).
    goal_angle_rad : float
        Goal position, rad.
    speed_rad_s : float
        Present speed, rad/s (+ CCW).
    load_fraction : float
        Present load, fraction of the maximum torque in [-1, 1] (+ CCW, - CW).
    torque_limit_fraction : float
        Torque limit, fraction of the maximum torque in [0, 1] (0 after an alarm shutdown).
    torque_enabled : bool
    temperature_c : float
        Internal temperature, deg C.
    voltage_v : float
        Supply voltage, V.
    moving : bool
        The servo is moving toward its goal by its own power.
    error_byte : int
        The status packet's error byte.
    errors : tuple of str
        Names of the error bits set (empty when all is well).
    """

    servo_id: int
    model: str
    angle_rad: float
    goal_angle_rad: float
    speed_rad_s: float
    load_fraction: float
    torque_limit_fraction: float
    torque_enabled: bool
    temperature_c: float
    voltage_v: float
    moving: bool
    error_byte: int = 0
    errors: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        check_servo_id(self.servo_id)
        for key in ("angle_rad", "goal_angle_rad", "speed_rad_s", "load_fraction", "torque_limit_fraction",
                    "temperature_c", "voltage_v"):  # fmt: skip
            v = float(getattr(self, key))
            if not math.isfinite(v):
                raise InputError(f"ServoStatus {key}: not finite ({v})")
            object.__setattr__(self, key, v)
        if not -1.0 <= self.load_fraction <= 1.0:
            raise InputError(f"ServoStatus load_fraction must be in [-1, 1], got {self.load_fraction}")
        if not 0.0 <= self.torque_limit_fraction <= 1.0:
            raise InputError(f"ServoStatus torque_limit_fraction must be in [0, 1], got {self.torque_limit_fraction}")
        if not 0 <= self.error_byte <= _ALL_BITS:
            raise InputError(f"ServoStatus error_byte must be in 0..0x7F, got {self.error_byte}")
        object.__setattr__(self, "errors", error_bit_names(self.error_byte))

    @property
    def ok(self) -> bool:
        """No error bit set."""
        return self.error_byte == 0
