"""An emulated ABB IRB 140 controller running ``docs/rapid/LASERKIT.mod``, on a real pty.

Two layers:

* :class:`ControllerCore` is the RAPID program as a pure state machine with explicit time: it
  parses lines the way the RAPID module does (last ``$``, ``*CRC`` at the end, the same
  byte-wise CRC-16, comma fields), keeps the session and the last executed sequence number,
  answers ACK / NAK / DONE / ERR, checks reachability and times the motion. Like a single RAPID
  task it is deaf while the robot moves: lines that arrive then wait in its input buffer and
  are handled after the move.
* :class:`EmulatedAbbController` puts the core on a :class:`~laserkit.sim.pty_device.PtyDevice`,
  cuts the input the way RAPID's ``ReadStr`` does (at a line feed or after 80 characters),
  scales time (``time_scale``) and injects seeded faults (:class:`FaultConfig`, scripted
  :class:`FaultRule`) on both directions.

Every executed motion goes to an execution log (:class:`ExecutedMove`) with robot-time stamps,
so a test can prove that no command ran twice. Times inside the emulator are *robot* seconds:
wall time is robot time multiplied by ``time_scale``.
"""

from __future__ import annotations

import heapq
import math
import random
import re
import threading
import time
from collections import deque
from collections.abc import Callable, Collection, Mapping
from dataclasses import asdict, dataclass

from laserkit.devices.abb_link import PROTOCOL_VERSION, SEQ_MAX, SPEED_MAX_MM_S, TargetPose
from laserkit.errors import InputError
from laserkit.sim.pty_device import PtyDevice

__all__ = [
    "Irb140Workspace",
    "Irb140Motion",
    "ExecutedMove",
    "ControllerCore",
    "FaultConfig",
    "FaultRule",
    "ControllerStats",
    "EmulatedAbbController",
    "rapid_crc16_hex",
    "DEFAULT_TARGETS",
]

READSTR_MAX = 80
"""RAPID ``ReadStr`` returns at most 80 characters."""

_NUM_RE = re.compile(r"-?[0-9]{1,5}(\.[0-9]{1,3})?")
_NAME_RE = re.compile(r"[A-Z][A-Z0-9_]{0,15}")
_SESSION_RE = re.compile(r"[0-9A-F]{1,8}")
_HEX = "0123456789ABCDEF"


