"""Serial transports through pyserial's ``serial_for_url``.

A transport is anything pyserial opens from a URL: a device path (``/dev/ttyUSB0``), a
pseudo-terminal of an emulated device (``/dev/pts/5``), ``loop://`` for tests, ``socket://``
for a serial-to-ethernet bridge. Framing and protocols live above this module.
"""

from __future__ import annotations

from typing import Any

from laserkit.errors import DeviceError

__all__ = ["open_serial"]


def open_serial(url: str, baudrate: int = 115200, timeout_s: float | None = 0.1, **kwargs: Any) -> Any:
    """Open a serial port by URL.

    Parameters
    ----------
    url : str
        Device path or pyserial URL.
    baudrate : int
        Bits per second.
    timeout_s : float or None
        Read timeout, seconds (None blocks).
    **kwargs
        Passed to ``serial.serial_for_url`` (bytesize, parity, stopbits, write_timeout, ...).

    Returns
    -------
    serial.SerialBase
        The open port.

    Raises
    ------
    DeviceError
        The port cannot be opened (names the URL and the reason).
    """
    import serial

    try:
        return serial.serial_for_url(url, baudrate=baudrate, timeout=timeout_s, **kwargs)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise DeviceError(f"{url}: cannot open serial port: {exc}") from None
