"""The pickcell gripper: a parallel gripper driven by one or two AX-12A servos.

The geometry model (:class:`laserkit.robot.gripper.ParallelGripper`) says which finger angle
``gamma`` holds a piece of length ``L``; this driver turns ``gamma`` into servo goals, closes
with a limited torque and decides from the servos' own status whether a piece is held::

    with DynamixelBus("/dev/ttyUSB0", 1_000_000) as bus:
        g = AxGripper(bus, GripperConfig())
        g.start()                       # attach, check the model, torque limit, torque on
        g.open(52.0)                    # open around a 52 mm piece (plus the clearance)
        r = g.grasp(52.0)               # close; r.gripped, r.measured_length_mm, r.reason
        g.holding()                     # after lifting: still stalled on the piece?
        g.release()

Servo-angle mapping (one :class:`JawServo` per servo)::

    servo_angle = zero_rad + sign * ratio * (gamma - gamma_ref_rad)

``zero_rad`` is the servo angle (rad, 0 at the centre tick) when the finger stands at
``gamma_ref_rad`` (90 deg by default, fingers vertical); ``sign`` is +1 when the servo turns
counter-clockwise (seen from its horn) as ``gamma`` grows, -1 for the mirrored servo of the other
finger; ``ratio`` is the servo radians per radian of ``gamma`` (1 for a direct drive, the gear
ratio otherwise). With two servos each drives one finger and the piece length is the sum of the
two half-lengths ``(D1 - 2 D3 cos(beta) - D2 cos(gamma_i)) / 2``; with one servo it drives both
fingers through a linkage and ``L = D1 - 2 D3 cos(beta) - D2 cos(gamma)``.

Grasp detection (docs/dynamixel.md): the torque is limited (0.4 of the stall torque by default)
and the goal lies ``squeeze_mm`` inside the piece, so a servo that closes on a piece stops short
of its goal with ``moving`` still set and ``|load|`` at the torque limit. A servo that reaches its
goal met nothing. :meth:`AxGripper.grasp` polls the status of each servo until every one is
either *stalled* (moving, ``|load| >= stall_load_ratio * torque limit``, angle still for
``stall_time_s``, short of the goal) or *at its goal*, within a bounded time; the stalled angles
give the measured length, which must agree with the expected one within ``length_tol_mm``.

Errors: a servo that does not answer raises :class:`~laserkit.errors.DeviceTimeoutError` (after
the bus's own retries); a servo that neither stalls nor reaches its goal in time raises
:class:`~laserkit.errors.DeviceTimeoutError`; an overload alarm (the jaws jammed) is recovered
(torque limit rewritten) and the command repeated up to ``max_recoveries`` times, then
:class:`GripperError`. All are :class:`~laserkit.errors.DeviceError` (exit code 4 in the CLI).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from laserkit.devices.dynamixel import DynamixelBus, Servo, ServoStatus
from laserkit.errors import DeviceError, DeviceTimeoutError, InputError
from laserkit.robot.gripper import GripperRangeError, ParallelGripper

__all__ = [
    "JawServo",
    "GripperConfig",
    "GraspResult",
    "HoldCheck",
    "GripperError",
    "AxGripper",
    "cell_gripper_geometry",
    "AX_TICK_RAD",
]

AX_TICK_RAD = math.radians(300.0 / 1024.0)
"""One AX-12A position tick, rad (300 deg over 1024 ticks)."""


def cell_gripper_geometry() -> ParallelGripper:
    """The pickcell's gripper geometry (an **assumption**, like the defaults of ParallelGripper).

    D1 = 90 mm, D2 = 60 mm, D3 = 20 mm, beta = 60 deg, l = 30 mm, gamma in [25, 120] deg: lengths
    15.6 to 100.0 mm, heights 72.7 to 107.3 mm. Cork pieces of 20 to 120 mm then include some
    that are too long for it, as in the published cell. Replace with the real gripper's dimensions.
    """
    return ParallelGripper(
        d1_mm=90.0, d2_mm=60.0, d3_mm=20.0, beta_rad=math.radians(60.0), l_mm=30.0,
        gamma_min_rad=math.radians(25.0), gamma_max_rad=math.radians(120.0),
    )  # fmt: skip


class GripperError(DeviceError):
    """The gripper failed in a way retries did not fix (alarm that does not clear, wrong servo model)."""


@dataclass(frozen=True)
class JawServo:
    """One servo of the gripper and its angle mapping.

    ``servo_angle = zero_rad + sign * ratio * (gamma - gamma_ref)`` (rad).

    Parameters
    ----------
    servo_id : int
        Dynamixel id (1..253).
    zero_rad : float
        Servo angle at ``gamma = gamma_ref``, rad.
    sign : int
        +1 or -1 (mirrored servo).
    ratio : float
        Servo radians per radian of gamma (> 0).
    """

    servo_id: int
    zero_rad: float = 0.0
    sign: int = 1
    ratio: float = 1.0

    def __post_init__(self) -> None:
        if not isinstance(self.servo_id, int) or isinstance(self.servo_id, bool) or not 0 <= self.servo_id <= 253:
            raise InputError(f"JawServo servo_id: expected an integer in 0..253, got {self.servo_id!r}")
        if self.sign not in (1, -1):
            raise InputError(f"JawServo sign: expected +1 or -1, got {self.sign!r}")
        for key in ("zero_rad", "ratio"):
            v = float(getattr(self, key))
            if not math.isfinite(v):
                raise InputError(f"JawServo {key}: not finite ({v})")
            object.__setattr__(self, key, v)
        if self.ratio <= 0:
            raise InputError(f"JawServo ratio must be > 0, got {self.ratio}")

    def servo_angle(self, gamma_rad: float, gamma_ref_rad: float) -> float:
        """Servo angle (rad) for finger angle ``gamma_rad``."""
        return self.zero_rad + self.sign * self.ratio * (float(gamma_rad) - gamma_ref_rad)

    def gamma(self, servo_angle_rad: float, gamma_ref_rad: float) -> float:
        """Finger angle (rad) for a servo angle (the inverse of :meth:`servo_angle`)."""
        return gamma_ref_rad + (float(servo_angle_rad) - self.zero_rad) / (self.sign * self.ratio)


@dataclass(frozen=True)
class GripperConfig:
    """Geometry, servo mapping, torque and detection thresholds of the gripper.

    Parameters
    ----------
    geometry : ParallelGripper
        The finger mechanism (default :func:`cell_gripper_geometry`).
    jaws : tuple of JawServo
        One or two servos (default ids 11 and 12, mirrored, centred at gamma = 90 deg).
    gamma_ref_rad : float
        Reference finger angle of the mapping, rad.
    torque_limit : float
        Squeeze torque, fraction of the stall torque (0.3-0.5 is gentle on cork).
    close_speed_rad_s, open_speed_rad_s : float
        Servo speeds, rad/s (AX-12A no-load speed: 6.2 rad/s).
    open_clearance_mm : float
        Opening around a piece: the jaws open to ``L + 2 * clearance`` (at most L_max).
    squeeze_mm : float
        The closing goal lies this much inside the piece (``L - squeeze``), so that the servos
        push on it; at least ``min_squeeze_mm`` is needed to tell a stall from the goal.
    min_squeeze_mm, min_clearance_mm : float
        Margins that define :attr:`grasp_range_mm` inside the mechanism's length range.
    stall_load_ratio : float
        A stalled servo reports ``|load| >= ratio * torque_limit``.
    stall_tol_rad : float
        Angle changes below this count as standing still; also the "at goal" tolerance (2 ticks).
    stall_time_s : float
        A servo must stand still this long (and at least two polls) to count as stalled.
    length_tol_mm : float
        Largest difference between the measured (stalled) and the expected length.
    timeout_factor, timeout_margin_s : float
        A motion is given ``factor * travel / speed + margin`` seconds.
    poll_interval_s : float
        Pause between status polls (0: poll back to back; a READ takes about 1 ms).
    max_recoveries : int
        Overload alarms recovered per command before :class:`GripperError`.
    """

    geometry: ParallelGripper = field(default_factory=cell_gripper_geometry)
    jaws: tuple[JawServo, ...] = (JawServo(11, 0.0, 1), JawServo(12, 0.0, -1))
    gamma_ref_rad: float = math.pi / 2
    torque_limit: float = 0.4
    close_speed_rad_s: float = 3.0
    open_speed_rad_s: float = 5.0
    open_clearance_mm: float = 10.0
    squeeze_mm: float = 10.0
    min_squeeze_mm: float = 3.0
    min_clearance_mm: float = 8.0
    stall_load_ratio: float = 0.7
    stall_tol_rad: float = 2 * AX_TICK_RAD
    stall_time_s: float = 0.03
    length_tol_mm: float = 8.0
    timeout_factor: float = 2.0
    timeout_margin_s: float = 0.5
    poll_interval_s: float = 0.0
    max_recoveries: int = 1

    def __post_init__(self) -> None:
        if not isinstance(self.geometry, ParallelGripper):
            raise InputError(f"GripperConfig geometry: expected a ParallelGripper, got {type(self.geometry).__name__}")
        jaws = tuple(self.jaws)
        if not 1 <= len(jaws) <= 2 or not all(isinstance(j, JawServo) for j in jaws):
            raise InputError(f"GripperConfig jaws: expected 1 or 2 JawServo, got {self.jaws!r}")
        if len({j.servo_id for j in jaws}) != len(jaws):
            raise InputError(f"GripperConfig jaws: servo ids must differ, got {[j.servo_id for j in jaws]}")
        object.__setattr__(self, "jaws", jaws)
        positive = ("torque_limit", "close_speed_rad_s", "open_speed_rad_s", "stall_load_ratio", "stall_tol_rad",
                    "timeout_factor")  # fmt: skip
        non_negative = ("open_clearance_mm", "squeeze_mm", "min_squeeze_mm", "min_clearance_mm", "stall_time_s",
                        "length_tol_mm", "timeout_margin_s", "poll_interval_s")  # fmt: skip
        for key in ("gamma_ref_rad", *positive, *non_negative):
            v = float(getattr(self, key))
            if not math.isfinite(v):
                raise InputError(f"GripperConfig {key}: not finite ({v})")
            if key in positive and v <= 0 or key in non_negative and v < 0:
                raise InputError(f"GripperConfig {key} must be {'> 0' if key in positive else '>= 0'}, got {v}")
            object.__setattr__(self, key, v)
        if not self.torque_limit <= 1.0 or not self.stall_load_ratio <= 1.0:
            raise InputError("GripperConfig torque_limit and stall_load_ratio must be <= 1")
        if self.squeeze_mm < self.min_squeeze_mm:
            raise InputError(f"GripperConfig squeeze_mm ({self.squeeze_mm}) < min_squeeze_mm ({self.min_squeeze_mm})")
        if not isinstance(self.max_recoveries, int) or self.max_recoveries < 0:
            raise InputError(f"GripperConfig max_recoveries: expected an integer >= 0, got {self.max_recoveries!r}")
        lo, hi = self.grasp_range_mm
        if lo >= hi:
            raise InputError(f"GripperConfig: no length can be grasped with these margins ({lo:.1f} >= {hi:.1f} mm)")

    # ------------------------------------------------------------------ geometry helpers
    @property
    def ids(self) -> list[int]:
        return [j.servo_id for j in self.jaws]

    @property
    def grasp_range_mm(self) -> tuple[float, float]:
        """Piece lengths the gripper grasps reliably, mm: the mechanism's range narrowed by
        ``min_squeeze_mm`` at the short end and ``min_clearance_mm`` at the long end."""
        lo, hi = self.geometry.length_range_mm
        return lo + self.min_squeeze_mm, hi - self.min_clearance_mm

    def can_grasp(self, length_mm: float) -> bool:
        """True if ``length_mm`` (finite) lies in :attr:`grasp_range_mm`."""
        lo, hi = self.grasp_range_mm
        return bool(math.isfinite(length_mm) and lo <= length_mm <= hi)

    def servo_angles(self, gamma_rad: float) -> list[float]:
        """Goal angle of each servo for finger angle ``gamma_rad``, rad."""
        return [j.servo_angle(gamma_rad, self.gamma_ref_rad) for j in self.jaws]

    def gamma_for(self, length_mm: float) -> float:
        """``gamma`` for a length clipped to the mechanism's range, rad."""
        lo, hi = self.geometry.length_range_mm
        return float(self.geometry.gamma_for_length(min(max(length_mm, max(lo, 1e-6)), hi)))

    def length_from_angles(self, angles_rad: Sequence[float]) -> float:
        """Distance between the jaws for the given servo angles, mm (see the module docstring)."""
        g = self.geometry
        off = g.d1_mm - 2.0 * g.d3_mm * math.cos(g.beta_rad)
        gammas = [j.gamma(a, self.gamma_ref_rad) for j, a in zip(self.jaws, angles_rad, strict=True)]
        if len(gammas) == 1:
            return off - g.d2_mm * math.cos(gammas[0])
        return sum((off - g.d2_mm * math.cos(gi)) / 2.0 for gi in gammas)

    def open_length_mm(self, length_mm: float | None) -> float:
        """Jaw opening used around a piece of ``length_mm`` (None: fully open), mm."""
        hi = self.geometry.length_range_mm[1]
        return hi if length_mm is None else min(length_mm + 2.0 * self.open_clearance_mm, hi)


