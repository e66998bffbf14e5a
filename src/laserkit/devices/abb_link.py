"""PC side of the laserkit line protocol to an ABB robot controller over RS-232.

The pickcell PC sends a pick pose to the ABB controller (``docs/rapid/LASERKIT.mod``), waits for
a positive acknowledgement that the data arrived intact, then for the report that the robot is
in position. The protocol is described in ``docs/abb_link.md``; in brief, every message is one
ASCII line of at most 80 bytes (RAPID's string limit)::

    $<seq>,<VERB>[,<arg>...]*<CRC>\\n

``CRC`` is CRC-16/CCITT-FALSE (polynomial 0x1021, initial value 0xFFFF) of the bytes between
``$`` and ``*``, as four upper-case hexadecimal digits. A command gets ``ACK`` (echoing the CRC
of the frame it received and the robot's estimate of the motion time) and then exactly one final
answer, ``DONE`` or ``ERR``; a frame that fails its checksum gets ``NAK``. The robot remembers
the sequence number of the last command it executed, so a retransmitted command is acknowledged
and reported again but never executed twice.

Layers, as in pyserial's ``serial.threaded``: the transport is any pyserial port
(:func:`laserkit.devices.transport.open_serial`, a pty of the emulator, ``loop://``);
:class:`FrameReader` cuts the byte stream into lines, tolerating garbage, partial lines and lost
terminators; :func:`decode_frame` / :func:`encode_frame` check and build single frames;
:class:`AbbLink` runs the commands, retries and timeouts. :class:`AbbLink` is not thread-safe:
use it from one thread.
"""

from __future__ import annotations

import logging
import math
import re
import secrets
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from types import TracebackType
from typing import Any

import numpy as np

from laserkit.devices.abb_frames import (
    HEX4_RE,
    MAX_FRAME_BYTES,
    SEQ_MAX,
    Frame,
    FrameError,
    FrameReader,
    crc16,
    decode_frame,
    encode_frame,
)
from laserkit.devices.transport import open_serial
from laserkit.errors import DeviceError, DeviceTimeoutError, InputError, ProtocolError
from laserkit.geometry.pose import Pose

__all__ = [
    "PROTOCOL_VERSION",
    "MAX_FRAME_BYTES",
    "SEQ_MAX",
    "SPEED_MAX_MM_S",
    "COORD_MAX_MM",
    "DEFAULT_BAUDRATE",
    "crc16",
    "Frame",
    "FrameError",
    "encode_frame",
    "decode_frame",
    "FrameReader",
    "TargetPose",
    "MoveResult",
    "RobotStatus",
    "LinkTiming",
    "LinkStats",
    "AbbCommandError",
    "AbbLink",
]

logger = logging.getLogger(__name__)

PROTOCOL_VERSION = 1
"""Version number the controller reports in its answer to HELLO."""
SPEED_MAX_MM_S = 5000.0
"""Largest TCP speed the protocol carries (the controller clamps to its robot's own maximum)."""
COORD_MAX_MM = 9999.99
"""Largest absolute coordinate the wire format carries (``%.2f``, 8 characters)."""
DEFAULT_BAUDRATE = 19200
"""Bits per second configured for the controller's COM1 in ``docs/rapid/README.md``."""

_READ_TIMEOUT_S = 0.02
_NAME_RE = re.compile(r"[A-Z][A-Z0-9_]{0,15}")
_SESSION_RE = re.compile(r"[0-9A-F]{1,8}")


# ---------------------------------------------------------------------------------- values
def _fmt(value: float, decimals: int) -> str:
    text = f"{value:.{decimals}f}"
    return "0." + "0" * decimals if text.lstrip("-").strip("0.") == "" else text


