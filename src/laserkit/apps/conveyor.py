"""Conveyor tracking for the pickcell: belt encoder, speed estimate, cell layout, pick prediction.

Frames (DESIGN.md): the **belt frame** ``belt`` is fixed in space, as the scan's belt frame at
its frame 0: origin on the belt surface under the laser line, x across the belt, y the direction
of travel, z up. A point lying on the belt that was at ``p`` when the encoder read ``e0`` is at
``p + (e - e0) * y`` when it reads ``e``. ``base_from_belt`` (a :class:`~laserkit.geometry.Pose`,
a calibration of the cell) maps the belt frame into the robot base frame; its z axis must be
vertical (the belt is level), because the robot only grasps with the tool pointing down.

Time: every time here is **cell time** from a :class:`CellClock` (seconds). On hardware that is
the monotonic clock; in simulation it is the emulated robot's time, which runs ``1/time_scale``
times faster than the wall clock, so that the belt, the servos and the robot share one time base.
"""

from __future__ import annotations

import math
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from laserkit.devices.abb_link import TargetPose
from laserkit.errors import InputError
from laserkit.geometry.pose import Pose

__all__ = [
    "CellClock",
    "BeltEncoder",
    "SimulatedConveyor",
    "ConveyorTracker",
    "CellLayout",
    "default_layout",
    "MotionModel",
]


class CellClock:
    """The cell's time base: ``now()`` in cell seconds, ``sleep(dt)`` in cell seconds.

    Parameters
    ----------
    now : callable
        Returns the cell time, s (``time.monotonic`` on hardware; the emulated robot's
        ``EmulatedAbbController.now`` in simulation).
    time_scale : float
        Wall seconds per cell second (1 on hardware; the emulator's ``time_scale`` in simulation).
    """

    def __init__(self, now: Callable[[], float] = time.monotonic, time_scale: float = 1.0) -> None:
        ts = float(time_scale)
        if not math.isfinite(ts) or ts <= 0:
            raise InputError(f"CellClock time_scale must be > 0, got {time_scale!r}")
        self._now = now
        self.time_scale = ts

    def now(self) -> float:
        """Cell time, s."""
        return float(self._now())

    def sleep(self, dt_s: float) -> None:
        """Wait ``dt_s`` cell seconds (nothing if <= 0)."""
        if dt_s > 0:
            time.sleep(dt_s * self.time_scale)

    def sleep_until(self, t_s: float) -> None:
        """Wait until cell time ``t_s`` (re-checks the clock, so it never returns early)."""
        while (left := t_s - self.now()) > 0:
            time.sleep(left * self.time_scale)


@runtime_checkable
class BeltEncoder(Protocol):
    """The belt encoder: belt travel since some origin, mm (increasing while the belt runs)."""

    def position_mm(self) -> float:  # pragma: no cover - protocol
        ...


class SimulatedConveyor:
    """A belt at constant speed with a quantised incremental encoder (simulation).

    Parameters
    ----------
    speed_mm_s : float
        True belt speed, mm per cell second.
    clock : callable
        Cell clock, s.
    mm_per_count : float
        Encoder resolution, mm (0.1 mm: e.g. 2000 counts per turn on a 64 mm roller).
    speed_ripple : float
        Relative amplitude of a slow sinusoidal speed variation (0: constant), period
        ``ripple_period_s``: a belt that is not perfectly steady, for the tracker to follow.
    """

    def __init__(
        self,
        speed_mm_s: float,
        clock: Callable[[], float],
        *,
        mm_per_count: float = 0.1,
        speed_ripple: float = 0.0,
        ripple_period_s: float = 20.0,
    ) -> None:
        checks = (("speed_mm_s", speed_mm_s), ("mm_per_count", mm_per_count), ("ripple_period_s", ripple_period_s))
        for name, v in checks:
            if not math.isfinite(float(v)) or float(v) <= 0:
                raise InputError(f"SimulatedConveyor {name} must be > 0, got {v!r}")
        if not 0.0 <= float(speed_ripple) < 1.0:
            raise InputError(f"SimulatedConveyor speed_ripple must be in [0, 1), got {speed_ripple!r}")
        self.speed_mm_s = float(speed_mm_s)
        self.mm_per_count = float(mm_per_count)
        self.speed_ripple = float(speed_ripple)
        self.ripple_period_s = float(ripple_period_s)
        self._clock = clock
        self._t0 = float(clock())

    def true_position_mm(self, t_s: float | None = None) -> float:
        """Exact belt travel at cell time ``t_s`` (now if None), mm."""
        t = (self._clock() if t_s is None else float(t_s)) - self._t0
        x = self.speed_mm_s * t
        if self.speed_ripple:
            w = 2 * math.pi / self.ripple_period_s
            x += self.speed_mm_s * self.speed_ripple * (1.0 - math.cos(w * t)) / w
        return x

    def true_time_at(self, position_mm: float) -> float:
        """Cell time at which the belt has travelled ``position_mm`` (constant-speed belts only)."""
        if self.speed_ripple:
            raise InputError("true_time_at: only for a belt without speed ripple")
        return self._t0 + position_mm / self.speed_mm_s

    def position_mm(self) -> float:
        """Encoder reading, mm (whole counts)."""
        return math.floor(self.true_position_mm() / self.mm_per_count) * self.mm_per_count


