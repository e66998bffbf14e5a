import pytest

from laserkit.devices.transport import open_serial
from laserkit.errors import DeviceError
from laserkit.sim.pty_device import PtyDevice


class Upper(PtyDevice):
    def on_bytes(self, data: bytes) -> None:
        self.write(data.upper())


def test_pty_device_answers_through_serial_for_url():
    with Upper() as dev:
        port = open_serial(dev.port, 1_000_000, timeout_s=1.0)
        try:
            port.write(b"ping\n")
            assert port.readline() == b"PING\n"
        finally:
            port.close()
    assert dev.error is None


def test_loop_url():
    port = open_serial("loop://", timeout_s=0.1)
    port.write(b"abc")
    assert port.read(3) == b"abc"
    port.close()


def test_missing_port_is_a_device_error():
    with pytest.raises(DeviceError, match="/dev/nonexistent-laserkit"):
        open_serial("/dev/nonexistent-laserkit")
