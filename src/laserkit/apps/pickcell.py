"""The pickcell: scan cork pieces on a moving belt, pick each one with the ABB robot and the AX-12
gripper, place it, and account for every piece.

The cell is the state machine of :mod:`laserkit.apps.pickcell_fsm` (an explicit transition
table) run by :class:`PickCell` on real device drivers: an :class:`~laserkit.devices.abb_link.AbbLink`
to the robot controller, an :class:`~laserkit.devices.gripper.AxGripper` on a Dynamixel bus, a
:class:`~laserkit.apps.pickcell_sensor.PieceSensor` (the profiler) and a belt encoder through a
:class:`~laserkit.apps.conveyor.ConveyorTracker`. The same code runs on hardware and in
simulation (:mod:`laserkit.apps.pickcell_sim` puts emulated devices behind the same drivers).

Conveyor tracking: a piece measured at belt position ``c`` when the encoder read ``e0`` is at
``c + (e(t) - e0) y`` at time ``t``, with ``e(t)`` extrapolated from the encoder at the measured
belt speed. :func:`plan_intercept` finds the earliest close time ``t`` (inside the pick window)
such that the robot can move above the piece's position at ``t``, wait ``track_slack_s`` and
descend, using the robot's motion-time model and the command overhead learnt from the link
(PC time from sending a move to its DONE, minus the robot's own motion time). The descent is
sent at ``t - descent - overhead``; after it, the piece's predicted offset from the TCP is checked
against ``align_tol_mm`` before the gripper closes.

Every piece the sensor reports ends **placed** or **rejected with a reason** (too big or too
small for the gripper — before any motion —, not measured, passed the pick window, unreachable,
grip failed after the allowed attempts, dropped during the lift, device failure). Robot motions
that time out are resumed (:meth:`AbbLink.resume`), never re-sent, so no motion runs twice.
"""

from __future__ import annotations

import math
from collections import Counter, deque
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from laserkit.apps.conveyor import CellClock, ConveyorTracker
from laserkit.apps.pickcell_books import CellReport, PieceOutcome, PieceRecord
from laserkit.apps.pickcell_config import CellConfig
from laserkit.apps.pickcell_fsm import IGNORE, Event, State, transition_table
from laserkit.apps.pickcell_log import EventLog
from laserkit.apps.pickcell_plan import Intercept, plan_intercept
from laserkit.apps.pickcell_sensor import MeasuredPiece, PieceSensor, ScanFailure
from laserkit.devices.abb_link import AbbCommandError, AbbLink, MoveResult, TargetPose
from laserkit.devices.gripper import AxGripper
from laserkit.errors import DeviceError, DeviceTimeoutError, InputError, LaserkitError, ProtocolError

__all__ = [
    "CellConfig",
    "Intercept",
    "plan_intercept",
    "PieceOutcome",
    "CellReport",
    "PickCell",
    "run_demo",
]

_PHASE_OF = {
    State.APPROACH: "move", State.TRACK: "track", State.DESCEND: "move", State.RETREAT: "move",
    State.GRIP: "grip", State.LIFT: "place", State.VERIFY: "place", State.TO_PLACE: "place", State.RELEASE: "place",
}  # fmt: skip