class ConveyorTracker:
    """Belt speed from encoder samples, and belt travel predicted for a future time.

    The speed is the least-squares slope of the samples of the last ``window_s`` seconds
    (at least ``min_span_s`` apart at the ends); before that, ``nominal_speed_mm_s``.

    Parameters
    ----------
    encoder : BeltEncoder
    clock : CellClock
    nominal_speed_mm_s : float
        The belt's configured speed (used until enough samples exist).
    window_s, min_span_s : float
        Averaging window and the shortest span that gives an estimate, cell seconds.
    """

    def __init__(
        self,
        encoder: BeltEncoder,
        clock: CellClock,
        nominal_speed_mm_s: float,
        *,
        window_s: float = 3.0,
        min_span_s: float = 0.5,
    ) -> None:
        if not math.isfinite(nominal_speed_mm_s) or nominal_speed_mm_s <= 0:
            raise InputError(f"ConveyorTracker nominal_speed_mm_s must be > 0, got {nominal_speed_mm_s!r}")
        self.encoder = encoder
        self.clock = clock
        self.nominal_speed_mm_s = float(nominal_speed_mm_s)
        self.window_s = float(window_s)
        self.min_span_s = float(min_span_s)
        self._samples: deque[tuple[float, float]] = deque(maxlen=512)
        self._speed: float | None = None

    def sample(self) -> tuple[float, float]:
        """Read the encoder now; returns ``(t_s, travel_mm)``."""
        t = self.clock.now()
        e = float(self.encoder.position_mm())
        self._samples.append((t, e))
        while self._samples and t - self._samples[0][0] > self.window_s:
            self._samples.popleft()
        self._speed = None
        return t, e

    @property
    def speed_mm_s(self) -> float:
        """Estimated belt speed, mm/s."""
        if self._speed is None:
            s = self._samples
            if len(s) >= 3 and s[-1][0] - s[0][0] >= self.min_span_s:
                t = np.array([a for a, _ in s])
                e = np.array([b for _, b in s])
                t = t - t.mean()
                self._speed = float((t * (e - e.mean())).sum() / (t * t).sum())
            else:
                self._speed = self.nominal_speed_mm_s
        return self._speed

    def travel_at(self, t_s: float) -> float:
        """Belt travel predicted for cell time ``t_s``, mm (from the latest sample)."""
        if not self._samples:
            self.sample()
        t0, e0 = self._samples[-1]
        return e0 + self.speed_mm_s * (float(t_s) - t0)

    def time_at(self, travel_mm: float) -> float:
        """Cell time at which the belt is predicted to have travelled ``travel_mm``."""
        if not self._samples:
            self.sample()
        t0, e0 = self._samples[-1]
        return t0 + (float(travel_mm) - e0) / self.speed_mm_s


class MotionModel(Protocol):
    """The robot's motion-time model: ``duration_s(start, end, speed_mm_s)`` (robot seconds)."""

    def duration_s(self, start: TargetPose, end: TargetPose, speed_mm_s: float) -> float:  # pragma: no cover
        ...


