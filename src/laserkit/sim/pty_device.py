"""Emulated devices on real pseudo-terminals.

An emulated device owns the master side of a pty; client code (the real ``dynamixel-sdk``, our
ABB link) opens the slave side by its path exactly as it would open ``/dev/ttyUSB0``. A
background thread reads what the client writes and hands it to :meth:`PtyDevice.on_bytes`,
which answers with :meth:`PtyDevice.write`.
"""

from __future__ import annotations

import os
import select
import threading
import tty
from types import TracebackType

__all__ = ["PtyDevice"]


class PtyDevice:
    """Base class of emulated serial devices.

    Subclasses implement :meth:`on_bytes`. Use as a context manager, or call :meth:`start` and
    :meth:`stop`. ``port`` is the path clients open.
    """

    def __init__(self) -> None:
        self._master, self._slave = os.openpty()
        tty.setraw(self._master)
        tty.setraw(self._slave)
        self.port = os.ttyname(self._slave)
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._write_lock = threading.Lock()
        self.error: BaseException | None = None

    # -- to implement -------------------------------------------------------------------
    def on_bytes(self, data: bytes) -> None:  # pragma: no cover - abstract
        """Called from the device thread with every chunk of bytes the client wrote."""
        raise NotImplementedError

    def on_idle(self) -> None:
        """Called from the device thread about every 2 ms when nothing arrives (timers, motion)."""

    # -- plumbing ------------------------------------------------------------------------
    def write(self, data: bytes) -> None:
        """Send bytes to the client."""
        with self._write_lock:
            view = memoryview(data)
            while view:
                n = os.write(self._master, view)
                view = view[n:]

    def start(self) -> PtyDevice:
        if self._thread is None:
            self._thread = threading.Thread(target=self._run, name=type(self).__name__, daemon=True)
            self._thread.start()
        return self

    def stop(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        for fd in (self._master, self._slave):
            try:
                os.close(fd)
            except OSError:
                pass
        self._master = self._slave = -1

    def _run(self) -> None:
        try:
            while not self._stop.is_set():
                ready, _, _ = select.select([self._master], [], [], 0.002)
                if ready:
                    try:
                        data = os.read(self._master, 4096)
                    except OSError:
                        break
                    if data:
                        self.on_bytes(data)
                else:
                    self.on_idle()
        except BaseException as exc:  # surfaced to tests through .error
            self.error = exc

    def __enter__(self) -> PtyDevice:
        return self.start()

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        self.stop()