def _finite(value: Any, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected a number, got {value!r}") from None
    if not math.isfinite(v):
        raise InputError(f"{name}: not finite ({v})")
    return v


@dataclass(frozen=True)
class TargetPose:
    """A pick, approach or place pose of the gripper in the robot base frame.

    The tool axis (tool z) points straight down; the gripper's closing direction (tool x) lies
    in the base xy plane at angle ``rz_rad`` from base x, counter-clockwise about base +z. In
    RAPID this is ``OrientZYX(rz_deg, 0, 180)``. On the wire the angle is in degrees.

    Parameters
    ----------
    x_mm, y_mm, z_mm : float
        TCP position, mm, robot base frame; ``|v| <=`` :data:`COORD_MAX_MM`.
    rz_rad : float
        Heading of the tool x axis about the vertical, radians; wrapped to [-pi, pi).
    """

    x_mm: float
    y_mm: float
    z_mm: float
    rz_rad: float = 0.0

    def __post_init__(self) -> None:
        for key in ("x_mm", "y_mm", "z_mm"):
            v = _finite(getattr(self, key), f"TargetPose {key}")
            if abs(v) > COORD_MAX_MM:
                raise InputError(f"TargetPose {key}: |{v}| exceeds the wire limit of {COORD_MAX_MM} mm")
            object.__setattr__(self, key, v)
        rz = _finite(self.rz_rad, "TargetPose rz_rad")
        object.__setattr__(self, "rz_rad", (rz + math.pi) % (2 * math.pi) - math.pi)

    @property
    def rz_deg(self) -> float:
        """The heading in degrees, [-180, 180)."""
        return math.degrees(self.rz_rad)

    @property
    def position_mm(self) -> np.ndarray:
        """``[x, y, z]``, shape (3,), mm, base frame."""
        return np.array([self.x_mm, self.y_mm, self.z_mm])

    def to_pose(self) -> Pose:
        """The pose ``base_from_tool`` (tool z down, tool x at ``rz_rad``)."""
        c, s = math.cos(self.rz_rad), math.sin(self.rz_rad)
        R = np.array([[c, s, 0.0], [s, -c, 0.0], [0.0, 0.0, -1.0]])  # Rz(rz) @ Rx(pi)
        return Pose.from_rt(R, self.position_mm, "base", "tool")

    @classmethod
    def from_pose(cls, base_from_tool: Pose, *, tol_rad: float = math.radians(1.0)) -> TargetPose:
        """From a pose ``base_from_tool`` whose tool z axis points down (within ``tol_rad``).

        Raises
        ------
        InputError
            The frames are not ``base`` / ``tool``, or the tool axis is tilted more than ``tol_rad``.
        """
        if (base_from_tool.dst, base_from_tool.src) != ("base", "tool"):
            raise InputError(f"TargetPose.from_pose: expected base_from_tool, got {base_from_tool.name}")
        R = base_from_tool.R
        tilt = math.acos(min(1.0, max(-1.0, -R[2, 2])))
        if tilt > tol_rad:
            raise InputError(
                f"TargetPose.from_pose: the tool axis is tilted {math.degrees(tilt):.2f} deg from straight "
                f"down (tolerance {math.degrees(tol_rad):.2f} deg); the link only sends vertical grasps"
            )
        x, y, z = base_from_tool.t_mm
        return cls(float(x), float(y), float(z), math.atan2(R[1, 0], R[0, 0]))

    def wire_fields(self) -> list[str]:
        """``[x, y, z, rz_deg]`` as on the wire (0.01 mm, 0.01 deg)."""
        return [_fmt(self.x_mm, 2), _fmt(self.y_mm, 2), _fmt(self.z_mm, 2), _fmt(self.rz_deg, 2)]


@dataclass(frozen=True)
class MoveResult:
    """Outcome of a completed motion command.

    Attributes
    ----------
    seq : int
        Sequence number of the command.
    command : str
        ``"MOVE L"``, ``"MOVE J"`` or ``"GOTO <NAME>"``.
    duration_s : float
        Motion time measured by the controller, s (robot time).
    position : TargetPose
        Where the controller reports the TCP after the move.
    eta_s : float or None
        The controller's estimate of the motion time from its ACK, s (None if no ACK arrived).
    elapsed_s : float
        PC clock from the first transmission to DONE, s.
    retries : int
        Retransmissions of this command.
    """

    seq: int
    command: str
    duration_s: float
    position: TargetPose
    eta_s: float | None
    elapsed_s: float
    retries: int


@dataclass(frozen=True)
class RobotStatus:
    """Answer to STATUS: the TCP pose and the sequence number of the last executed motion (0 if none)."""

    position: TargetPose
    last_move_seq: int
    session: str


@dataclass(frozen=True)
class LinkTiming:
    """Timeouts and retry budget of :class:`AbbLink` (PC clock seconds).

    Parameters
    ----------
    ack_timeout_s : float
        Wait for an answer before retransmitting.
    max_retries : int
        Retransmissions per command (after NAK, silence, or a missing DONE).
    max_move_s : float
        Longest motion the robot may take, **robot** seconds. A moving RAPID task does not read
        its serial port, so a motion whose ACK was lost is only answered when it ends: a motion
        command is abandoned after ``ack_timeout_s * (max_retries + 1) + max_move_s * eta_scale``
        of silence (PC seconds), or later if the robot's ETA says the move is longer.
    done_factor, done_margin_s : float
        After the ACK, wait ``eta * eta_scale * done_factor + done_margin_s`` for DONE before
        asking again (a duplicate: the robot re-reports, it does not move again).
    eta_scale : float
        Converts the robot's ETA (robot seconds) to PC seconds: 1 on a real robot, the
        emulator's ``time_scale`` in simulation.
    max_reconnects : int
        Port reopenings per command after the serial port itself fails (only with a URL or
        ``reopen``).
    """

    ack_timeout_s: float = 0.5
    max_retries: int = 3
    max_move_s: float = 20.0
    done_factor: float = 1.5
    done_margin_s: float = 0.5
    eta_scale: float = 1.0
    max_reconnects: int = 1

    def __post_init__(self) -> None:
        for key in ("ack_timeout_s", "max_move_s", "done_factor", "eta_scale"):
            v = _finite(getattr(self, key), f"LinkTiming {key}")
            if v <= 0:
                raise InputError(f"LinkTiming {key} must be > 0, got {v}")
            object.__setattr__(self, key, v)
        v = _finite(self.done_margin_s, "LinkTiming done_margin_s")
        if v < 0:
            raise InputError(f"LinkTiming done_margin_s must be >= 0, got {v}")
        object.__setattr__(self, "done_margin_s", v)
        for key in ("max_retries", "max_reconnects"):
            n = getattr(self, key)
            if not isinstance(n, int) or isinstance(n, bool) or n < 0:
                raise InputError(f"LinkTiming {key}: expected an integer >= 0, got {n!r}")


@dataclass
class LinkStats:
    """Counters for the cell's report (cumulative over the link's life)."""

    commands: int = 0
    """Commands completed with DONE."""
    retries: int = 0
    """Retransmissions (after NAK, silence or a missing DONE)."""
    naks: int = 0
    """NAKs received for our frames."""
    timeouts: int = 0
    """Commands abandoned with :class:`DeviceTimeoutError`."""
    errors: int = 0
    """ERR answers (the robot refused: unreachable, bad argument, ...)."""
    bad_frames: int = 0
    """Received lines that were not valid frames (noise, checksum)."""
    stale_frames: int = 0
    """Valid frames for another command (late duplicates), ignored."""
    reconnects: int = 0
    """Reopenings of the serial port."""
    sessions: int = 0
    """HELLOs completed (opening or re-joining the session)."""

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


class AbbCommandError(DeviceError):
    """The controller received a command intact and refused it (``ERR``).

    Attributes
    ----------
    reason : str
        ``UNREACHABLE`` (outside the workspace), ``BADARG``, ``UNKNOWN`` (verb), ``NOTARGET``
        (unknown named target), ``MOTION`` (the move failed on the controller).
    seq : int
        Sequence number of the command.
    """

    def __init__(self, reason: str, seq: int, message: str) -> None:
        super().__init__(message)
        self.reason = reason
        self.seq = seq


class _NoSession(Exception):
    pass


class _PortFailure(Exception):
    pass


@dataclass
class _Command:
    seq: int
    fields: list[str]
    motion: bool
    label: str
    parse: Callable[[Frame, _Outcome], Any]
    frame: bytes = field(init=False)
    crc: int = field(init=False)

    def __post_init__(self) -> None:
        self.frame = encode_frame([str(self.seq), *self.fields])
        self.crc = crc16(self.frame[1:-6])


@dataclass
class _Request:
    fields: list[str]
    motion: bool
    label: str
    parse: Callable[[Frame, _Outcome], Any]


@dataclass
class _Outcome:
    retries: int
    eta_s: float | None
    elapsed_s: float


_Parser = Callable[[Frame, _Outcome], Any]


def _arg_float(frame: Frame, i: int, what: str) -> float:
    try:
        v = float(frame.args[i])
    except (IndexError, ValueError):
        raise ProtocolError(f"ABB link: DONE for seq {frame.seq} lacks a numeric {what}: {frame.args}") from None
    if not math.isfinite(v):
        raise ProtocolError(f"ABB link: DONE for seq {frame.seq}: {what} is not finite ({v})")
    return v


def _position(frame: Frame, first: int) -> TargetPose:
    x, y, z, rz = (_arg_float(frame, first + k, name) for k, name in enumerate(("x", "y", "z", "rz")))
    return TargetPose(x, y, z, math.radians(rz))


# ---------------------------------------------------------------------------------- the link
class AbbLink:
    """Stop-and-wait command link to the ABB controller.

    Parameters
    ----------
    port : str or serial port
        A URL for :func:`open_serial` (device path, pty of the emulator, ``socket://``), or an
        open pyserial-like object (``read``, ``write``, ``in_waiting``, ``close``, ``timeout``).
        The link sets the object's read timeout to 20 ms.
    baudrate : int
        Used when ``port`` is a URL.
    timing : LinkTiming
        Timeouts and retries.
    session : str, optional
        Session token, 1-8 hex digits (upper case); random by default. The controller forgets
        executed sequence numbers when the session changes, so one link = one session.
    reopen : callable, optional
        Returns a fresh port object; used by :meth:`reconnect`. Derived from the URL by default.
    clock : callable
        Monotonic clock, seconds.

    Examples
    --------
    >>> with AbbLink("/dev/ttyUSB0") as link:                    # doctest: +SKIP
    ...     link.ping()
    ...     r = link.move_to(TargetPose(450.0, -120.0, 80.0, 0.3), 800.0)
    ...     link.goto("PLACE", 1000.0)
    """

    def __init__(
        self,
        port: Any,
        *,
        baudrate: int = DEFAULT_BAUDRATE,
        timing: LinkTiming | None = None,
        session: str | None = None,
        reopen: Callable[[], Any] | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        self.timing = timing if timing is not None else LinkTiming()
        if not isinstance(self.timing, LinkTiming):
            raise InputError(f"AbbLink timing: expected a LinkTiming, got {type(self.timing).__name__}")
        self._clock = clock
        self._reopen: Callable[[], Any] | None
        if isinstance(port, str):
            url = port
            self.url: str | None = url
            self._reopen = reopen or (lambda: open_serial(url, baudrate, timeout_s=_READ_TIMEOUT_S))
            self._port = self._reopen()
        else:
            self.url = None
            self._reopen = reopen
            self._port = port
            self._tune(port)
        if session is None:
            session = secrets.token_hex(4).upper()
        if not isinstance(session, str) or not _SESSION_RE.fullmatch(session):
            raise InputError(f"AbbLink session: expected 1-8 upper-case hex digits, got {session!r}")
        self.session = session
        self.stats = LinkStats()
        self._reader = FrameReader()
        self._seq = 0
        self._in_session = False
        self._pending: _Command | _Request | None = None
        self._closed = False

    # ------------------------------------------------------------------ public commands
    def hello(self) -> bool:
        """Open (or re-join) the session on the controller.

        Called automatically before the first command and after :meth:`reconnect`.

        Returns
        -------
        bool
            True if the controller already had this session (it remembers our sequence numbers).
        """
        if self._seq >= SEQ_MAX - 1:
            self._new_session()
        cmd = self._make(["HELLO", self.session], motion=False, label="HELLO", parse=self._parse_hello)
        same = self._execute(cmd)
        self._in_session = True
        self.stats.sessions += 1
        return bool(same)

    def ping(self) -> float:
        """Round trip to the controller; returns the PC time from first transmission to DONE, s."""
        return float(self._command(["PING"], motion=False, label="PING", parse=lambda f, o: o.elapsed_s))

    def status(self) -> RobotStatus:
        """The controller's TCP pose and the sequence number of its last executed motion."""
        return self._command(["STATUS"], motion=False, label="STATUS", parse=self._parse_status)

    def move_to(self, target: TargetPose, speed_mm_s: float, *, linear: bool = True) -> MoveResult:
        """Move the TCP to ``target`` and block until the controller reports it in position.

        Parameters
        ----------
        target : TargetPose
            Pose in the robot base frame (mm, rad).
        speed_mm_s : float
            TCP speed, mm/s, in (0, :data:`SPEED_MAX_MM_S`].
        linear : bool
            ``MoveL`` (straight line, for the approach to a pick) or ``MoveJ`` (joint motion).

        Returns
        -------
        MoveResult

        Raises
        ------
        InputError
            Bad target or speed (nothing is sent).
        AbbCommandError
            The controller refused the target (``reason`` ``UNREACHABLE`` and others).
        DeviceTimeoutError
            No DONE within the retry budget; the command stays pending: :meth:`resume` asks
            again with the same sequence number (it is never executed twice).
        ProtocolError
            Repeated NAKs, or an answer that breaks the protocol.
        DeviceError
            The serial port failed and could not be reopened.
        """
        if not isinstance(target, TargetPose):
            raise InputError(f"move_to target: expected a TargetPose, got {type(target).__name__}")
        v = self._speed(speed_mm_s)
        mode = "L" if linear else "J"
        fields = ["MOVE", mode, *target.wire_fields(), _fmt(v, 1)]
        return self._command(fields, motion=True, label=f"MOVE {mode}", parse=self._parse_move)

    def goto(self, name: str, speed_mm_s: float) -> MoveResult:
        """Move to a target taught on the controller (``HOME``, ``PLACE``, ...); see :meth:`move_to`."""
        if not isinstance(name, str) or not _NAME_RE.fullmatch(name):
            raise InputError(f"goto name: expected 1-16 of A-Z 0-9 _ starting with a letter, got {name!r}")
        v = self._speed(speed_mm_s)
        return self._command(["GOTO", name, _fmt(v, 1)], motion=True, label=f"GOTO {name}", parse=self._parse_move)

    def home(self, speed_mm_s: float = 1000.0) -> MoveResult:
        """``goto("HOME", speed_mm_s)``."""
        return self.goto("HOME", speed_mm_s)

    def place(self, speed_mm_s: float = 1000.0) -> MoveResult:
        """``goto("PLACE", speed_mm_s)``."""
        return self.goto("PLACE", speed_mm_s)

    @property
    def pending(self) -> str | None:
        """The command that failed without a final answer (label and sequence number), or None."""
        p = self._pending
        if p is None:
            return None
        return f"{p.label} (seq {p.seq})" if isinstance(p, _Command) else f"{p.label} (not sent yet)"

    def resume(self) -> Any:
        """Ask again about the command that timed out, with its own sequence number.

        If the controller executed it, it re-reports its answer; if it never received it, it
        executes it now. A command that could not even be sent (its session HELLO failed) is sent
        now. Returns what the original call would have returned.

        Raises
        ------
        InputError
            No command is pending.
        """
        if self._pending is None:
            raise InputError("AbbLink.resume: no command is pending")
        if isinstance(self._pending, _Request):
            return self._perform(self._pending)
        return self._execute(self._pending)

    def reconnect(self) -> bool:
        """Close and reopen the serial port, then re-join the session (see :meth:`hello`).

        A pending command stays pending. Returns :meth:`hello`'s answer.

        Raises
        ------
        DeviceError
            The port cannot be reopened (or the link has no way to reopen it).
        """
        self._reopen_port()
        self._in_session = False
        return self.hello()

    def close(self) -> None:
        """Close the serial port."""
        if not self._closed:
            self._closed = True
            try:
                self._port.close()
            except OSError:
                pass

    def __enter__(self) -> AbbLink:
        return self

    def __exit__(self, et: type[BaseException] | None, ev: BaseException | None, tb: TracebackType | None) -> None:
        self.close()

    # ------------------------------------------------------------------ parsing of answers
    def _parse_hello(self, frame: Frame, outcome: _Outcome) -> bool:
        if len(frame.args) < 2 or frame.args[0] != str(PROTOCOL_VERSION):
            raise ProtocolError(
                f"ABB link: controller answers HELLO with {frame.args}, expected protocol {PROTOCOL_VERSION}"
            )
        return frame.args[1] == "SAME"

    def _parse_status(self, frame: Frame, outcome: _Outcome) -> RobotStatus:
        last = _arg_float(frame, 4, "last_move_seq")
        return RobotStatus(_position(frame, 0), int(last), self.session)

    def _parse_move(self, frame: Frame, outcome: _Outcome) -> MoveResult:
        duration = _arg_float(frame, 0, "duration_s")
        cmd = self._current
        return MoveResult(
            seq=frame.seq,
            command=cmd.label,
            duration_s=duration,
            position=_position(frame, 1),
            eta_s=outcome.eta_s,
            elapsed_s=outcome.elapsed_s,
            retries=outcome.retries,
        )

    # ------------------------------------------------------------------ machinery
    @staticmethod
    def _speed(speed_mm_s: float) -> float:
        v = _finite(speed_mm_s, "speed_mm_s")
        if not 0.0 < v <= SPEED_MAX_MM_S:
            raise InputError(f"speed_mm_s must be in (0, {SPEED_MAX_MM_S}], got {v}")
        return v

    @staticmethod
    def _tune(port: Any) -> None:
        timeout = getattr(port, "timeout", None)
        if timeout is None or timeout > 0.05:
            try:
                port.timeout = _READ_TIMEOUT_S
            except (AttributeError, ValueError, OSError) as exc:
                raise DeviceError(f"ABB link: cannot set the read timeout of {port!r}: {exc}") from None

    def _new_session(self) -> None:
        self.session = secrets.token_hex(4).upper()
        self._seq = 0
        self._in_session = False

    def _make(self, fields: list[str], *, motion: bool, label: str, parse: _Parser) -> _Command:
        self._seq += 1
        return _Command(self._seq, fields, motion, label, parse)

    def _command(self, fields: list[str], *, motion: bool, label: str, parse: _Parser) -> Any:
        if self._closed:
            raise DeviceError("ABB link: the link is closed")
        return self._perform(_Request(fields, motion, label, parse))

    def _perform(self, req: _Request) -> Any:
        for _ in range(2):
            if not self._in_session or self._seq >= SEQ_MAX - 1:
                try:
                    self.hello()
                except DeviceError:
                    self._pending = req  # never sent: resume() sends it
                    raise
            try:
                return self._execute(self._make(req.fields, motion=req.motion, label=req.label, parse=req.parse))
            except _NoSession:
                # The controller restarted and lost its session: the command was refused, not run.
                self._in_session = False
        raise ProtocolError(f"ABB link: controller refuses {req.label} with NOSESSION right after HELLO")

    def _execute(self, cmd: _Command) -> Any:
        self._pending = cmd
        self._current = cmd
        try:
            frame, outcome = self._run(cmd)
        except (AbbCommandError, _NoSession):
            self._pending = None  # a final answer: the command is settled
            raise
        self._pending = None
        self.stats.commands += 1
        return cmd.parse(frame, outcome)

    def _run(self, cmd: _Command) -> tuple[Frame, _Outcome]:
        t = self.timing
        start = self._clock()
        deadline = start + t.ack_timeout_s * (t.max_retries + 1) + (t.max_move_s * t.eta_scale if cmd.motion else 0.0)
        retries = reconnects = 0
        acked = False
        eta_s: float | None = None
        resend_at = start + t.ack_timeout_s
        first = True
        while True:
            try:
                if first:
                    first = False
                    self._send(cmd.frame)
                now = self._clock()
                if now >= deadline:
                    self.stats.timeouts += 1
                    state = "acknowledged, no DONE" if acked else "never acknowledged"
                    raise DeviceTimeoutError(
                        f"ABB link: no answer to {cmd.label} (seq {cmd.seq}) within {now - start:.2f} s and "
                        f"{retries} retransmissions ({state}); the controller may be disconnected or stopped; "
                        f"resume() asks again without executing twice"
                    )
                if now >= resend_at:
                    if retries < t.max_retries:
                        retries += 1
                        self.stats.retries += 1
                        logger.debug("retransmit %r", cmd.frame)
                        self._send(cmd.frame)
                        resend_at = now + t.ack_timeout_s
                    else:
                        resend_at = deadline  # a moving robot is deaf: wait for its late DONE
                frames = self._receive(min(resend_at, deadline))
            except _PortFailure as exc:
                reconnects += 1
                if self._reopen is None or reconnects > t.max_reconnects:
                    raise DeviceError(
                        f"ABB link: serial port failed during {cmd.label} (seq {cmd.seq}): {exc}"
                    ) from None
                logger.debug("port failure (%s): reopening", exc)
                self._reopen_port()
                first = True
                continue
            for k, f in enumerate(frames):
                if f.seq != cmd.seq and not (f.seq == 0 and f.verb == "NAK" and not acked):
                    self.stats.stale_frames += 1
                    continue
                if f.verb == "ACK":
                    if acked:
                        continue
                    self._check_ack(cmd, f)
                    acked = True
                    eta_s = _arg_float(f, 1, "eta_s") if len(f.args) > 1 else None
                    if cmd.motion:
                        now = self._clock()
                        wait = max((eta_s or 0.0) * t.eta_scale * t.done_factor + t.done_margin_s, t.ack_timeout_s)
                        resend_at = now + wait
                        deadline = max(deadline, resend_at + t.ack_timeout_s * (t.max_retries - retries + 1))
                elif f.verb == "NAK":
                    self.stats.naks += 1
                    reason = f.args[0] if f.args else "?"
                    if retries >= t.max_retries:
                        raise ProtocolError(
                            f"ABB link: controller rejected {cmd.label} (seq {cmd.seq}) with NAK {reason} after "
                            f"{retries} retransmissions: the serial line is too noisy"
                        )
                    retries += 1
                    self.stats.retries += 1
                    try:
                        self._send(cmd.frame)
                    except _PortFailure:
                        pass  # the next read fails too and reopens the port
                    resend_at = self._clock() + t.ack_timeout_s
                elif f.verb == "DONE":
                    self.stats.stale_frames += len(frames) - k - 1  # late duplicates read with it
                    return f, _Outcome(retries, eta_s, self._clock() - start)
                elif f.verb == "ERR":
                    reason = f.args[0] if f.args else "?"
                    if reason == "NOSESSION" and cmd.fields[0] != "HELLO":
                        raise _NoSession()
                    self.stats.errors += 1
                    raise AbbCommandError(
                        reason,
                        cmd.seq,
                        f"ABB controller refused {' '.join(cmd.fields)} (seq {cmd.seq}): {reason}"
                        + (" (the target is outside the robot's workspace)" if reason == "UNREACHABLE" else ""),
                    )
                else:
                    raise ProtocolError(f"ABB link: unexpected {f.verb} from the controller for seq {f.seq}")

    def _check_ack(self, cmd: _Command, f: Frame) -> None:
        try:
            echoed = int(f.args[0], 16) if f.args and HEX4_RE.fullmatch(f.args[0].encode()) else None
        except ValueError:
            echoed = None
        if echoed != cmd.crc:
            raise ProtocolError(
                f"ABB link: ACK for {cmd.label} (seq {cmd.seq}) echoes checksum {f.args[:1]}, "
                f"we sent {cmd.crc:04X}: the controller received different data"
            )

    def _send(self, frame: bytes) -> None:
        try:
            self._port.write(frame)
            self._port.flush()
        except OSError as exc:  # serial.SerialException is an OSError
            raise _PortFailure(str(exc)) from None
        logger.debug("sent %r", frame)

    def _receive(self, until: float) -> list[Frame]:
        """Read until at least one valid frame arrived or the clock passes ``until``."""
        frames: list[Frame] = []
        while True:
            try:
                n = self._port.in_waiting
                data = self._port.read(n if n > 0 else 1)
            except OSError as exc:
                raise _PortFailure(str(exc)) from None
            if data:
                for line in self._reader.feed(data):
                    if not line.strip():
                        continue
                    try:
                        frames.append(decode_frame(line))
                        logger.debug("received %r", line)
                    except FrameError as exc:
                        self.stats.bad_frames += 1
                        logger.debug("bad frame: %s", exc)
            if frames or self._clock() >= until:
                return frames

    def _reopen_port(self) -> None:
        if self._reopen is None:
            raise DeviceError("ABB link: cannot reconnect: the link was given a port object without reopen=")
        try:
            self._port.close()
        except OSError:
            pass
        try:
            port = self._reopen()
        except DeviceError:
            raise
        except OSError as exc:
            raise DeviceError(f"ABB link: cannot reopen the serial port: {exc}") from None
        self._tune(port)
        self._port = port
        self._reader.reset()
        self._closed = False
        self.stats.reconnects += 1
