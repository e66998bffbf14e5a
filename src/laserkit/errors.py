"""The laserkit exception hierarchy.

Every error laserkit raises on purpose derives from :class:`LaserkitError`, so a caller
can catch all of them at once; the CLI maps the families to exit codes (DESIGN.md):

====================  =========  ==============================================
class                 exit code  meaning
====================  =========  ==============================================
InputError            2          bad file, bad shape, bad value
CalibrationError      3          a calibration could not be computed
EstimationError       3          not enough data, degenerate geometry, ambiguity
DeviceError           4          a device failed (timeouts, protocol errors)
====================  =========  ==============================================
"""

from __future__ import annotations

__all__ = [
    "LaserkitError",
    "InputError",
    "CalibrationError",
    "EstimationError",
    "DeviceError",
    "DeviceTimeoutError",
    "ProtocolError",
]


class LaserkitError(Exception):
    """Base class of every error laserkit raises on purpose."""


class InputError(LaserkitError, ValueError):
    """Bad input: a file, key, shape or value that is not what was expected.

    The message names what was wrong: the file and key, or the shape expected and got.
    """


class CalibrationError(LaserkitError):
    """A calibration could not be computed from the data given (says why)."""


class EstimationError(LaserkitError):
    """An estimate could not be made: not enough data, degenerate geometry or ambiguity."""


class DeviceError(LaserkitError, OSError):
    """A device (serial port, servo, robot controller, camera) failed."""


class DeviceTimeoutError(DeviceError, TimeoutError):
    """A device did not answer within its time limit."""


class ProtocolError(DeviceError):
    """A device answered, but not according to its protocol (checksum, framing, error bits)."""