# ---------------------------------------------------------------------------------- the cell
class PickCell:
    """The cell's controller: runs the transition table on the devices.

    Parameters
    ----------
    link : AbbLink
        Open link to the robot controller (with ``eta_scale`` = the clock's time scale).
    gripper : AxGripper
        The gripper (``start()`` is called by :meth:`start`).
    sensor : PieceSensor
        The profiler.
    tracker : ConveyorTracker
        The belt encoder and speed estimate.
    clock : CellClock
        Cell time.
    config : CellConfig
    log : EventLog, optional
        Where the events go (an in-memory log by default).
    """

    def __init__(
        self,
        link: AbbLink,
        gripper: AxGripper,
        sensor: PieceSensor,
        tracker: ConveyorTracker,
        clock: CellClock,
        config: CellConfig | None = None,
        log: EventLog | None = None,
    ) -> None:
        if not isinstance(sensor, PieceSensor):
            raise InputError(f"PickCell sensor: {type(sensor).__name__} does not implement PieceSensor.poll")
        self.link = link
        self.gripper = gripper
        self.sensor = sensor
        self.tracker = tracker
        self.clock = clock
        self.config = config if config is not None else CellConfig()
        self.log = log if log is not None else EventLog()
        if self.log.clock is None:
            self.log.clock = clock.now
        self.table = transition_table()
        self.state = State.WAIT
        self.pieces: dict[int, PieceRecord] = {}
        self.queue: list[PieceRecord] = []
        self.current: PieceRecord | None = None
        self.pose: TargetPose | None = None
        self.moves: list[dict[str, Any]] = []
        self.counters: Counter[str] = Counter()
        self._intake: list[MeasuredPiece | ScanFailure] = []
        self._examined: PieceRecord | None = None
        self._plan: Intercept | None = None
        self._overheads: deque[float] = deque(maxlen=15)
        self._fault = ""
        self._abort_reason = ""
        self._faults_in_row = 0
        self._phase: tuple[int, str, float] | None = None
        self._t_start = 0.0
        self._t_last_intake = 0.0
        self._max_pieces: int | None = None
        self._stopped_by = "finished"
        self._link_retries0 = 0
        self._started = False
        self._activities: dict[State, Callable[[], Event]] = {
            State.WAIT: self._do_wait, State.SCAN: self._do_scan, State.MEASURE: self._do_measure,
            State.SELECT: self._do_select, State.APPROACH: self._do_approach, State.TRACK: self._do_track,
            State.DESCEND: self._do_descend, State.GRIP: self._do_grip, State.RETREAT: self._do_retreat,
            State.LIFT: self._do_lift, State.VERIFY: self._do_verify, State.TO_PLACE: self._do_to_place,
            State.RELEASE: self._do_release, State.RETURN: self._do_return, State.FAULT: self._do_fault,
            State.PARK: self._do_park, State.DRAIN: self._do_drain,
        }  # fmt: skip
        self._actions: dict[str, Callable[[], None]] = {
            "none": lambda: None,
            "enqueue": self._act_enqueue,
            "reject_too_big": self._act_reject_examined,
            "reject_too_small": self._act_reject_examined,
            "reject_unmeasured": self._act_reject_examined,
            "reject_window": self._act_reject_current,
            "reject_unreachable": self._act_reject_current,
            "reject_grip_failed": self._act_reject_current,
            "reject_dropped": self._act_reject_current,
            "reject_device": self._act_reject_current,
            "reject_all_device": self._act_reject_all,
            "reject_stopped": self._act_reject_stopped,
            "count_replan": self._act_count_replan,
            "count_grip_miss": self._act_count_grip_miss,
            "mark_placed": self._act_mark_placed,
        }

    # ------------------------------------------------------------------ running
    @property
    def overhead_s(self) -> float:
        """Command overhead estimate, cell s (median of recent fault-free motions)."""
        if not self._overheads:
            return self.config.overhead_s
        return float(np.median(self._overheads))

    def start(self) -> None:
        """Open the session, home the robot, start and open the gripper.

        Raises
        ------
        DeviceError
            A device does not answer (after the drivers' own retries).
        """
        self._t_start = self._t_last_intake = self.clock.now()
        self._link_retries0 = self.link.stats.retries
        self.log.write("start", pick_window_mm=self.config.layout.pick_window_mm,
                       grasp_range_mm=self.gripper.config.grasp_range_mm, belt_speed_mm_s=self.config.belt_speed_mm_s)
        self.link.ping()
        status, _, why = self._robot("GOTO HOME", lambda: self.link.home(self.config.layout.place_speed_mm_s))
        if status != "done":
            raise DeviceError(f"pickcell start: {why}")
        self.gripper.start()
        self.gripper.open(None)
        self.tracker.sample()
        self._started = True

    def run(self, max_pieces: int | None = None) -> CellReport:
        """Run until ``max_pieces`` pieces have an outcome (and nothing is queued), or the sensor
        has been quiet for ``idle_timeout_s``, or a device failure stops the cell.

        Returns
        -------
        CellReport
        """
        if max_pieces is not None and (not isinstance(max_pieces, int) or max_pieces < 0):
            raise InputError(f"max_pieces: expected an integer >= 0 or None, got {max_pieces!r}")
        self._max_pieces = max_pieces
        if not self._started:
            self.start()
        self.state = State.WAIT
        while self.state is not State.STOPPED:
            self._step()
        return self.report()

    def _step(self) -> None:
        state = self.state
        if self._out_of_time() and state in (State.WAIT, State.SCAN, State.SELECT):
            self._stopped_by = "max_run_s"
            self._reject_everything(f"cell stopped: run time limit of {self.config.max_run_s:.0f} s")
            self.state = State.STOPPED
            return
        event = self._activities[state]()
        t = self.table[(state, event)]
        if t is IGNORE:
            raise RuntimeError(f"pickcell: activity of {state.name} produced {event.name}, which it ignores")
        piece = self._examined if state is State.MEASURE and self._examined is not None else self.current
        self.log.write("transition", piece=piece.id if piece else None, state=state.name, event=event.name,
                       next=t.target.name, action=t.action)  # fmt: skip
        self._actions[t.action]()
        self._phase_to(t.target)
        self.state = t.target

    def _out_of_time(self) -> bool:
        m = self.config.max_run_s
        return m is not None and self.clock.now() - self._t_start > m

    def report(self) -> CellReport:
        outcomes = []
        unresolved = []
        for p in sorted(self.pieces.values(), key=lambda q: q.id):
            if p.status in ("placed", "rejected"):
                outcomes.append(PieceOutcome(
                    p.id, p.status, p.reason, p.ref, p.attempts, p.grip_misses, p.replans,
                    p.measurement.length_mm if p.measurement is not None else None, p.t_intake_s,
                    p.t_done_s if p.t_done_s is not None else p.t_intake_s,
                ))  # fmt: skip
            else:
                unresolved.append(p.id)
        c = self.counters
        retries = {
            "link_retransmissions": self.link.stats.retries - self._link_retries0,
            "resumes": c["resumes"], "reconnects": c["reconnects"], "grip_misses": c["grip_misses"],
            "replans": c["replans"], "gripper_recoveries": self.gripper.recoveries,
        }  # fmt: skip
        return CellReport(tuple(outcomes), tuple(unresolved), retries, list(self.moves), self.link.stats.as_dict(),
                          self.clock.now() - self._t_start, self._stopped_by)  # fmt: skip

    # ------------------------------------------------------------------ books
    def _new_piece(self, item: MeasuredPiece | ScanFailure) -> PieceRecord:
        pid = len(self.pieces) + 1
        now = self.clock.now()
        t_scan = min(self.tracker.time_at(item.encoder_mm), now)
        extent = item.extent_along_travel_mm() if isinstance(item, MeasuredPiece) else 10.0
        t_end = min(self.tracker.time_at(item.encoder_mm + extent), now)
        p = PieceRecord(pid, item.ref, item if isinstance(item, MeasuredPiece) else None,
                   item if isinstance(item, ScanFailure) else None, t_scan, now, t_scan_end_s=t_end)  # fmt: skip
        self.pieces[pid] = p
        self._t_last_intake = now
        if isinstance(item, MeasuredPiece):
            self.log.write("intake", piece=pid, ref=item.ref, encoder_mm=item.encoder_mm, center_mm=item.center_mm,
                           orientation_deg=math.degrees(item.orientation_rad), length_mm=item.length_mm,
                           width_mm=item.width_mm, height_mm=item.height_mm)  # fmt: skip
        else:
            self.log.write("intake", piece=pid, ref=item.ref, encoder_mm=item.encoder_mm, failure=item.reason)
        self.log.write("phase", piece=pid, phase="scan", t0_s=t_scan, t1_s=t_end)
        return p

    def _log_queued(self, p: PieceRecord) -> None:
        """The 'queued' phase: from the end of the scan to the piece's turn (or its rejection)."""
        if not p.queued_logged:
            p.queued_logged = True
            self.log.write("phase", piece=p.id, phase="queued", t0_s=p.t_scan_end_s, t1_s=self.clock.now())

    def _settle(self, p: PieceRecord, outcome: str, reason: str = "") -> None:
        if p.status in ("placed", "rejected"):
            return
        p.status = outcome
        if reason:
            p.reason = reason
        p.t_done_s = self.clock.now()
        self._log_queued(p)
        if self._phase is not None and self._phase[0] == p.id:
            self._close_phase()
        if p in self.queue:
            self.queue.remove(p)
        self.log.write("outcome", piece=p.id, ref=p.ref, outcome=outcome, reason=p.reason, attempts=p.attempts,
                       grip_misses=p.grip_misses, replans=p.replans)  # fmt: skip

    def _reject_everything(self, reason: str) -> None:
        if self.current is not None:
            self._settle(self.current, "rejected", reason)
        for p in list(self.queue):
            self._settle(p, "rejected", reason)
        for item in self._intake:
            self._settle(self._new_piece(item), "rejected", reason)
        self._intake.clear()

    def _close_phase(self) -> None:
        if self._phase is not None:
            pid, name, t0 = self._phase
            self.log.write("phase", piece=pid, phase=name, t0_s=t0, t1_s=self.clock.now())
            self._phase = None

    def _phase_to(self, nxt: State) -> None:
        p = self.current
        name = _PHASE_OF.get(nxt) if p is not None and p.status == "active" else None
        if self._phase is not None and (name is None or self._phase[1] != name or self._phase[0] != p.id):  # type: ignore[union-attr]
            self._close_phase()
        if name is not None and self._phase is None:
            self._phase = (p.id, name, self.clock.now())  # type: ignore[union-attr]

    def _fault_log(self, device: str, fault: str, detail: str = "", **extra: Any) -> None:
        p = self.current
        self.log.write("fault", piece=p.id if p else None, device=device, fault=fault, detail=detail, **extra)

    # ------------------------------------------------------------------ device calls
    def _resume(self, label: str, err: DeviceError) -> tuple[MoveResult | None, DeviceError]:
        """After a failed motion: ``resume()`` it (reconnecting first if the port failed), up to
        ``max_resumes`` times. Never re-sends it as a new command. Returns (result or None, last error)."""
        link = self.link
        for _ in range(self.config.max_resumes):
            kind = "timeout" if isinstance(err, DeviceTimeoutError) else (
                "protocol" if isinstance(err, ProtocolError) else "port")  # fmt: skip
            self._fault_log("robot", kind, f"{label}: {err}")
            if link.pending is None:
                break
            try:
                if kind == "port":
                    self.counters["reconnects"] += 1
                    self._fault_log("robot", "reconnect", label)
                    link.reconnect()
                self.counters["resumes"] += 1
                self._fault_log("robot", "resume", f"{label}: {link.pending}")
                return link.resume(), err
            except AbbCommandError:
                raise
            except DeviceError as exc:
                err = exc
        return None, err

    def _robot(self, label: str, call: Callable[[], MoveResult]) -> tuple[str, MoveResult | None, str]:
        """Run one robot motion; resume it (never re-send it) after timeouts and protocol errors.

        Returns ``("done", result, "")``, ``("unreachable", None, reason)`` or ``("fault", None, why)``.
        """
        link = self.link
        r0 = link.stats.retries
        resumed = False
        pid = self.current.id if self.current is not None else None
        r: MoveResult | None
        try:
            try:
                r = call()
            except AbbCommandError:
                raise
            except DeviceError as exc:
                resumed = True
                r, err = self._resume(label, exc)
                if r is None:
                    self.log.write("command", piece=pid, device="robot", command=label, result="failed",
                                   retries=link.stats.retries - r0, detail=str(err))  # fmt: skip
                    return "fault", None, f"{label}: {err}"
        except AbbCommandError as exc:
            self.log.write("command", piece=pid, device="robot", command=label, result=f"ERR {exc.reason}",
                           retries=link.stats.retries - r0)  # fmt: skip
            if exc.reason == "UNREACHABLE":
                return "unreachable", None, str(exc)
            return "fault", None, f"{label}: {exc}"
        retries = link.stats.retries - r0
        self.log.write("command", piece=pid, device="robot", command=label, result="DONE", seq=r.seq,
                       session=link.session, retries=retries, duration_s=r.duration_s, eta_s=r.eta_s,
                       elapsed_s=r.elapsed_s, resumed=resumed)  # fmt: skip
        if retries:
            self._fault_log("robot", "retransmissions", f"{label}: {retries}", count=retries)
        elif not resumed:
            self._overheads.append(r.elapsed_s / self.clock.time_scale - r.duration_s)
        self.pose = r.position
        self._faults_in_row = 0
        self.moves.append({"session": link.session, "seq": r.seq, "command": r.command, "piece": pid})
        return "done", r, ""

    def _grip_call(self, label: str, call: Callable[[], Any]) -> tuple[bool, Any]:
        p = self.current
        rec0 = self.gripper.recoveries
        try:
            out = call()
        except DeviceError as exc:
            self.log.write("command", piece=p.id if p else None, device="gripper", command=label, result="failed",
                           detail=str(exc))  # fmt: skip
            self._fault = f"gripper {label}: {exc}"
            return False, None
        rec = self.gripper.recoveries - rec0
        self.log.write("command", piece=p.id if p else None, device="gripper", command=label, result="ok",
                       retries=rec)  # fmt: skip
        return True, out

    def _move_event(self, label: str, call: Callable[[], MoveResult], *, unreachable_ok: bool) -> Event:
        status, _, why = self._robot(label, call)
        if status == "done":
            return Event.MOVE_DONE
        if status == "unreachable" and unreachable_ok:
            if self.current is not None:
                self.current.reason = f"unreachable: {why}"
            return Event.UNREACHABLE
        self._fault = why
        return Event.DEVICE_FAULT

    # ------------------------------------------------------------------ activities
    def _finished(self) -> bool:
        if self.queue or self._intake or (self.current is not None and self.current.status == "active"):
            return False
        done = sum(p.status in ("placed", "rejected") for p in self.pieces.values())
        if self._max_pieces is not None and done >= self._max_pieces:
            return True
        return self.clock.now() - self._t_last_intake >= self.config.idle_timeout_s

    def _do_wait(self) -> Event:
        if self._finished():
            if self._max_pieces is None or len(self.pieces) < self._max_pieces:
                self._stopped_by = "idle_timeout"
            return Event.FINISHED
        self.clock.sleep(self.config.poll_period_s)
        return Event.TICK

    def _do_scan(self) -> Event:
        _, e = self.tracker.sample()
        try:
            reading = self.sensor.poll(e)
        except LaserkitError as exc:
            self._fault_log("sensor", "device", f"sensor poll failed: {exc}")
            return Event.SCAN_NONE
        items: list[MeasuredPiece | ScanFailure] = [*reading.pieces, *reading.failures]
        if not items:
            return Event.SCAN_NONE

        def y_now(it: MeasuredPiece | ScanFailure) -> float:
            if isinstance(it, MeasuredPiece):
                return float(it.center_at(e)[1])
            return (float(it.center_mm[1]) if it.center_mm is not None else 0.0) + e - it.encoder_mm

        self._intake = sorted(items, key=y_now, reverse=True)  # downstream first: belt order
        return Event.SCAN_NEW

    def _do_measure(self) -> Event:
        self._examined = None
        if not self._intake:
            return Event.INTAKE_DONE
        p = self._new_piece(self._intake.pop(0))
        self._examined = p
        if p.measurement is None:
            p.reason = f"not measured: {p.failure.reason}"  # type: ignore[union-attr]
            return Event.UNMEASURED
        L = p.measurement.length_mm
        lo, hi = self.gripper.config.grasp_range_mm
        if L > hi:
            p.reason = f"too big for the gripper: length {L:.1f} mm > {hi:.1f} mm"
            return Event.TOO_BIG
        if L < lo:
            p.reason = f"too small for the gripper: length {L:.1f} mm < {lo:.1f} mm"
            return Event.TOO_SMALL
        return Event.ACCEPTED

    def _do_select(self) -> Event:
        if self.current is not None and self.current.status != "active":
            self.current = None
        if self.current is None:
            if not self.queue:
                return Event.QUEUE_EMPTY
            self.current = self.queue.pop(0)
            self.current.status = "active"
            self._log_queued(self.current)
        p = self.current
        if p.replans > self.config.max_replans:
            p.reason = f"passed the pick window: arrived late {p.replans} times"
            return Event.WINDOW_PASSED
        self.tracker.sample()
        plan = self._plan_for(p)
        if plan is None:
            y = p.y_at(self.tracker.travel_at(self.clock.now()))
            p.reason = (f"passed the pick window: cannot be reached before belt y = "
                        f"{self.config.layout.pick_window_mm[1]:.0f} mm (now at {y:.0f} mm)")  # fmt: skip
            return Event.WINDOW_PASSED
        self._plan = plan
        self.log.write("plan", piece=p.id, t_close_s=plan.t_close_s, center_belt_mm=plan.center_belt_mm,
                       hover=[plan.hover.x_mm, plan.hover.y_mm, plan.hover.z_mm, plan.hover.rz_deg],
                       approach_s=plan.approach_s, descent_s=plan.descent_s, overhead_s=self.overhead_s,
                       speed_mm_s=self.tracker.speed_mm_s)  # fmt: skip
        return Event.PLAN_OK

    def _gripper_height(self, p: PieceRecord) -> float:
        return float(self.gripper.config.geometry.height_for_length(p.measurement.length_mm))  # type: ignore[union-attr]

    def _plan_for(self, p: PieceRecord) -> Intercept | None:
        robot = self.pose if self.pose is not None else self.config.layout.ready
        return plan_intercept(
            p.measurement,  # type: ignore[arg-type]
            tracker=self.tracker, layout=self.config.layout, motion=self.config.motion, robot=robot,
            now_s=self.clock.now(), overhead_s=self.overhead_s, slack_s=self.config.track_slack_s,
            gripper_height_mm=self._gripper_height(p),
        )  # fmt: skip

    def _do_approach(self) -> Event:
        p, plan = self.current, self._plan
        L = p.measurement.length_mm  # type: ignore[union-attr]
        ok, _ = self._grip_call(f"open to {self.gripper.config.open_length_mm(L):.1f} mm",
                                lambda: self.gripper.open(L, wait=False))  # fmt: skip
        if not ok:
            return Event.DEVICE_FAULT
        h = plan.hover  # type: ignore[union-attr]
        return self._move_event(
            f"MOVE J above piece {p.id} ({h.x_mm:.1f}, {h.y_mm:.1f}, {h.z_mm:.1f}, {h.rz_deg:.1f} deg)",  # type: ignore[union-attr]
            lambda: self.link.move_to(h, self.config.layout.approach_speed_mm_s, linear=False),
            unreachable_ok=True,
        )

    def _descent_pose(self, t_close: float) -> TargetPose:
        p = self.current
        m = p.measurement  # type: ignore[union-attr]
        c = m.center_at(self.tracker.travel_at(t_close))  # type: ignore[union-attr]
        rz = self.pose.rz_rad if self.pose is not None else 0.0
        return self.config.layout.pick_pose(c, m.orientation_rad, m.height_mm, self._gripper_height(p), rz)  # type: ignore

    def _do_track(self) -> Event:
        plan = self._plan
        self.tracker.sample()
        t_send = plan.t_close_s - plan.descent_s - self.overhead_s  # type: ignore[union-attr]
        now = self.clock.now()
        if now > t_send + self.config.late_tol_s:
            self._fault_log("cell", "late", f"above the piece at {now:.3f} s, the descent was due at {t_send:.3f} s")
            return Event.LATE
        self.clock.sleep_until(t_send)
        return Event.AT_INTERCEPT

    def _do_descend(self) -> Event:
        p = self.current
        p.attempts += 1  # type: ignore[union-attr]
        layout = self.config.layout
        self.tracker.sample()
        now = self.clock.now()
        here = self.pose if self.pose is not None else layout.ready
        t_close = now + self.overhead_s + self._plan.descent_s  # type: ignore[union-attr]
        pick = self._descent_pose(t_close)
        t_close = now + self.overhead_s + self.config.motion.duration_s(here, pick, layout.descent_speed_mm_s)
        pick = self._descent_pose(t_close)
        ev = self._move_event(
            f"MOVE L down onto piece {p.id} ({pick.x_mm:.1f}, {pick.y_mm:.1f}, {pick.z_mm:.1f})",  # type: ignore[union-attr]
            lambda: self.link.move_to(pick, layout.descent_speed_mm_s, linear=True),
            unreachable_ok=True,
        )
        if ev is not Event.MOVE_DONE:
            return ev
        along, across = self._offset_now()
        tol = self.config.align_tol_mm
        L = p.measurement.length_mm  # type: ignore[union-attr]
        # along the jaws the piece must also fit in the opening: 3/4 of the clearance on each side
        tol_along = min(tol, 0.75 * (self.gripper.config.open_length_mm(L) - L) / 2)
        if abs(along) > tol_along or abs(across) > tol:
            p.last_problem = f"piece {along:+.1f} mm along / {across:+.1f} mm across its axis from the jaws"  # type: ignore[union-attr]
            self._fault_log("cell", "late", p.last_problem)  # type: ignore[union-attr]
            return Event.LATE
        return Event.MOVE_DONE

    def _offset_now(self) -> tuple[float, float]:
        """Predicted offset of the current piece's centre from the TCP now, along and across the
        jaw axis (tool x), mm."""
        self.tracker.sample()
        m = self.current.measurement  # type: ignore[union-attr]
        c = m.center_at(self.tracker.travel_at(self.clock.now()))  # type: ignore[union-attr]
        pb = self.config.layout.belt_to_base(c)[0]
        pose = self.pose
        d = pb[:2] - np.array([pose.x_mm, pose.y_mm])  # type: ignore[union-attr]
        u = np.array([math.cos(pose.rz_rad), math.sin(pose.rz_rad)])  # type: ignore[union-attr]
        return float(d @ u), float(d[0] * -u[1] + d[1] * u[0])

    def _do_grip(self) -> Event:
        p = self.current
        L = p.measurement.length_mm  # type: ignore[union-attr]
        ok, res = self._grip_call(f"grasp {L:.1f} mm", lambda: self.gripper.grasp(L))
        if not ok:
            return Event.DEVICE_FAULT
        if res.gripped:
            self.log.write("grasp", piece=p.id, measured_length_mm=res.measured_length_mm, loads=res.loads,  # type: ignore[union-attr]
                           elapsed_s=res.elapsed_s, polls=res.polls)  # fmt: skip
            return Event.GRIPPED
        p.last_problem = res.reason  # type: ignore[union-attr]
        self._fault_log("gripper", "grip_miss", res.reason)
        return Event.GRIP_MISSED

    def _up_from_here(self) -> TargetPose:
        pose = self.pose if self.pose is not None else self.config.layout.ready
        return TargetPose(pose.x_mm, pose.y_mm, pose.z_mm + self.config.layout.approach_dz_mm, pose.rz_rad)

    def _do_retreat(self) -> Event:
        p = self.current
        if p is not None and p.status == "active":
            L = p.measurement.length_mm  # type: ignore[union-attr]
            ok, _ = self._grip_call("open", lambda: self.gripper.open(L, wait=False))
            if not ok:
                return Event.DEVICE_FAULT
        up = self._up_from_here()
        ev = self._move_event(f"MOVE L up ({up.x_mm:.1f}, {up.y_mm:.1f}, {up.z_mm:.1f})",
                              lambda: self.link.move_to(up, self.config.layout.descent_speed_mm_s, linear=True),
                              unreachable_ok=False)  # fmt: skip
        if ev is not Event.MOVE_DONE:
            return ev
        if p is None or p.status != "active":
            return Event.SETTLED
        if p.attempts >= self.config.max_attempts:
            p.reason = f"grip failed after {p.attempts} attempts (last: {p.last_problem})"
            return Event.GIVE_UP
        return Event.RETRY

    def _do_lift(self) -> Event:
        up = self._up_from_here()
        return self._move_event(f"MOVE L lift piece {self.current.id}",  # type: ignore[union-attr]
                                lambda: self.link.move_to(up, self.config.layout.descent_speed_mm_s, linear=True),
                                unreachable_ok=False)  # fmt: skip

    def _do_verify(self) -> Event:
        ok, hold = self._grip_call("verify hold", self.gripper.holding)
        if not ok:
            return Event.DEVICE_FAULT
        if hold.holding:
            return Event.HOLDING
        p = self.current
        p.reason = f"dropped during the lift: {hold.reason}"  # type: ignore[union-attr]
        self._fault_log("gripper", "dropped", hold.reason)
        return Event.DROPPED

    def _do_to_place(self) -> Event:
        return self._move_event("GOTO PLACE", lambda: self.link.place(self.config.layout.place_speed_mm_s),
                                unreachable_ok=False)  # fmt: skip

    def _do_release(self) -> Event:
        ok, _ = self._grip_call("release", lambda: self.gripper.release(wait=True))
        return Event.RELEASED if ok else Event.DEVICE_FAULT

    def _do_return(self) -> Event:
        if self.queue or self._intake:
            self.log.write("command", piece=None, device="robot", command="return skipped: a piece is waiting",
                           result="skipped")  # fmt: skip
            return Event.MOVE_DONE
        ready = self.config.layout.ready
        return self._move_event("MOVE J back to the ready pose",
                                lambda: self.link.move_to(ready, self.config.layout.approach_speed_mm_s, linear=False),
                                unreachable_ok=False)  # fmt: skip

    def _do_fault(self) -> Event:
        self._faults_in_row += 1
        why = self._fault or "device failure"
        self._fault_log("cell", "device", why)
        if self.current is not None and self.current.status == "active":
            self.current.reason = f"device failure: {why}"
        if self._faults_in_row > self.config.max_faults:
            self._abort_reason = why
            self._stopped_by = f"device failure: {why}"
            return Event.ABORT
        try:
            self.counters["reconnects"] += 1
            self.link.reconnect()
            self.pose = self.link.status().position
            for st in self.gripper.statuses():
                if st.errors:
                    self.gripper.bus.servo(st.servo_id).recover()
                    self.gripper.bus.servo(st.servo_id).set_torque_limit(self.gripper.config.torque_limit)
            self.gripper.open(None, wait=True)
        except DeviceError as exc:
            self._stopped_by = f"device failure: {why}; recovery failed: {exc}"
            self._abort_reason = f"{why}; recovery failed: {exc}"
            return Event.ABORT
        return Event.RECOVERED

    def _do_drain(self) -> Event:
        """After an abort: keep polling the sensor so that every piece still reported gets its rejection."""
        if self._finished():
            return Event.FINISHED
        if self._do_scan() is Event.SCAN_NEW:
            return Event.SCAN_NEW
        self.clock.sleep(self.config.poll_period_s)
        return Event.TICK

    def _do_park(self) -> Event:
        return self._move_event("GOTO HOME", lambda: self.link.home(self.config.layout.place_speed_mm_s),
                                unreachable_ok=False)  # fmt: skip

    # ------------------------------------------------------------------ actions
    def _act_enqueue(self) -> None:
        p = self._examined
        p.status = "queued"  # type: ignore[union-attr]
        self.queue.append(p)  # type: ignore[arg-type]
        e = self.tracker.travel_at(self.clock.now())
        self.queue.sort(key=lambda q: q.y_at(e), reverse=True)

    def _act_reject_examined(self) -> None:
        self._settle(self._examined, "rejected")  # type: ignore[arg-type]

    def _act_reject_current(self) -> None:
        if self.current is not None:
            self._settle(self.current, "rejected")

    def _act_reject_all(self) -> None:
        why = self._abort_reason or self._fault or "device failure"
        if self.current is not None and self.current.status == "active":
            self._settle(self.current, "rejected", f"device failure: {why}")
        self._reject_everything(f"device failure, cell stopped: {why}")

    def _act_reject_stopped(self) -> None:
        why = self._abort_reason or self._fault or "device failure"
        for item in self._intake:
            self._settle(self._new_piece(item), "rejected", f"device failure, cell stopped: {why}")
        self._intake.clear()

    def _act_count_replan(self) -> None:
        if self.current is not None:
            self.current.replans += 1
        self.counters["replans"] += 1

    def _act_count_grip_miss(self) -> None:
        if self.current is not None:
            self.current.grip_misses += 1
        self.counters["grip_misses"] += 1

    def _act_mark_placed(self) -> None:
        if self.current is not None:
            self._settle(self.current, "placed")