@dataclass(frozen=True)
class CellLayout:
    """Where the belt is for the robot, and how the robot picks (a calibration of the cell).

    Parameters
    ----------
    base_from_belt : Pose
        ``base_from_belt`` (mm); its rotation must keep z vertical (within 1 deg).
    pick_window_mm : (float, float)
        The stretch of the belt (belt y, mm) where the robot picks: ``(start, end)``.
    belt_half_width_mm : float
        Half the belt width (belt x in [-w, w]), mm.
    approach_dz_mm : float
        The hover pose above a pick, mm above the pick pose.
    grasp_height_ratio : float
        The jaws close at this fraction of the piece's height above the belt (0.5: mid-height).
    approach_speed_mm_s, descent_speed_mm_s, place_speed_mm_s : float
        TCP speeds of the approach (MoveJ), the descent and lift (MoveL) and GOTO PLACE / READY.
    ready_pose : TargetPose or None
        Where the robot waits after a place ("back"); None: above the middle of the pick window.
    """

    base_from_belt: Pose
    pick_window_mm: tuple[float, float] = (650.0, 950.0)
    belt_half_width_mm: float = 250.0
    approach_dz_mm: float = 60.0
    grasp_height_ratio: float = 0.5
    approach_speed_mm_s: float = 1500.0
    descent_speed_mm_s: float = 400.0
    place_speed_mm_s: float = 1500.0
    ready_pose: TargetPose | None = None
    _ready: TargetPose = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        p = self.base_from_belt
        if not isinstance(p, Pose) or (p.dst, p.src) != ("base", "belt"):
            got = p.name if isinstance(p, Pose) else type(p).__name__
            raise InputError(f"CellLayout base_from_belt: expected a Pose base_from_belt, got {got}")
        tilt = math.degrees(math.acos(min(1.0, max(-1.0, float(p.R[2, 2])))))
        if tilt > 1.0:
            raise InputError(f"CellLayout base_from_belt: the belt's z axis is {tilt:.2f} deg from vertical "
                             "(max 1 deg)")
        y0, y1 = (float(v) for v in self.pick_window_mm)
        if not (math.isfinite(y0) and math.isfinite(y1) and y0 < y1):
            raise InputError(f"CellLayout pick_window_mm: expected (start, end) with start < end, "
                             f"got {self.pick_window_mm}")
        object.__setattr__(self, "pick_window_mm", (y0, y1))
        for key in ("belt_half_width_mm", "approach_dz_mm", "approach_speed_mm_s", "descent_speed_mm_s",
                    "place_speed_mm_s"):  # fmt: skip
            v = float(getattr(self, key))
            if not math.isfinite(v) or v <= 0:
                raise InputError(f"CellLayout {key} must be > 0, got {v}")
            object.__setattr__(self, key, v)
        if not 0.0 <= self.grasp_height_ratio <= 1.0:
            raise InputError(f"CellLayout grasp_height_ratio must be in [0, 1], got {self.grasp_height_ratio}")
        ready = self.ready_pose
        if ready is None:
            mid = self.belt_to_base([0.0, 0.5 * (y0 + y1), 0.0])[0]
            ready = TargetPose(float(mid[0]), float(mid[1]), float(mid[2]) + 150.0 + self.approach_dz_mm, 0.0)
        object.__setattr__(self, "_ready", ready)

    @property
    def ready(self) -> TargetPose:
        """The "back" pose between picks."""
        return self._ready

    def belt_to_base(self, p_belt: ArrayLike) -> NDArray[np.float64]:
        """Points from the belt frame to the base frame, shape (N, 3), mm."""
        return self.base_from_belt.apply(p_belt)

    def base_to_belt(self, p_base: ArrayLike) -> NDArray[np.float64]:
        """Points from the base frame to the belt frame, shape (N, 3), mm."""
        return self.base_from_belt.inverse().apply(p_base)

    def heading_in_base(self, orientation_rad: float, current_rz_rad: float = 0.0) -> float:
        """Tool heading ``rz`` (rad, base frame) that closes the jaws along a piece axis given in
        the belt frame; of the two equivalent headings (the gripper is symmetric) the one closer to
        ``current_rz_rad``."""
        d = self.base_from_belt.rotate([math.cos(orientation_rad), math.sin(orientation_rad), 0.0])[0]
        rz = math.atan2(d[1], d[0])
        alt = rz - math.copysign(math.pi, rz)
        return rz if abs(math.remainder(rz - current_rz_rad, 2 * math.pi)) <= abs(
            math.remainder(alt - current_rz_rad, 2 * math.pi)
        ) else alt

    def pick_pose(self, center_belt: ArrayLike, orientation_rad: float, height_mm: float,
                  gripper_height_mm: float, current_rz_rad: float = 0.0) -> TargetPose:
        """TCP pose that puts the jaw centre on the piece axis at ``grasp_height_ratio`` of its height.

        Parameters
        ----------
        center_belt : (3,) mm, belt frame (z ignored: the piece lies on the belt)
        orientation_rad : float
            Long axis from belt x, CCW.
        height_mm : float
            Piece height, mm.
        gripper_height_mm : float
            ``H`` of the gripper for this piece (TCP to jaw centre, mm).
        """
        cb = np.asarray(center_belt, dtype=np.float64).reshape(-1)
        c = np.array([cb[0], cb[1], self.grasp_height_ratio * height_mm], dtype=np.float64)
        p = self.belt_to_base(c)[0]
        rz = self.heading_in_base(orientation_rad, current_rz_rad)
        return TargetPose(float(p[0]), float(p[1]), float(p[2]) + gripper_height_mm, rz)

    def hover(self, pick: TargetPose) -> TargetPose:
        """The approach pose ``approach_dz_mm`` above a pick pose."""
        return TargetPose(pick.x_mm, pick.y_mm, pick.z_mm + self.approach_dz_mm, pick.rz_rad)


def default_layout() -> CellLayout:
    """The simulated cell's layout (an assumed geometry, like the emulator's HOME and PLACE).

    The belt crosses in front of the robot: belt x = -base x, belt y = -base y (180 deg about z),
    belt origin (the laser line, on the belt surface) at base (630, 800, -50) mm. The pick window,
    belt y 680..920 mm, is base y +120..-120 mm; the belt spans base x 380..880 mm, so pieces on
    its far side (base x > ~805 mm) are beyond the IRB 140's reach.
    """
    R = np.diag([-1.0, -1.0, 1.0])
    return CellLayout(Pose.from_rt(R, [630.0, 800.0, -50.0], "base", "belt"), pick_window_mm=(680.0, 920.0))