def rapid_crc16_hex(text: str) -> str:
    """CRC-16/CCITT-FALSE of ``text`` computed exactly as ``Crc16Hex`` in LASERKIT.mod.

    Two bytes ``hi``/``lo``, shifts done with arithmetic (``MOD 128 * 2``, ``DIV 128``) and
    XOR only on bytes (RAPID's ``BitXOr``); four upper-case hex digits built from a digit table.
    Independent of :func:`laserkit.devices.abb_link.crc16` so that each cross-checks the other.
    """
    hi, lo = 255, 255
    for ch in text:
        hi ^= ord(ch) & 0xFF  # StrToByte(ch \Char)
        for _ in range(8):
            msb = hi >= 128
            hi = (hi % 128) * 2 + lo // 128
            lo = (lo % 128) * 2
            if msb:
                hi ^= 0x10
                lo ^= 0x21
    return _HEX[hi // 16] + _HEX[hi % 16] + _HEX[lo // 16] + _HEX[lo % 16]


# ---------------------------------------------------------------------------------- robot models
@dataclass(frozen=True)
class Irb140Workspace:
    """A simple, honest reachability model of an IRB 140 holding a vertical tool.

    The wrist centre sits ``wrist_to_flange_mm + tool_length_mm`` above the TCP (tool pointing
    down). It must lie within ``[arm_min_mm, arm_max_mm]`` of the shoulder (axis 2, offset
    ``shoulder_offset_mm`` from axis 1 at height ``shoulder_height_mm``); the TCP must lie
    outside the base column (``r_min_mm`` from axis 1) and within ``[z_min_mm, z_max_mm]``.
    Dimensions of the IRB 140 (DH: d1 = 352, a1 = 70, a2 = 360, d4 = 380, d6 = 65 mm): reach of the
    wrist centre 70 + 360 + 380 = 810 mm. Axis limits and self-collision are not modelled; the real
    controller decides with ``CalcJointT``.

    Parameters
    ----------
    tool_length_mm : float
        Flange to TCP along the tool axis, mm (an assumption about the gripper).
    """

    shoulder_height_mm: float = 352.0
    shoulder_offset_mm: float = 70.0
    arm_max_mm: float = 740.0
    arm_min_mm: float = 200.0
    wrist_to_flange_mm: float = 65.0
    tool_length_mm: float = 150.0
    r_min_mm: float = 150.0
    z_min_mm: float = -250.0
    z_max_mm: float = 900.0

    def __post_init__(self) -> None:
        for key, value in asdict(self).items():
            v = float(value)
            if not math.isfinite(v):
                raise InputError(f"Irb140Workspace {key}: not finite ({v})")
            object.__setattr__(self, key, v)
        if not 0 <= self.arm_min_mm < self.arm_max_mm or self.z_min_mm >= self.z_max_mm or self.r_min_mm < 0:
            raise InputError(f"Irb140Workspace: inconsistent limits {asdict(self)}")

    def why_unreachable(self, x_mm: float, y_mm: float, z_mm: float) -> str | None:
        """None if the TCP position (mm, base frame) is reachable with the tool vertical, else why."""
        r = math.hypot(x_mm, y_mm)
        if r < self.r_min_mm:
            return f"radius {r:.1f} mm inside the base column (< {self.r_min_mm:.0f} mm)"
        if not self.z_min_mm <= z_mm <= self.z_max_mm:
            return f"z {z_mm:.1f} mm outside [{self.z_min_mm:.0f}, {self.z_max_mm:.0f}] mm"
        zw = z_mm + self.wrist_to_flange_mm + self.tool_length_mm
        d = math.hypot(r - self.shoulder_offset_mm, zw - self.shoulder_height_mm)
        if d > self.arm_max_mm:
            return f"wrist centre {d:.1f} mm from the shoulder, beyond the arm's {self.arm_max_mm:.0f} mm"
        if d < self.arm_min_mm:
            return f"wrist centre {d:.1f} mm from the shoulder, closer than {self.arm_min_mm:.0f} mm"
        return None


@dataclass(frozen=True)
class Irb140Motion:
    """Motion-time model: a trapezoidal TCP speed profile plus reorientation and settling.

    Translation over distance ``d`` at speed ``v = min(speed, v_max)`` with acceleration ``a``:
    ``d/v + v/a`` if ``d >= v**2/a`` (cruise reached), else ``2*sqrt(d/a)`` (triangle).
    Reorientation by ``|drz|`` at ``v_ori_deg_s`` runs in parallel; the longer one wins; a
    ``fine`` stop point adds ``settle_s``. ``MoveJ`` is modelled like ``MoveL`` (an
    approximation: a real joint move is usually a little faster).
    Defaults from the IRB 140 data sheet: max TCP speed 2.5 m/s, max TCP acceleration 20 m/s^2;
    ``v_ori`` 500 deg/s as in RAPID's ``v500``..``v2500`` speeddata.
    """

    v_max_mm_s: float = 2500.0
    a_max_mm_s2: float = 20000.0
    v_ori_deg_s: float = 500.0
    settle_s: float = 0.05

    def __post_init__(self) -> None:
        for key, value in asdict(self).items():
            v = float(value)
            if not math.isfinite(v) or v < 0 or (v == 0 and key != "settle_s"):
                raise InputError(f"Irb140Motion {key}: expected a positive number, got {value!r}")
            object.__setattr__(self, key, v)

    def translation_s(self, distance_mm: float, speed_mm_s: float) -> float:
        """Time of the trapezoidal profile over ``distance_mm`` at ``speed_mm_s``, s."""
        v = min(float(speed_mm_s), self.v_max_mm_s)
        a = self.a_max_mm_s2
        d = abs(float(distance_mm))
        if d == 0.0:
            return 0.0
        if d >= v * v / a:
            return d / v + v / a
        return 2.0 * math.sqrt(d / a)

    def duration_s(self, start: TargetPose, end: TargetPose, speed_mm_s: float) -> float:
        """Time from ``start`` to ``end`` at ``speed_mm_s``, s (robot time)."""
        d = math.dist((start.x_mm, start.y_mm, start.z_mm), (end.x_mm, end.y_mm, end.z_mm))
        drz = abs(math.remainder(end.rz_rad - start.rz_rad, 2 * math.pi))
        t_rot = math.degrees(drz) / self.v_ori_deg_s
        return max(self.translation_s(d, speed_mm_s), t_rot) + self.settle_s


DEFAULT_TARGETS: Mapping[str, TargetPose] = {
    "HOME": TargetPose(450.0, 0.0, 500.0, 0.0),
    "PLACE": TargetPose(0.0, 500.0, 250.0, 0.0),
}
"""Named targets of the emulator, as the CONST robtargets of LASERKIT.mod (assumed cell layout)."""


@dataclass(frozen=True)
class ExecutedMove:
    """One motion the emulated robot executed.

    Attributes
    ----------
    seq : int
        Sequence number of the command.
    session : str
        Session it belonged to.
    command : str
        ``"MOVE L"``, ``"MOVE J"`` or ``"GOTO <NAME>"``.
    target : TargetPose
        Where the TCP went.
    speed_mm_s : float
        Commanded TCP speed.
    start_s, end_s : float
        Robot time of the start and end of the motion, s.
    """

    seq: int
    session: str
    command: str
    target: TargetPose
    speed_mm_s: float
    start_s: float
    end_s: float

    @property
    def duration_s(self) -> float:
        return self.end_s - self.start_s


def _frame(seq: int, *fields: str) -> bytes:
    body = ",".join([str(seq), *fields])
    return ("$" + body + "*" + rapid_crc16_hex(body) + "\n").encode("ascii")


def _fmt(v: float, decimals: int) -> str:
    text = f"{v:.{decimals}f}"
    return "0." + "0" * decimals if text.lstrip("-").strip("0.") == "" else text


@dataclass
class _Motion:
    end_s: float
    done: bytes
    ack: bytes


class ControllerCore:
    """The RAPID module's logic, with explicit robot time (no I/O, no threads).

    Parameters
    ----------
    workspace : Irb140Workspace
        Reachability model.
    motion : Irb140Motion
        Motion-time model.
    targets : mapping of str to TargetPose
        Named targets for GOTO.
    start : TargetPose, optional
        Initial TCP pose (``targets["HOME"]`` by default).
    nak_filter : callable, optional
        Called with each intact line about to be handled; returning True answers it with a
        spurious ``NAK`` instead (fault injection).
    """

    def __init__(
        self,
        *,
        workspace: Irb140Workspace | None = None,
        motion: Irb140Motion | None = None,
        targets: Mapping[str, TargetPose] | None = None,
        start: TargetPose | None = None,
        nak_filter: Callable[[bytes], bool] | None = None,
    ) -> None:
        self.workspace = workspace or Irb140Workspace()
        self.motion = motion or Irb140Motion()
        self.targets = dict(DEFAULT_TARGETS if targets is None else targets)
        for name, t in self.targets.items():
            if not _NAME_RE.fullmatch(name) or not isinstance(t, TargetPose):
                raise InputError(f"ControllerCore targets: bad entry {name!r}: {t!r}")
        self.position = start or self.targets.get("HOME", TargetPose(450.0, 0.0, 500.0))
        self.nak_filter = nak_filter
        self.session = ""
        self.last_seq = 0
        self.last_move_seq = 0
        self.last_replies: list[bytes] = []
        self.log: list[ExecutedMove] = []
        self.inbox: deque[bytes] = deque()
        self.counts: dict[str, int] = {
            "lines": 0, "naks": 0, "spurious_naks": 0, "duplicates": 0, "stale": 0, "errors": 0, "executed": 0,
        }  # fmt: skip
        self._motion: _Motion | None = None

    def busy(self, now_s: float) -> bool:
        """True while a motion runs (the RAPID task is inside MoveL and reads nothing)."""
        return self._motion is not None and now_s < self._motion.end_s

    def receive(self, line: bytes, now_s: float) -> list[bytes]:
        """One ``ReadStr`` result (no line feed). Returns the frames to write now."""
        if self._motion is not None:
            self.inbox.append(bytes(line))
            return self.poll(now_s)
        return self._handle(bytes(line), now_s)

    def poll(self, now_s: float) -> list[bytes]:
        """Advance to robot time ``now_s``: finish a motion, then handle lines that waited."""
        out: list[bytes] = []
        if self._motion is not None and now_s >= self._motion.end_s:
            out.append(self._motion.done)
            self.last_replies = [self._motion.ack, self._motion.done]
            self._motion = None
        while self._motion is None and self.inbox:
            out += self._handle(self.inbox.popleft(), now_s)
        return out

    # ------------------------------------------------------------------ HandleLine of the RAPID module
    def _nak(self, reason: str) -> list[bytes]:
        self.counts["naks"] += 1
        return [_frame(0, "NAK", reason)]

    def _handle(self, line: bytes, now_s: float) -> list[bytes]:
        text = line.decode("latin-1")
        if text.endswith("\r"):
            text = text[:-1]
        if text == "":
            return []
        self.counts["lines"] += 1
        start = text.rfind("$")
        star = len(text) - 4  # 1-based position of '*' in RAPID: StrLen - 4
        if start < 0 or star - 1 <= start + 1 or text[star - 1] != "*":
            return self._nak("FORMAT")
        body = text[start + 1 : star - 1]
        if rapid_crc16_hex(body) != text[star:].upper():
            return self._nak("CRC")
        fields = body.split(",")
        if len(fields) < 2 or len(fields) > 10 or not re.fullmatch(r"[0-9]{1,5}", fields[0]):
            return self._nak("FORMAT")
        seq = int(fields[0])
        if not 1 <= seq <= SEQ_MAX:
            return self._nak("FORMAT")
        if self.nak_filter is not None and self.nak_filter(line):
            self.counts["spurious_naks"] += 1
            return self._nak("CRC")
        verb, args = fields[1], fields[2:]
        if verb == "HELLO" and len(args) == 1 and _SESSION_RE.fullmatch(args[0]) and args[0] != self.session:
            self.session, self.last_seq, self.last_replies = args[0], 0, []
            fresh = True
        else:
            fresh = False
        if self.session == "":
            self.counts["errors"] += 1
            return [_frame(seq, "ERR", "NOSESSION")]
        if seq == self.last_seq:
            self.counts["duplicates"] += 1
            return list(self.last_replies)
        if seq < self.last_seq:
            self.counts["stale"] += 1
            return []
        self.last_seq = seq
        ack0 = _frame(seq, "ACK", rapid_crc16_hex(body), "0.00")

        def final(*f: str) -> list[bytes]:
            reply = _frame(seq, *f)
            if f[0] == "ERR":
                self.counts["errors"] += 1
            self.last_replies = [ack0, reply]
            return [ack0, reply]

        if verb == "HELLO":
            if len(args) != 1 or not _SESSION_RE.fullmatch(args[0]):
                return final("ERR", "BADARG")
            return final("DONE", str(PROTOCOL_VERSION), "NEW" if fresh else "SAME")
        if verb == "PING":
            return final("DONE", "PONG") if not args else final("ERR", "BADARG")
        if verb == "STATUS":
            if args:
                return final("ERR", "BADARG")
            return final("DONE", *self._pos_fields(self.position), str(self.last_move_seq))
        if verb == "MOVE":
            if len(args) != 6 or args[0] not in ("L", "J") or not all(_NUM_RE.fullmatch(a) for a in args[1:]):
                return final("ERR", "BADARG")
            x, y, z, rz, v = (float(a) for a in args[1:])
            if abs(rz) > 180.0 or not 0.0 < v <= SPEED_MAX_MM_S:
                return final("ERR", "BADARG")
            return self._start_move(seq, body, f"MOVE {args[0]}", TargetPose(x, y, z, math.radians(rz)), v, now_s)
        if verb == "GOTO":
            if len(args) != 2 or not _NAME_RE.fullmatch(args[0]) or not _NUM_RE.fullmatch(args[1]):
                return final("ERR", "BADARG")
            v = float(args[1])
            if not 0.0 < v <= SPEED_MAX_MM_S:
                return final("ERR", "BADARG")
            if args[0] not in self.targets:
                return final("ERR", "NOTARGET")
            return self._start_move(seq, body, f"GOTO {args[0]}", self.targets[args[0]], v, now_s)
        return final("ERR", "UNKNOWN")

    def _pos_fields(self, p: TargetPose) -> list[str]:
        return [_fmt(p.x_mm, 2), _fmt(p.y_mm, 2), _fmt(p.z_mm, 2), _fmt(p.rz_deg, 2)]

    def _start_move(self, seq: int, body: str, command: str, target: TargetPose, v: float, now_s: float) -> list[bytes]:
        crc = rapid_crc16_hex(body)
        if self.workspace.why_unreachable(target.x_mm, target.y_mm, target.z_mm) is not None:
            ack, err = _frame(seq, "ACK", crc, "0.00"), _frame(seq, "ERR", "UNREACHABLE")
            self.counts["errors"] += 1
            self.last_replies = [ack, err]
            return [ack, err]
        duration = self.motion.duration_s(self.position, target, v)
        ack = _frame(seq, "ACK", crc, _fmt(duration, 2))
        done = _frame(seq, "DONE", _fmt(duration, 3), *self._pos_fields(target))
        self.log.append(ExecutedMove(seq, self.session, command, target, v, now_s, now_s + duration))
        self.counts["executed"] += 1
        self.position = target
        self.last_move_seq = seq
        self._motion = _Motion(now_s + duration, done, ack)
        self.last_replies = [ack]  # a duplicate during the move is only handled after it anyway
        return [ack]


# ---------------------------------------------------------------------------------- faults
_FAULT_KEYS = ("drop", "corrupt", "delay", "delay_s", "nak", "disconnect_every", "disconnect_s", "seed")


@dataclass(frozen=True)
class FaultConfig:
    """Seeded random faults of the serial line and the controller.

    Parameters
    ----------
    drop : float
        Probability per frame, each direction, that a random run of its bytes is lost (possibly
        the whole frame, possibly its line feed, which merges it with the next).
    corrupt : float
        Probability per frame, each direction, that 1-3 of its bytes are replaced by random bytes.
    delay : float
        Probability per frame from the controller that it is held back ``delay_s`` (robot
        seconds) while later frames pass: late and reordered answers.
    delay_s : float
        See ``delay``.
    nak : float
        Probability per intact command that the controller answers NAK anyway (spurious NAK).
    disconnect_every : int
        After every N-th received line the controller goes silent for ``disconnect_s`` (robot
        seconds): it still executes that line, but its answers and everything sent meanwhile are
        lost. 0 disables.
    disconnect_s : float
        See ``disconnect_every``.
    seed : int
        Seed of the random generators (one per direction and fault source).
    """

    drop: float = 0.0
    corrupt: float = 0.0
    delay: float = 0.0
    delay_s: float = 1.0
    nak: float = 0.0
    disconnect_every: int = 0
    disconnect_s: float = 2.0
    seed: int = 0

    def __post_init__(self) -> None:
        for key in ("drop", "corrupt", "delay", "nak"):
            p = float(getattr(self, key))
            if not 0.0 <= p <= 1.0:
                raise InputError(f"fault {key}: probability must be in [0, 1], got {p}")
            object.__setattr__(self, key, p)
        for key in ("delay_s", "disconnect_s"):
            t = float(getattr(self, key))
            if not math.isfinite(t) or t < 0:
                raise InputError(f"fault {key}: expected seconds >= 0, got {t}")
            object.__setattr__(self, key, t)
        for key in ("disconnect_every", "seed"):
            n = getattr(self, key)
            if not isinstance(n, int) or isinstance(n, bool) or n < 0:
                raise InputError(f"fault {key}: expected an integer >= 0, got {n!r}")

    @classmethod
    def from_spec(cls, spec: str, *, seed: int | None = None, ignore: Collection[str] = ()) -> FaultConfig:
        """Parse ``"drop=0.05,corrupt=0.02,nak=0.01,disconnect_every=20"`` (the CLI's ``--faults``).

        Parameters
        ----------
        spec : str
            Comma-separated ``key=value``; keys are the field names. Empty means no faults.
        seed : int, optional
            Seed, unless the spec has ``seed=``.
        ignore : collection of str
            Keys that belong to other devices (e.g. ``gripper_fail``) and are skipped.

        Raises
        ------
        InputError
            Unknown key, missing ``=``, or a value that does not parse.
        """
        values: dict[str, float | int] = {}
        for item in (s.strip() for s in spec.split(",")):
            if not item:
                continue
            key, sep, text = item.partition("=")
            key = key.strip()
            if not sep:
                raise InputError(f"--faults {item!r}: expected key=value")
            if key in ignore:
                continue
            if key not in _FAULT_KEYS:
                raise InputError(f"--faults: unknown key {key!r}; expected one of {', '.join(_FAULT_KEYS)}")
            try:
                values[key] = int(text) if key in ("disconnect_every", "seed") else float(text)
            except ValueError:
                raise InputError(f"--faults {key}: cannot parse {text!r}") from None
        if seed is not None and "seed" not in values:
            values["seed"] = seed
        return cls(**values)  # type: ignore[arg-type]


@dataclass(frozen=True)
class FaultRule:
    """A scripted fault for deterministic tests: apply ``action`` to the next ``count`` frames
    going ``direction`` whose verb is ``verb`` (any verb if None).

    Parameters
    ----------
    direction : str
        ``"in"`` (PC to controller) or ``"out"`` (controller to PC).
    action : str
        ``"drop"`` (frame lost), ``"corrupt"`` (one byte of the body altered: always detected),
        ``"delay"`` (out only: held back ``delay_s`` robot seconds) or ``"nak"`` (in only: answered
        with a spurious NAK).
    verb : str, optional
        ``MOVE``, ``ACK``, ``DONE``, ...
    count : int
        Number of frames affected.
    delay_s : float
        For ``"delay"``.
    """

    direction: str
    action: str
    verb: str | None = None
    count: int = 1
    delay_s: float = 1.0

    def __post_init__(self) -> None:
        allowed = {"in": ("drop", "corrupt", "nak"), "out": ("drop", "corrupt", "delay")}
        if self.direction not in allowed:
            raise InputError(f"FaultRule direction: expected 'in' or 'out', got {self.direction!r}")
        if self.action not in allowed[self.direction]:
            raise InputError(f"FaultRule action for {self.direction!r}: expected one of {allowed[self.direction]}")
        if not isinstance(self.count, int) or self.count < 1:
            raise InputError(f"FaultRule count: expected an integer >= 1, got {self.count!r}")

    def matches(self, frame: bytes) -> bool:
        if self.verb is None:
            return True
        v = self.verb.encode("ascii")
        return b"," + v + b"," in frame or b"," + v + b"*" in frame


@dataclass
class _ActiveRule:
    rule: FaultRule
    left: int


@dataclass
class ControllerStats:
    """What the emulated line did (counts of frames and of injected faults)."""

    lines_in: int = 0
    frames_out: int = 0
    dropped_in: int = 0
    dropped_out: int = 0
    corrupted_in: int = 0
    corrupted_out: int = 0
    delayed_out: int = 0
    spurious_naks: int = 0
    disconnects: int = 0
    lost_while_disconnected: int = 0

    def as_dict(self) -> dict[str, int]:
        return asdict(self)


def _drop_run(rng: random.Random, data: bytes) -> bytes:
    i = rng.randrange(len(data))
    n = rng.randint(1, len(data) - i)
    return data[:i] + data[i + n :]


def _corrupt(rng: random.Random, data: bytes, k: int) -> bytes:
    b = bytearray(data)
    for _ in range(k):
        i = rng.randrange(len(b))
        b[i] ^= rng.randint(1, 255)
    return bytes(b)


# ---------------------------------------------------------------------------------- the pty device
class EmulatedAbbController(PtyDevice):
    """The IRB 140 controller with LASERKIT.mod, answering on a pseudo-terminal.

    Open ``ctrl.port`` with :class:`laserkit.devices.abb_link.AbbLink` (or any serial program).

    Parameters
    ----------
    time_scale : float
        Wall seconds per robot second (0.01: a 2 s move takes 20 ms). Pass the same value as
        ``LinkTiming(eta_scale=...)`` to the link.
    faults : FaultConfig
        Random faults (none by default).
    workspace, motion, targets, start
        See :class:`ControllerCore`.
    clock : callable
        Wall clock, seconds (``time.monotonic``).
    """

    def __init__(
        self,
        *,
        time_scale: float = 1.0,
        faults: FaultConfig | None = None,
        workspace: Irb140Workspace | None = None,
        motion: Irb140Motion | None = None,
        targets: Mapping[str, TargetPose] | None = None,
        start: TargetPose | None = None,
        clock: Callable[[], float] = time.monotonic,
    ) -> None:
        ts = float(time_scale)
        if not math.isfinite(ts) or ts <= 0:
            raise InputError(f"time_scale must be > 0, got {time_scale!r}")
        self.time_scale = ts
        self.faults = faults or FaultConfig()
        self._clock = clock
        self._t0 = clock()
        seed = self.faults.seed
        self._rng_in = random.Random(f"laserkit-abb-in-{seed}")
        self._rng_out = random.Random(f"laserkit-abb-out-{seed}")
        self._rng_nak = random.Random(f"laserkit-abb-nak-{seed}")
        self._lock = threading.RLock()
        self._rules: list[_ActiveRule] = []
        self._rx = bytearray()
        self._delayed: list[tuple[float, int, bytes]] = []
        self._n_delayed = 0
        self._silent_until: float | None = None
        self._received = 0
        self.stats = ControllerStats()
        self.core = ControllerCore(
            workspace=workspace, motion=motion, targets=targets, start=start, nak_filter=self._spurious_nak
        )
        super().__init__()

    # ------------------------------------------------------------------ test API
    def now(self) -> float:
        """Robot time since the controller was created, s."""
        return (self._clock() - self._t0) / self.time_scale

    def executed(self) -> list[ExecutedMove]:
        """A copy of the execution log (each executed motion once)."""
        with self._lock:
            return list(self.core.log)

    def add_rule(self, rule: FaultRule) -> None:
        """Script a fault (see :class:`FaultRule`)."""
        with self._lock:
            self._rules.append(_ActiveRule(rule, rule.count))

    def clear_rules(self) -> None:
        with self._lock:
            self._rules.clear()

    def disconnect(self, duration_s: float | None = None) -> None:
        """Go silent (hear nothing, say nothing) for ``duration_s`` robot seconds, or until
        :meth:`reconnect`. A motion in progress continues."""
        with self._lock:
            self._silent_until = math.inf if duration_s is None else self.now() + float(duration_s)
            self.stats.disconnects += 1

    def reconnect(self) -> None:
        """End a silence started by :meth:`disconnect` or ``disconnect_every``."""
        with self._lock:
            self._silent_until = None

    @property
    def silent(self) -> bool:
        with self._lock:
            return self._is_silent(self.now())

    # ------------------------------------------------------------------ PtyDevice hooks
    def on_bytes(self, data: bytes) -> None:
        with self._lock:
            now = self.now()
            self._tick(now)
            self._rx += data
            while True:  # RAPID ReadStr: up to the line feed, or 80 characters
                i = self._rx.find(b"\n")
                if 0 <= i <= READSTR_MAX:
                    chunk, cut = bytes(self._rx[:i]), i + 1
                elif len(self._rx) >= READSTR_MAX:
                    chunk, cut = bytes(self._rx[:READSTR_MAX]), READSTR_MAX
                else:
                    break
                del self._rx[:cut]
                self._line_in(chunk, now)

    def on_idle(self) -> None:
        with self._lock:
            self._tick(self.now())

    # ------------------------------------------------------------------ internals
    def _is_silent(self, now: float) -> bool:
        if self._silent_until is None:
            return False
        if now >= self._silent_until:
            self._silent_until = None
            return False
        return True

    def _tick(self, now: float) -> None:
        self._emit(self.core.poll(now), now)
        while self._delayed and self._delayed[0][0] <= now:
            _, _, frame = heapq.heappop(self._delayed)
            self._write_out(frame, now)

    def _take_rule(self, direction: str, frame: bytes, actions: Collection[str]) -> FaultRule | None:
        """The first scripted rule for ``direction`` and one of ``actions`` matching ``frame``, used up once."""
        for active in self._rules:
            rule = active.rule
            if rule.direction == direction and rule.action in actions and rule.matches(frame):
                active.left -= 1
                if active.left <= 0:
                    self._rules.remove(active)
                return rule
        return None

    def _spurious_nak(self, line: bytes) -> bool:
        if self._take_rule("in", line, ("nak",)) is not None or (
            self.faults.nak > 0 and self._rng_nak.random() < self.faults.nak
        ):
            self.stats.spurious_naks += 1
            return True
        return False

    def _line_in(self, chunk: bytes, now: float) -> None:
        if not chunk.strip(b"\r"):
            return
        if self._is_silent(now):
            self.stats.lost_while_disconnected += 1
            return
        self.stats.lines_in += 1
        rule = self._take_rule("in", chunk, ("drop", "corrupt"))
        f = self.faults
        if rule is not None and rule.action == "drop":
            self.stats.dropped_in += 1
            chunk = b""
        elif rule is not None and rule.action == "corrupt":
            self.stats.corrupted_in += 1
            chunk = self._corrupt_body(chunk)
        else:
            if f.drop > 0 and self._rng_in.random() < f.drop:
                self.stats.dropped_in += 1
                chunk = _drop_run(self._rng_in, chunk)
            if chunk and f.corrupt > 0 and self._rng_in.random() < f.corrupt:
                self.stats.corrupted_in += 1
                chunk = _corrupt(self._rng_in, chunk, self._rng_in.randint(1, 3))
        self._received += 1
        go_silent = f.disconnect_every > 0 and self._received % f.disconnect_every == 0
        # Line noise may have created or removed line feeds: the controller reads what arrives.
        out: list[bytes] = []
        for piece in chunk.split(b"\n") if chunk else []:
            out += self.core.receive(piece, now)
        if go_silent:
            self._silent_until = now + f.disconnect_s
            self.stats.disconnects += 1
        self._emit(out, now)

    @staticmethod
    def _corrupt_body(chunk: bytes) -> bytes:
        b = bytearray(chunk)
        i = max(chunk.find(b"$") + 1, 0)
        if i < len(b):
            b[i] = ord("7") if b[i] != ord("7") else ord("3")
        return bytes(b)

    def _emit(self, frames: list[bytes], now: float) -> None:
        f = self.faults
        for frame in frames:
            if self._is_silent(now):
                self.stats.lost_while_disconnected += 1
                continue
            rule = self._take_rule("out", frame, ("drop", "corrupt", "delay"))
            if rule is not None:
                if rule.action == "drop":
                    self.stats.dropped_out += 1
                    continue
                if rule.action == "corrupt":
                    self.stats.corrupted_out += 1
                    self._write_out(self._corrupt_body(frame), now)
                    continue
                self.stats.delayed_out += 1
                self._hold(frame, now + rule.delay_s)
                continue
            if f.drop > 0 and self._rng_out.random() < f.drop:
                self.stats.dropped_out += 1
                frame = _drop_run(self._rng_out, frame)
            if frame and f.corrupt > 0 and self._rng_out.random() < f.corrupt:
                self.stats.corrupted_out += 1
                frame = _corrupt(self._rng_out, frame, self._rng_out.randint(1, 3))
            if frame and f.delay > 0 and self._rng_out.random() < f.delay:
                self.stats.delayed_out += 1
                self._hold(frame, now + f.delay_s)
                continue
            if frame:
                self._write_out(frame, now)

    def _hold(self, frame: bytes, at: float) -> None:
        self._n_delayed += 1
        heapq.heappush(self._delayed, (at, self._n_delayed, frame))

    def _write_out(self, frame: bytes, now: float) -> None:
        if self._is_silent(now):
            self.stats.lost_while_disconnected += 1
            return
        self.stats.frames_out += 1
        try:
            self.write(frame)
        except OSError:
            pass  # the client closed its side: like a cable pulled out

