"""The pickcell's settings (belt, pick window, gripper, retries, timeouts, motion model)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

from laserkit.apps.conveyor import CellLayout, MotionModel, default_layout
from laserkit.errors import InputError
from laserkit.sim.abb_controller import Irb140Motion

__all__ = ["CellConfig"]


@dataclass(frozen=True)
class CellConfig:
    """How the cell behaves (times in cell seconds).

    Parameters
    ----------
    layout : CellLayout
        Belt, pick window, speeds, approach height (calibration of the cell).
    belt_speed_mm_s : float
        Nominal belt speed, used until the encoder gives an estimate.
    max_attempts : int
        Descents per piece (failed grasps and misaligned arrivals) before it is rejected.
    max_replans : int
        Re-plans after arriving late above a piece before it is rejected.
    max_resumes : int
        :meth:`AbbLink.resume` calls for one timed-out motion before it is a device failure.
    max_faults : int
        Device failures in a row (without a completed motion between) before the cell stops.
    poll_period_s : float
        Sensor polling period while idle.
    track_slack_s : float
        Planned wait above a piece before the descent (absorbs timing jitter).
    overhead_s : float
        Initial estimate of the command overhead (send to DONE, beyond the motion time); then
        the median of the last 15 fault-free motions.
    align_tol_mm : float
        Largest predicted offset of the piece from the TCP, along and across its axis, at which
        the gripper is closed.
    late_tol_s : float
        Arriving above a piece this much after the planned descent time means re-planning.
    idle_timeout_s : float
        Stop when no piece has come for this long and nothing is queued.
    max_run_s : float or None
        Stop after this long (remaining pieces are rejected "cell stopped").
    motion : MotionModel
        The robot's motion-time model (the IRB 140 model of the emulator by default).
    """

    layout: CellLayout = field(default_factory=default_layout)
    belt_speed_mm_s: float = 40.0
    max_attempts: int = 3
    max_replans: int = 4
    max_resumes: int = 3
    max_faults: int = 3
    poll_period_s: float = 0.25
    track_slack_s: float = 0.2
    overhead_s: float = 0.03
    align_tol_mm: float = 6.0
    late_tol_s: float = 0.05
    idle_timeout_s: float = 30.0
    max_run_s: float | None = None
    motion: MotionModel = field(default_factory=Irb140Motion)

    def __post_init__(self) -> None:
        if not isinstance(self.layout, CellLayout):
            raise InputError(f"CellConfig layout: expected a CellLayout, got {type(self.layout).__name__}")
        for key in ("max_attempts", "max_replans", "max_resumes", "max_faults"):
            n = getattr(self, key)
            if not isinstance(n, int) or isinstance(n, bool) or n < (1 if key == "max_attempts" else 0):
                raise InputError(f"CellConfig {key}: expected an integer >= {1 if key == 'max_attempts' else 0}, "
                                 f"got {n!r}")  # fmt: skip
        for key in ("belt_speed_mm_s", "poll_period_s", "track_slack_s", "overhead_s", "align_tol_mm", "late_tol_s",
                    "idle_timeout_s"):  # fmt: skip
            v = float(getattr(self, key))
            if not math.isfinite(v) or v < 0 or (v == 0 and key in ("belt_speed_mm_s", "poll_period_s")):
                raise InputError(f"CellConfig {key}: expected a positive number, got {getattr(self, key)!r}")
            object.__setattr__(self, key, v)
        if self.max_run_s is not None and not (math.isfinite(self.max_run_s) and self.max_run_s > 0):
            raise InputError(f"CellConfig max_run_s: expected a positive number or None, got {self.max_run_s!r}")