@dataclass(frozen=True)
class GraspResult:
    """What :meth:`AxGripper.grasp` found.

    Attributes
    ----------
    gripped : bool
        Every servo stalled on the piece at a width that agrees with the expected length.
    reason : str
        Why not (empty when gripped).
    expected_length_mm : float
    measured_length_mm : float or None
        Jaw distance from the final servo angles, mm.
    loads : tuple of float
        Present load of each servo at the end, fraction of max torque.
    angles_rad : tuple of float
        Final servo angles, rad.
    elapsed_s : float
        Time from the close command to the decision (gripper clock), s.
    polls : int
        Status polls made.
    recoveries : int
        Overload alarms recovered during the grasp.
    """

    gripped: bool
    reason: str
    expected_length_mm: float
    measured_length_mm: float | None
    loads: tuple[float, ...]
    angles_rad: tuple[float, ...]
    elapsed_s: float
    polls: int
    recoveries: int = 0


@dataclass(frozen=True)
class HoldCheck:
    """Result of :meth:`AxGripper.holding`: is the piece still between the jaws?"""

    holding: bool
    reason: str
    measured_length_mm: float
    loads: tuple[float, ...]


class AxGripper:
    """Driver of the AX-12A parallel gripper on a :class:`DynamixelBus`.

    Parameters
    ----------
    bus : DynamixelBus
        An open bus.
    config : GripperConfig
    clock : callable
        Monotonic clock, seconds (the emulator's clock in simulation).
    sleep : callable
        ``sleep(seconds)`` in the same time base as ``clock`` (used between polls only when
        ``poll_interval_s > 0``).
    """

    def __init__(
        self,
        bus: DynamixelBus,
        config: GripperConfig | None = None,
        *,
        clock: Callable[[], float] = time.monotonic,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.bus = bus
        self.config = config if config is not None else GripperConfig()
        if not isinstance(self.config, GripperConfig):
            raise InputError(f"AxGripper config: expected a GripperConfig, got {type(self.config).__name__}")
        self._clock = clock
        self._sleep = sleep
        self._servos: list[Servo] = []
        self._last_length_mm: float | None = None
        self.recoveries = 0
        """Overload alarms recovered over the gripper's life."""

    # ------------------------------------------------------------------ set-up
    def start(self) -> float:
        """Attach the servos, check they are AX-12, check the goals of the whole gamma range against
        their angle limits, set the torque limit and switch torque on.

        Returns
        -------
        float
            The present jaw distance, mm.

        Raises
        ------
        DeviceTimeoutError
            A servo does not answer.
        GripperError
            A servo is not an AX-12/AX-12A.
        InputError
            The mapping puts a goal outside a servo's angle limits.
        """
        cfg = self.config
        servos = [self.bus.servo(i) for i in cfg.ids]
        for s in servos:
            if s.model_number != 12:
                raise GripperError(f"gripper servo {s.id} on {self.bus.port} is a {s.model}, expected an AX-12A")
        g = cfg.geometry
        for gamma in (g.gamma_min_rad, g.gamma_max_rad):
            for s, a in zip(servos, cfg.servo_angles(gamma), strict=True):
                s.goal_ticks(a)  # InputError if outside the range or the angle limits
        for s in servos:
            s.set_torque_limit(cfg.torque_limit)
            s.set_torque(True)
        self._servos = servos
        return self.length_mm()

    def _need_started(self) -> list[Servo]:
        if not self._servos:
            raise DeviceError("gripper: call start() first")
        return self._servos

    # ------------------------------------------------------------------ state
    def statuses(self) -> list[ServoStatus]:
        """One status READ per servo."""
        return [s.status() for s in self._need_started()]

    def length_mm(self) -> float:
        """Present jaw distance from the servo angles, mm."""
        return self.config.length_from_angles([s.angle_rad for s in self.statuses()])

    # ------------------------------------------------------------------ commands
    def _command(self, gamma_rad: float, speed_rad_s: float) -> list[float]:
        servos = self._need_started()
        goals = self.config.servo_angles(gamma_rad)
        self.bus.move_to([s.id for s in servos], goals, speed_rad_s)
        return goals

    def _timeout_s(self, goals: Sequence[float], speed_rad_s: float, statuses: Sequence[ServoStatus]) -> float:
        travel = max(abs(g - st.angle_rad) for g, st in zip(goals, statuses, strict=True))
        c = self.config
        return c.timeout_factor * travel / speed_rad_s + c.timeout_margin_s

    def _recover(self, st: ServoStatus, what: str, used: int) -> None:
        """Recover an overload alarm (or raise once the budget is used)."""
        c = self.config
        if used >= c.max_recoveries:
            raise GripperError(
                f"gripper servo {st.servo_id} on {self.bus.port}: alarm {', '.join(st.errors)} during {what} "
                f"persists after {used} recoveries (jaws jammed or overloaded)"
            )
        servo = self.bus.servo(st.servo_id)
        servo.recover()
        servo.set_torque_limit(c.torque_limit)
        self.recoveries += 1

    def open(self, length_mm: float | None = None, *, wait: bool = True) -> float | None:
        """Open the jaws around a piece of ``length_mm`` (``L + 2 clearance``), or fully (None).

        With ``wait=False`` only the goal is sent (the servos open while the robot moves); call
        :meth:`wait_stopped` before descending. Returns the jaw distance reached (mm) when waiting.

        Raises
        ------
        DeviceTimeoutError
            The jaws did not reach the opening in time.
        """
        target = self.config.open_length_mm(length_mm)
        self._command(self.config.gamma_for(target), self.config.open_speed_rad_s)
        if not wait:
            return None
        return self.wait_stopped("open")

    def wait_stopped(self, what: str = "open") -> float:
        """Wait until every servo has reached its goal; returns the jaw distance, mm.

        Raises
        ------
        DeviceTimeoutError
            Not there within the motion's time bound.
        GripperError
            An alarm that recovery does not clear.
        """
        c = self.config
        t0 = self._clock()
        sts = self.statuses()
        goals = [st.goal_angle_rad for st in sts]
        deadline = t0 + self._timeout_s(goals, c.open_speed_rad_s, sts)
        used = 0
        while True:
            bad = [st for st in sts if st.errors]
            if bad:
                self._recover(bad[0], what, used)
                used += 1
                self.bus.move_to([st.servo_id for st in sts], goals, c.open_speed_rad_s)
            elif all(not st.moving and abs(st.angle_rad - st.goal_angle_rad) <= c.stall_tol_rad for st in sts):
                return c.length_from_angles([st.angle_rad for st in sts])
            if self._clock() > deadline:
                tol = c.stall_tol_rad
                late = [st.servo_id for st in sts if st.moving or abs(st.angle_rad - st.goal_angle_rad) > tol]
                raise DeviceTimeoutError(
                    f"gripper servos {late} on {self.bus.port} did not reach their goals ({what}) within "
                    f"{deadline - t0:.2f} s: blocked jaws or a servo without torque"
                )
            if c.poll_interval_s > 0:
                self._sleep(c.poll_interval_s)
            sts = self.statuses()

    def grasp(self, length_mm: float) -> GraspResult:
        """Close on a piece expected to be ``length_mm`` long and decide whether it is held.

        Parameters
        ----------
        length_mm : float
            Expected piece length between the jaws, mm, within :attr:`GripperConfig.grasp_range_mm`.

        Returns
        -------
        GraspResult
            ``gripped`` False (with the reason) when the jaws closed on nothing or at a width far
            from ``length_mm`` — the caller opens and tries again.

        Raises
        ------
        GripperRangeError
            ``length_mm`` outside the grasp range (nothing is sent).
        DeviceTimeoutError
            A servo did not answer, or neither stalled nor reached its goal in time.
        GripperError
            An overload alarm that recovery does not clear.
        """
        c = self.config
        L = float(length_mm)
        if not c.can_grasp(L):
            lo, hi = c.grasp_range_mm
            raise GripperRangeError(
                f"gripper: cannot grasp a piece of {L:.2f} mm (grasp range {lo:.2f} to {hi:.2f} mm)", L, (lo, hi)
            )
        lo_mech = c.geometry.length_range_mm[0]
        goal_len = max(L - c.squeeze_mm, lo_mech)
        self._last_length_mm = L
        t0 = self._clock()
        goals = self._command(c.gamma_for(goal_len), c.close_speed_rad_s)
        sts = self.statuses()
        deadline = t0 + self._timeout_s(goals, c.close_speed_rad_s, sts)
        n = len(goals)
        still_since: list[float | None] = [None] * n
        still_polls = [0] * n
        last_angle = [st.angle_rad for st in sts]
        polls, used = 1, 0
        while True:
            now = self._clock()
            bad = [st for st in sts if st.errors]
            if bad:
                self._recover(bad[0], "grasp", used)
                used += 1
                self.bus.move_to(c.ids, goals, c.close_speed_rad_s)
                still_since, still_polls = [None] * n, [0] * n
            else:
                state = []
                for k, (st, goal) in enumerate(zip(sts, goals, strict=True)):
                    if abs(st.angle_rad - last_angle[k]) <= c.stall_tol_rad / 2:
                        if still_since[k] is None:
                            still_since[k] = now
                        still_polls[k] += 1
                    else:
                        still_since[k], still_polls[k] = None, 0
                    last_angle[k] = st.angle_rad
                    at_goal = abs(st.angle_rad - goal) <= c.stall_tol_rad
                    pushing = abs(st.load_fraction) >= c.stall_load_ratio * c.torque_limit
                    since = still_since[k]
                    still = since is not None and still_polls[k] >= 2 and now - since >= c.stall_time_s
                    if at_goal and not st.moving:
                        state.append("goal")
                    elif pushing and still and not at_goal:
                        state.append("stalled")
                    else:
                        state.append("moving")
                if "moving" not in state:
                    return self._grasp_result(L, sts, state, now - t0, polls, used)
            if now > deadline:
                raise DeviceTimeoutError(
                    f"gripper servos {c.ids} on {self.bus.port} neither stalled on the piece nor reached their "
                    f"goals within {deadline - t0:.2f} s (loads {[round(st.load_fraction, 2) for st in sts]})"
                )
            if c.poll_interval_s > 0:
                self._sleep(c.poll_interval_s)
            sts = self.statuses()
            polls += 1

    def _grasp_result(
        self, L: float, sts: list[ServoStatus], state: list[str], elapsed: float, polls: int, used: int
    ) -> GraspResult:
        c = self.config
        angles = tuple(st.angle_rad for st in sts)
        loads = tuple(st.load_fraction for st in sts)
        measured = c.length_from_angles(angles)
        if all(s == "stalled" for s in state):
            if abs(measured - L) <= c.length_tol_mm:
                return GraspResult(True, "", L, measured, loads, angles, elapsed, polls, used)
            reason = f"jaws stalled at {measured:.1f} mm, expected {L:.1f} +- {c.length_tol_mm:.0f} mm (wrong object?)"
        elif all(s == "goal" for s in state):
            reason = f"jaws closed to {measured:.1f} mm without resistance: no piece between them"
        else:
            free = [st.servo_id for st, s in zip(sts, state, strict=True) if s == "goal"]
            reason = f"only some jaws met the piece (servos {free} closed freely, {measured:.1f} mm)"
        return GraspResult(False, reason, L, measured, loads, angles, elapsed, polls, used)

    def holding(self) -> HoldCheck:
        """After a grasp: is every servo still pushing on the piece short of its goal?"""
        c = self.config
        sts = self.statuses()
        measured = c.length_from_angles([st.angle_rad for st in sts])
        loads = tuple(st.load_fraction for st in sts)
        for st in sts:
            if st.errors:
                return HoldCheck(False, f"servo {st.servo_id} reports {', '.join(st.errors)}", measured, loads)
            short = abs(st.angle_rad - st.goal_angle_rad) > c.stall_tol_rad
            pushing = abs(st.load_fraction) >= c.stall_load_ratio * c.torque_limit
            if not (short and pushing):
                why = (f"servo {st.servo_id} is no longer pushing on the piece (jaws at {measured:.1f} mm, "
                       f"load {st.load_fraction:+.2f}): piece lost")
                return HoldCheck(False, why, measured, loads)
        L = self._last_length_mm
        if L is not None and abs(measured - L) > c.length_tol_mm:
            return HoldCheck(False, f"jaws at {measured:.1f} mm, the piece was {L:.1f} mm", measured, loads)
        return HoldCheck(True, "", measured, loads)

    def release(self, *, wait: bool = True) -> float | None:
        """Open around the last piece (fully if none) to let it go; see :meth:`open`."""
        return self.open(self._last_length_mm, wait=wait)

    def relax(self) -> None:
        """Torque off on every servo."""
        for s in self._need_started():
            s.set_torque(False)

    def servo_ids(self) -> list[int]:
        return list(self.config.ids)

    def goal_angles_for_length(self, length_mm: float) -> np.ndarray:
        """Servo goals (rad), shape (n_servos,), that put the jaws ``length_mm`` apart."""
        return np.asarray(self.config.servo_angles(self.config.gamma_for(length_mm)), dtype=np.float64)