def run_demo(out_dir: Path, seed: int = 0, *, pieces: int = 4) -> Any:
    """The pickcell's part of ``laserkit demo``: the whole chain on a few simulated pieces — the
    rendered profiler (laser-sheet frames of the belt rendered as the pieces pass the line ->
    stripes -> triangulation -> height map -> pieces, :mod:`laserkit.apps.pickcell_profiler`) ->
    pick pose -> ABB link -> AX-12 gripper, with line faults and gripper slips; writes the event
    log and the timeline figure. About 4 s of rendering per piece."""
    from laserkit.apps.demo import DemoResult
    from laserkit.apps.pickcell_sim import SimConfig, run_simulation

    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    res = run_simulation(SimConfig(pieces=pieces, seed=seed, sensor="rendered",
                                   faults="drop=0.03,corrupt=0.03,nak=0.03,gripper_fail=0.1,disconnect_every=40"),
                         log_path=out_dir / "events.jsonl", timeline_path=out_dir / "timeline.png")  # fmt: skip
    d = res.to_dict()
    ok = d["lost"] == 0 and d["placed_twice"] == 0 and d["moves_executed_twice"] == 0 and d["truth"]["wrong_piece"] == 0
    s = d["sensor"]
    a = s["accuracy"]
    headline = (f"{d['placed']}/{d['pieces']} placed, {len(d['rejected'])} rejected with reasons, lost {d['lost']}, "
                f"{d['retries']} retries, moves executed twice {d['moves_executed_twice']}; rendered profiler: "
                f"{s['frames']} frames, {s['measured']} measured")  # fmt: skip
    if a.get("n"):
        headline += (f", max errors centre {a['center_err_mm']['max']:.2f} mm, angle "
                     f"{a['orientation_err_deg']['max']:.2f} deg, length {a['length_err_mm']['max']:.2f} mm")
    summary = {k: d[k] for k in ("pieces", "placed", "lost", "retries", "moves_executed", "moves_executed_twice",
                                 "placed_twice", "duration_s", "frozen_s")}  # fmt: skip
    summary["rejected"] = len(d["rejected"])
    summary["sensor"] = {k: s[k] for k in ("kind", "camera_px", "step_mm", "frames", "measured", "extras",
                                           "render_s")}  # fmt: skip
    summary["sensor"]["not_measured"] = len(s["failures"])
    for key in ("center_err_mm", "orientation_err_deg", "length_err_mm", "width_err_mm", "height_err_mm"):
        if key in a:
            summary["sensor"][f"max_{key}"] = a[key]["max"]
    return DemoResult("pickcell", ok, summary, headline, [str(out_dir / "events.jsonl"), str(out_dir / "timeline.png")])
