"""The pickcell in simulation: emulated robot controller and gripper servos on real ptys, a belt
with an encoder, simulated cork pieces, and the ground-truth checks of a run.

What is simulated, and how (nothing else is faked: the cell runs its real drivers — AbbLink,
dynamixel-sdk through DynamixelBus, AxGripper — over pseudo-terminals):

* **Robot**: :class:`~laserkit.sim.abb_controller.EmulatedAbbController` (the RAPID module as a
  state machine, motion times, reach, seeded line faults), time-scaled.
* **Gripper**: :class:`~laserkit.sim.dynamixel_bus.EmulatedDynamixelBus` with two AX-12A. The
  coupling to the world is physical: when the servos' goals start closing while the robot stands
  still with the jaws around a piece (checked against the true piece positions, see
  :class:`SimWorld`), the piece is put between the jaws as an obstacle at the servo angles of its
  true length; ``gripper_fail=P`` makes a grasp fail with probability P — 3/4 of the failures the
  piece slips away as the jaws close (no obstacle: the servos close to their goal), 1/4 it slips
  out when the robot starts lifting (the obstacle disappears). Opening the jaws at the PLACE
  target puts the piece in the bin; elsewhere it falls back onto the belt (or the floor).
* **Belt**: :class:`~laserkit.apps.conveyor.SimulatedConveyor` (constant speed, 0.1 mm encoder).
* **Profiler** (``SimConfig.sensor``): ``"modelled"``,
  :class:`~laserkit.apps.pickcell_sensor.ModelledProfiler` (truth plus a stated error model; no
  rendering), or ``"rendered"``, :class:`~laserkit.apps.pickcell_profiler.RenderedProfiler`
  (rendered laser-sheet frames of the belt through the real ``laserkit.scan`` pipeline).

All share one time base, the emulated robot's clock (``time_scale`` wall seconds per second),
driven by a wall clock that the simulation can stop (:class:`FreezableClock`): while the rendered
profiler renders and scans, the robot, the servos and the belt stand still, as if the profiler
ran on its own hardware in real time.
"""

from __future__ import annotations

import contextlib
import math
import random
import threading
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from laserkit.apps.conveyor import CellClock, CellLayout, ConveyorTracker, SimulatedConveyor
from laserkit.apps.pickcell import CellConfig, CellReport, PickCell
from laserkit.apps.pickcell_log import EventLog, plot_timeline
from laserkit.apps.pickcell_profiler import RenderedProfiler, RenderedProfilerConfig
from laserkit.apps.pickcell_sensor import ModelledProfiler, PieceSensor, ProfilerErrorModel, TruePiece
from laserkit.devices.abb_link import AbbLink, LinkTiming, TargetPose
from laserkit.devices.dynamixel import DynamixelBus
from laserkit.devices.dynamixel_tables import AX_12A
from laserkit.devices.gripper import AxGripper, GripperConfig
from laserkit.errors import InputError
from laserkit.sim.abb_controller import (
    DEFAULT_TARGETS,
    EmulatedAbbController,
    ExecutedMove,
    FaultConfig,
    Irb140Workspace,
)
from laserkit.sim.dynamixel_bus import EmulatedDynamixelBus

__all__ = ["SimConfig", "SimWorld", "SimResult", "parse_faults", "make_pieces", "run_simulation", "sim_link_timing",
           "sim_gripper_config", "FreezableClock", "SENSORS", "truth_id"]

#: The simulated profilers (``SimConfig.sensor``, ``laserkit cell --sensor``).
SENSORS = ("modelled", "rendered")


class FreezableClock:
    """A wall clock (seconds, monotonic) that can be stopped: ``with clock.frozen(): ...`` —
    inside, it reads the instant the freeze began; afterwards it runs on from there (the frozen
    span is subtracted). Reading it takes no lock (the state is one tuple, replaced whole); nested
    freezes count once."""

    def __init__(self, base: Callable[[], float] = time.monotonic) -> None:
        self._base = base
        self._lock = threading.Lock()
        self._state: tuple[float, float | None] = (0.0, None)  # (offset, frozen at)
        self._depth = 0
        self.frozen_s = 0.0
        """Total wall time spent frozen, s."""

    def __call__(self) -> float:
        offset, frozen_at = self._state
        return (frozen_at if frozen_at is not None else self._base()) - offset

    @contextlib.contextmanager
    def frozen(self) -> Iterator[None]:
        with self._lock:
            self._depth += 1
            if self._depth == 1:
                self._state = (self._state[0], self._base())
        try:
            yield
        finally:
            with self._lock:
                self._depth -= 1
                offset, frozen_at = self._state
                if self._depth == 0 and frozen_at is not None:
                    span = self._base() - frozen_at
                    self.frozen_s += span
                    self._state = (offset + span, None)


def truth_id(ref: str) -> str:
    """The true piece a sensor reference names: ``"sim-3@scan2.1"`` -> ``"sim-3"`` (the
    rendered profiler appends its scan window and segment); other references unchanged."""
    return ref.split("@", 1)[0] if ref.startswith("sim-") else ref


def parse_faults(spec: str, seed: int = 0) -> tuple[FaultConfig, float]:
    """Split a ``--faults`` spec into the controller's :class:`FaultConfig` and ``gripper_fail``.

    Raises
    ------
    InputError
        Unknown key, missing ``=``, a value that does not parse or is out of range.
    """
    if not isinstance(spec, str):
        raise InputError(f"--faults: expected a string, got {spec!r}")
    gripper_fail = 0.0
    for item in (s.strip() for s in spec.split(",")):
        key, sep, text = item.partition("=")
        if sep and key.strip() == "gripper_fail":
            try:
                gripper_fail = float(text)
            except ValueError:
                raise InputError(f"--faults gripper_fail: cannot parse {text!r}") from None
            if not 0.0 <= gripper_fail <= 1.0:
                raise InputError(f"--faults gripper_fail: probability must be in [0, 1], got {gripper_fail}")
    try:
        faults = FaultConfig.from_spec(spec, seed=seed, ignore={"gripper_fail"})
    except InputError as exc:
        raise InputError(f"{exc} (or gripper_fail)" if "unknown key" in str(exc) else str(exc)) from None
    return faults, gripper_fail


def sim_link_timing(time_scale: float) -> LinkTiming:
    """The link timing used against the time-scaled emulator: ack timeout 50 ms wall, 6 retries,
    and ``max_move_s`` 3 robot seconds (the cell's longest motion is about 1 s; the default 20 s
    would hold the cell that long after a lost ACK before it resumes)."""
    return LinkTiming(eta_scale=time_scale, ack_timeout_s=0.05, max_retries=6, done_margin_s=0.02, max_move_s=3.0)


def sim_gripper_config(time_scale: float) -> GripperConfig:
    """The gripper configuration in simulation: the default, with the timeout margin raised to at
    least 0.5 s of *wall* time (at a time scale of 0.05 the default 0.5 cell seconds would be
    25 ms of wall time, less than a scheduling hiccup of the shared machine)."""
    return GripperConfig(timeout_margin_s=max(0.5, 0.5 / float(time_scale)))


@dataclass(frozen=True)
class SimConfig:
    """A simulated run.

    Parameters
    ----------
    pieces : int
        Number of cork pieces.
    seed : int
        Seed of everything random (pieces, profiler errors, line faults, gripper slips).
    faults : str
        ``drop=P,corrupt=P,nak=P,gripper_fail=P,disconnect_every=N`` (and the other
        :class:`FaultConfig` keys).
    time_scale : float
        Wall seconds per cell second.
    belt_speed_mm_s : float
    length_range_mm, width_range_mm, height_range_mm : (float, float)
        Uniform piece sizes (width also at most the length).
    spacing_mm : (float, float)
        Uniform distance between consecutive piece centres along the belt (at least their
        half-extents plus 20 mm).
    unreachable_fraction : float
        Share of pieces placed on the far side of the belt, beyond the robot's reach.
    profiler : ProfilerErrorModel
        The modelled profiler's errors (``sensor="modelled"``).
    sensor : str
        ``"modelled"`` (default) or ``"rendered"`` (:data:`SENSORS`).
    rendered : RenderedProfilerConfig
        The rendered profiler's rig and sampling (``sensor="rendered"``).
    cell : CellConfig, optional
        Default: ``CellConfig(belt_speed_mm_s=belt_speed_mm_s, idle_timeout_s=600)``.
    gripper : GripperConfig, optional
        Default :func:`sim_gripper_config`.
    capture_across_mm, capture_angle_rad : float
        The jaws hold a piece whose centre is within the jaw clearance along their axis, within
        ``capture_across_mm`` across it, and whose axis is within ``capture_angle_rad`` of theirs.
    weak_grip_share : float
        Share of the ``gripper_fail`` failures that slip during the lift rather than at closing.
    explicit_pieces : sequence of TruePiece, optional
        Use these pieces instead of random ones (tests).
    """

    pieces: int = 20
    seed: int = 0
    faults: str = ""
    time_scale: float = 0.05
    belt_speed_mm_s: float = 40.0
    length_range_mm: tuple[float, float] = (20.0, 120.0)
    width_range_mm: tuple[float, float] = (15.0, 40.0)
    height_range_mm: tuple[float, float] = (10.0, 30.0)
    spacing_mm: tuple[float, float] = (150.0, 230.0)
    unreachable_fraction: float = 0.1
    profiler: ProfilerErrorModel = field(default_factory=ProfilerErrorModel)
    sensor: str = "modelled"
    rendered: RenderedProfilerConfig = field(default_factory=RenderedProfilerConfig)
    cell: CellConfig | None = None
    gripper: GripperConfig | None = None
    capture_across_mm: float = 10.0
    capture_angle_rad: float = math.radians(15.0)
    weak_grip_share: float = 0.25
    explicit_pieces: Sequence[TruePiece] | None = None

    def __post_init__(self) -> None:
        if not isinstance(self.pieces, int) or isinstance(self.pieces, bool) or not 0 <= self.pieces <= 10000:
            raise InputError(f"--pieces: expected an integer in 0..10000, got {self.pieces!r}")
        if not isinstance(self.seed, int) or isinstance(self.seed, bool):
            raise InputError(f"--seed: expected an integer, got {self.seed!r}")
        ts = float(self.time_scale)
        if not math.isfinite(ts) or not 0 < ts <= 10:
            raise InputError(f"time_scale: expected a number in (0, 10], got {self.time_scale!r}")
        for key in ("length_range_mm", "width_range_mm", "height_range_mm", "spacing_mm"):
            lo, hi = (float(v) for v in getattr(self, key))
            if not (math.isfinite(lo) and math.isfinite(hi) and 0 < lo <= hi):
                raise InputError(f"SimConfig {key}: expected 0 < low <= high, got {getattr(self, key)}")
        if not 0.0 <= self.unreachable_fraction <= 1.0 or not 0.0 <= self.weak_grip_share <= 1.0:
            raise InputError("SimConfig unreachable_fraction and weak_grip_share must be in [0, 1]")
        if self.sensor not in SENSORS:
            raise InputError(f"--sensor: expected one of {', '.join(SENSORS)}, got {self.sensor!r}")
        if not isinstance(self.rendered, RenderedProfilerConfig):
            raise InputError(f"SimConfig rendered: expected a RenderedProfilerConfig, "
                             f"got {type(self.rendered).__name__}")
        parse_faults(self.faults, self.seed)  # validates


def make_pieces(config: SimConfig, layout: CellLayout) -> list[TruePiece]:
    """Random cork pieces upstream of the laser line, in belt order (ids 1..N).

    Reachable pieces lie at belt x in [-160, 200] mm (base x 430..790 mm with the default layout);
    ``unreachable_fraction`` of them at belt x in [-225, -190] mm (base x 820..855 mm, beyond reach).
    """
    rng = np.random.default_rng([config.seed, 0x91CE])
    out: list[TruePiece] = []
    prev_y = prev_h = 0.0
    for i in range(config.pieces):
        L = rng.uniform(*config.length_range_mm)
        W = min(rng.uniform(*config.width_range_mm), L)
        H = rng.uniform(*config.height_range_mm)
        theta = rng.uniform(-math.pi / 2, math.pi / 2)
        far = rng.random() < config.unreachable_fraction
        x = rng.uniform(-225.0, -190.0) if far else rng.uniform(-160.0, 200.0)
        hy = 0.5 * (L * abs(math.sin(theta)) + W * abs(math.cos(theta)))
        gap = rng.uniform(*config.spacing_mm)
        y = -hy - 20.0 if i == 0 else prev_y - max(prev_h + hy + 20.0, gap)
        out.append(TruePiece(i + 1, np.array([x, y, 0.0]), float(theta), float(L), float(W), float(H)))
        prev_y, prev_h = y, hy
    return out


class SimWorld:
    """Ground truth of the simulated cell and its physical coupling to the emulators.

    Called from the emulators' device threads (:meth:`on_goals` after every packet that changed
    the gripper goals, :meth:`on_moves` when the robot starts motions); everything under one lock.

    A closing command captures the piece (on the belt, not held) whose true centre, at the
    present time, lies within the jaw clearance ``(L_open - L) / 2`` along the jaw axis and
    ``capture_across_mm`` across it, whose axis is within ``capture_angle_rad`` of the jaws', and
    whose side is reached by the jaws (jaw centre ``H(L)`` below the TCP, between the belt and the
    piece's top) — with the robot standing still. ``L`` is the piece's length, or its width when
    the jaws lie across its width axis instead (a square piece measured with its axes swapped).
    """

    def __init__(
        self,
        pieces: Sequence[TruePiece],
        layout: CellLayout,
        gripper: GripperConfig,
        *,
        gripper_fail: float = 0.0,
        seed: int = 0,
        capture_across_mm: float = 10.0,
        capture_angle_rad: float = math.radians(15.0),
        weak_grip_share: float = 0.25,
        place_target: TargetPose | None = None,
    ) -> None:
        self.lock = threading.RLock()
        self.pieces: dict[int, TruePiece] = {p.id: p for p in pieces}
        self.layout = layout
        self.gripper = gripper
        self.gripper_fail = float(gripper_fail)
        self.capture_across_mm = float(capture_across_mm)
        self.capture_angle_rad = float(capture_angle_rad)
        self.weak_grip_share = float(weak_grip_share)
        self.place_target = place_target or DEFAULT_TARGETS["PLACE"]
        self._rng = random.Random(f"laserkit-gripper-{seed}")
        self.on_belt: set[int] = set(self.pieces)
        self.held: int | None = None
        self.weak = False
        self.bin: list[int] = []
        """True ids put in the bin, in order."""
        self.floor: list[int] = []
        self.events: list[dict[str, Any]] = []
        """What happened physically: grasps, slips, drops, placements."""
        self.ctrl: EmulatedAbbController | None = None
        self.emu: EmulatedDynamixelBus | None = None
        self.conveyor: SimulatedConveyor | None = None

    # ------------------------------------------------------------------ robot state from the controller
    def robot_at(self, t_s: float) -> tuple[TargetPose, bool]:
        """TCP pose at robot time ``t_s`` and whether it is moving (from the execution log)."""
        moves = self.ctrl.executed() if self.ctrl is not None else []
        last = None
        for m in moves:
            if m.start_s <= t_s:
                last = m
        if last is None:
            return DEFAULT_TARGETS["HOME"], False
        return last.target, t_s < last.end_s

    def _angles(self) -> list[float]:
        return [self.emu.position_rad(j.servo_id) for j in self.gripper.jaws]  # type: ignore[union-attr]

    def _set_obstacles(self, angles: Sequence[float] | None) -> None:
        for k, j in enumerate(self.gripper.jaws):
            self.emu.set_obstacle(j.servo_id, None if angles is None else angles[k])  # type: ignore[union-attr]

    def _now(self) -> float:
        return self.ctrl.now()  # type: ignore[union-attr]

    def _travel(self, t: float) -> float:
        return self.conveyor.true_position_mm(t)  # type: ignore[union-attr]

    # ------------------------------------------------------------------ hooks
    def on_goals(self, old_ticks: Sequence[int], new_ticks: Sequence[int]) -> None:
        """The gripper goals changed: a closing starts a grasp, an opening releases."""
        dirs = []
        for j, a, b in zip(self.gripper.jaws, old_ticks, new_ticks, strict=True):
            d = float(AX_12A.ticks_to_angle(b) - AX_12A.ticks_to_angle(a)) * j.sign
            dirs.append(0 if d == 0 else (1 if d > 0 else -1))  # +1: gamma grows (opening)
        with self.lock:
            if all(d <= 0 for d in dirs) and any(d < 0 for d in dirs):
                if self.held is None:
                    self._grasp()
            elif all(d >= 0 for d in dirs) and any(d > 0 for d in dirs) and self.held is not None:
                self._release()

    def on_moves(self, moves: Sequence[ExecutedMove]) -> None:
        """The robot started motions: a weakly held piece slips out when it lifts."""
        with self.lock:
            if self.held is not None and self.weak and moves:
                pid = self.held
                self._set_obstacles(None)
                self.held, self.weak = None, False
                start, _ = self.robot_at(moves[0].start_s - 1e-9)
                where = self._drop(pid, start, moves[0].start_s)
                self.events.append({"t_s": moves[0].start_s, "what": "slipped during the lift", "piece": pid,
                                    "to": where})  # fmt: skip

    # ------------------------------------------------------------------ physics
    def _grasp(self) -> None:
        t = self._now()
        tcp, moving = self.robot_at(t)
        rec: dict[str, Any] = {"t_s": t, "what": "close", "tcp": [tcp.x_mm, tcp.y_mm, tcp.z_mm, tcp.rz_deg]}
        if moving:
            rec["result"] = "robot moving: nothing gripped"
            self.events.append(rec)
            return
        angles = self._angles()
        g = self.gripper
        L_open = g.length_from_angles(angles)
        travel = self._travel(t)
        u = np.array([math.cos(tcp.rz_rad), math.sin(tcp.rz_rad)])
        best: tuple[float, int, float] | None = None
        for pid in sorted(self.on_belt):
            p = self.pieces[pid]
            cb = self.layout.belt_to_base(p.center_at(travel))[0]
            d = cb[:2] - np.array([tcp.x_mm, tcp.y_mm])
            along, across = float(d @ u), float(-d[0] * u[1] + d[1] * u[0])
            # the jaws close across the piece's length (along its long axis) or, turned by 90 deg,
            # across its width: a square-ish piece measured with its axes swapped is gripped too
            for axis, extent in ((p.orientation_rad, p.length_mm), (p.orientation_rad + math.pi / 2, p.width_mm)):
                if not g.geometry.can_grip(extent) or extent >= L_open:
                    continue
                heading = self.layout.heading_in_base(axis, tcp.rz_rad)
                dang = abs(math.remainder(heading - tcp.rz_rad, math.pi))
                jaw_z = tcp.z_mm - float(g.geometry.height_for_length(extent)) - cb[2]
                if (abs(along) <= (L_open - extent) / 2 and abs(across) <= self.capture_across_mm
                        and dang <= self.capture_angle_rad and 0.0 < jaw_z < p.height_mm):
                    dist = math.hypot(along, across)
                    if best is None or dist < best[0]:
                        best = (dist, pid, extent)
                        rec["offset_mm"] = [along, across]
                    break
        if best is None:
            rec["result"] = "nothing between the jaws"
            self.events.append(rec)
            return
        pid, extent = best[1], best[2]
        p = self.pieces[pid]
        rec["piece"] = pid
        fail = self.gripper_fail > 0 and self._rng.random() < self.gripper_fail
        weak = fail and self._rng.random() < self.weak_grip_share
        if fail and not weak:
            rec["result"] = "slipped away as the jaws closed"
            self.events.append(rec)
            return
        contact = g.servo_angles(g.gamma_for(extent))
        if any((c - a) * j.sign >= 0 for c, a, j in zip(contact, angles, g.jaws, strict=True)):
            rec["result"] = "jaws already past the piece"
            self.events.append(rec)
            return
        # The servos kept moving while this hook ran (a fraction of a millisecond of wall time, but
        # tens of cell milliseconds at a small time scale): a jaw that has already passed the
        # piece's side is put back on it, as the piece would have stopped it there.
        tick = AX_12A.rad_per_tick  # set_position rounds to whole ticks: 1.5 ticks stays on the open side
        for j, c in zip(g.jaws, contact, strict=True):
            if (self.emu.position_rad(j.servo_id) - c) * j.sign <= 0.5 * tick:  # type: ignore[union-attr]
                self.emu.set_position(j.servo_id, c + j.sign * 1.5 * tick)  # type: ignore[union-attr]
        self._set_obstacles(contact)
        self.on_belt.discard(pid)
        self.held, self.weak = pid, weak
        rec["result"] = "held (will slip during the lift)" if weak else "held"
        self.events.append(rec)

    def _release(self) -> None:
        t = self._now()
        tcp, moving = self.robot_at(t)
        pid = self.held
        self._set_obstacles(None)
        self.held, self.weak = None, False
        pl = self.place_target
        at_place = not moving and math.dist((tcp.x_mm, tcp.y_mm, tcp.z_mm), (pl.x_mm, pl.y_mm, pl.z_mm)) < 5.0
        if at_place:
            self.bin.append(pid)  # type: ignore[arg-type]
            where = "bin"
        else:
            where = self._drop(pid, tcp, t)  # type: ignore[arg-type]
        self.events.append({"t_s": t, "what": "open", "piece": pid, "to": where})

    def _drop(self, pid: int, tcp: TargetPose, t: float) -> str:
        """The piece falls from the gripper at ``tcp``: back onto the belt if above it, else the floor."""
        pb = self.layout.base_to_belt([tcp.x_mm, tcp.y_mm, tcp.z_mm])[0]
        if abs(pb[0]) <= self.layout.belt_half_width_mm and pb[2] > 0:
            p = self.pieces[pid]
            p.center_mm = np.array([pb[0], pb[1] - self._travel(t), 0.0])
            self.on_belt.add(pid)
            return "belt"
        self.floor.append(pid)
        return "floor"


class _WorldDynamixelBus(EmulatedDynamixelBus):
    """The gripper servos, telling the world when their goals change.

    Goal writes (WRITE or SYNC_WRITE of goal_position) are read from the instruction packets
    *before* the emulator applies them, so that a piece is put between the jaws while the servos
    still stand open (afterwards they move on in cell time while the hook runs). A goal change
    missed that way (a packet split over two reads) is caught after the packet, from the registers.
    """

    _GOAL_ADDRESS = 30  # AX-12A goal_position

    def __init__(self, world: SimWorld, servos: Mapping[int, str], **kwargs: Any) -> None:
        self._world = world
        self._watch = sorted(servos)
        self._goals: dict[int, int] | None = None
        self._order = [j.servo_id for j in world.gripper.jaws]
        super().__init__(servos, **kwargs)

    def _goal_writes(self, data: bytes) -> dict[int, int]:
        """Goal ticks written by the complete, intact instruction packets in ``data``."""
        out: dict[int, int] = {}
        i = data.find(b"\xff\xff")
        while 0 <= i and i + 5 < len(data):
            sid, ln, inst = data[i + 2], data[i + 3], data[i + 4]
            end = i + 3 + ln  # index of the checksum byte
            if sid == 0xFF or ln < 2 or end >= len(data):
                i = data.find(b"\xff\xff", i + 1)
                continue
            if (~sum(data[i + 2 : end]) & 0xFF) == data[end]:
                params = data[i + 5 : end]
                if inst == 0x03 and len(params) >= 3 and params[0] == self._GOAL_ADDRESS and sid in self._watch:
                    out[sid] = params[1] | params[2] << 8
                elif inst == 0x83 and len(params) >= 2 and params[0] == self._GOAL_ADDRESS and params[1] >= 2:
                    n = params[1] + 1
                    for k in range(2, len(params) - n + 1, n):
                        if params[k] in self._watch:
                            out[params[k]] = params[k + 1] | params[k + 2] << 8
                i = data.find(b"\xff\xff", end + 1)
            else:
                i = data.find(b"\xff\xff", i + 1)
        return out

    def _changed(self, goals: dict[int, int]) -> None:
        old = self._goals
        self._goals = dict(goals)
        if old is not None and goals != old:
            self._world.on_goals([old[i] for i in self._order], [goals[i] for i in self._order])

    def on_bytes(self, data: bytes) -> None:
        if self._goals is None:
            self._goals = {i: self.register(i, "goal_position") for i in self._watch}
        writes = self._goal_writes(data)
        if writes:
            self._changed({**self._goals, **writes})
        super().on_bytes(data)
        self._changed({i: self.register(i, "goal_position") for i in self._watch})


class _SimPickCell(PickCell):
    """The cell as the simulation runs it: the run ends when as many pieces have an outcome as
    the sensor will have reported — every true piece, plus the extra measurements of a rendered
    profiler (spurious or split segments) reported so far. ``max_pieces`` is that count, re-read
    whenever the cell checks whether it is finished."""

    def __init__(self, *args: Any, expected: Callable[[], int], **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._expected = expected

    def _finished(self) -> bool:
        if self._max_pieces is not None:
            self._max_pieces = self._expected()
        return super()._finished()


def _make_sensor(config: SimConfig, pieces: Sequence[TruePiece], clock: FreezableClock | None) -> PieceSensor:
    if config.sensor == "rendered":
        return RenderedProfiler(pieces, config.rendered, seed=config.seed,
                                freeze=clock.frozen if clock is not None else None)
    return ModelledProfiler(pieces, config.profiler, seed=config.seed)


def sensor_summary(sensor: PieceSensor) -> dict[str, Any]:
    """What the run's profiler was and how well it measured (the CLI's ``sensor`` object)."""
    if isinstance(sensor, RenderedProfiler):
        return sensor.summary()
    if isinstance(sensor, ModelledProfiler):
        e = sensor.error
        return {"kind": "modelled", "sigma_xy_mm": e.sigma_xy_mm, "sigma_size_mm": e.sigma_size_mm,
                "sigma_height_mm": e.sigma_height_mm, "sigma_orientation_deg": math.degrees(e.sigma_orientation_rad),
                "failure_rate": e.failure_rate, "report_lag_mm": e.report_lag_mm}  # fmt: skip
    return {"kind": type(sensor).__name__}


class _WorldAbbController(EmulatedAbbController):
    """The robot controller, telling the world when motions start."""

    def __init__(self, world: SimWorld, **kwargs: Any) -> None:
        self._world = world
        self._seen = 0
        super().__init__(**kwargs)

    def _check(self) -> None:
        if len(self.core.log) > self._seen:
            new = self.executed()[self._seen :]
            self._seen += len(new)
            self._world.on_moves(new)

    def on_bytes(self, data: bytes) -> None:
        super().on_bytes(data)
        self._check()

    def on_idle(self) -> None:
        super().on_idle()
        self._check()


@dataclass
class SimResult:
    """A simulated run: the cell's report and the ground-truth checks."""

    report: CellReport
    truth: dict[str, Any]
    executed: list[ExecutedMove]
    controller_stats: dict[str, int]
    config: SimConfig
    wall_s: float
    gripper_fail: float
    world_events: list[dict[str, Any]]
    log_path: str | None = None
    timeline_path: str | None = None
    records: list[dict[str, Any]] = field(default_factory=list)
    sensor: Any = None
    """The run's profiler (a :class:`ModelledProfiler` or :class:`RenderedProfiler`)."""
    frozen_s: float = 0.0
    """Wall time during which the simulated world stood still (the rendered profiler at work), s."""

    def to_dict(self) -> dict[str, Any]:
        """The CLI's JSON object (DESIGN.md keys first)."""
        r = self.report.to_dict()
        t = self.truth
        out = {
            "pieces": self.config.pieces if self.config.explicit_pieces is None else len(self.config.explicit_pieces),
            "placed": r["placed"],
            "rejected": r["rejected"],
            "lost": t["lost"],
            "retries": r["retries"],
            "retries_by_kind": r["retries_by_kind"],
            "outcomes": r["outcomes"],
            "duration_s": self.wall_s,
            "frozen_s": self.frozen_s,
            "cell_time_s": r["cell_time_s"],
            "moves_executed": len(self.executed),
            "moves_executed_twice": t["moves_executed_twice"],
            "placed_twice": t["placed_twice"],
            "truth": {k: v for k, v in t.items() if k not in ("lost", "moves_executed_twice", "placed_twice")},
            "stopped_by": r["stopped_by"],
            "link": r["link"],
            "controller": self.controller_stats,
            "seed": self.config.seed,
            "faults": self.config.faults,
            "time_scale": self.config.time_scale,
            "belt_speed_mm_s": self.config.belt_speed_mm_s,
            "sensor": sensor_summary(self.sensor) if self.sensor is not None else {"kind": self.config.sensor},
        }
        if self.log_path:
            out["log"] = self.log_path
        if self.timeline_path:
            out["timeline"] = self.timeline_path
        return out


def _feasible(p: TruePiece, layout: CellLayout, gripper: GripperConfig, workspace: Irb140Workspace) -> bool:
    """Graspable and reachable (pick and hover) everywhere in the pick window, by ground truth."""
    if not gripper.can_grasp(p.length_mm):
        return False
    H = float(gripper.geometry.height_for_length(p.length_mm))
    y0, y1 = layout.pick_window_mm
    for y in np.linspace(y0, y1, 5):
        c = layout.belt_to_base([p.center_mm[0], y, layout.grasp_height_ratio * p.height_mm])[0]
        for dz in (0.0, layout.approach_dz_mm):
            if workspace.why_unreachable(c[0], c[1], c[2] + H + dz) is not None:
                return False
    return True


def truth_check(report: CellReport, world: SimWorld, executed: Sequence[ExecutedMove],
                failed_refs: set[str], layout: CellLayout, gripper: GripperConfig, *,
                borderline_mm: float = 1.0) -> dict[str, Any]:
    """Compare the cell's books with the ground truth.

    ``lost``: true pieces without an outcome in the cell's books (or outcome-less pieces there);
    ``placed_twice``: pieces put in the bin (or marked placed) more than once; ``wrong_piece``:
    pieces the cell marked placed that are not in the bin; ``in_bin_not_placed``: pieces in the
    bin that the cell rejected (a release it could not confirm, e.g. a servo failing mid-release);
    ``moves_executed_twice``: motions the controller executed more than once (same session and
    sequence number); ``done_without_execution``: motions the cell saw done that the controller
    never executed; ``feasible`` / ``feasible_placed``: graspable, reachable, measured pieces and
    how many of them are in the bin (pieces within ``borderline_mm`` of a gripper limit are
    ``borderline_length``: the measurement error may put them on either side, so they count neither
    way); ``extra_reports``: outcomes of measurements that belong to no true piece (a rendered
    profiler's spurious or split segments, refs ``extra@...``), which the cell handled like pieces.
    References are compared by :func:`truth_id` (``sim-3@scan2.1`` is true piece 3).
    """
    by_ref: dict[str, list[Any]] = {}
    for o in report.outcomes:
        by_ref.setdefault(truth_id(o.ref), []).append(o)
    failed_refs = {truth_id(r) for r in failed_refs}
    truth_ids = sorted(world.pieces)
    lost = [pid for pid in truth_ids if f"sim-{pid}" not in by_ref] + list(report.unresolved)
    placed_refs = [truth_id(o.ref) for o in report.outcomes if o.outcome == "placed"]
    extras = [o for o in report.outcomes if not truth_id(o.ref).startswith("sim-")]
    bin_refs = [f"sim-{pid}" for pid in world.bin]
    wrong = len(set(placed_refs) - set(bin_refs))
    unconfirmed = sorted(set(bin_refs) - set(placed_refs))
    twice = (len(bin_refs) - len(set(bin_refs))) + (len(placed_refs) - len(set(placed_refs)))
    keys = [(m.session, m.seq) for m in executed]
    done = {(m["session"], m["seq"]) for m in report.moves}
    ws = Irb140Workspace()
    lo, hi = gripper.grasp_range_mm
    # within borderline_mm (1 mm: 3 sigma of the modelled length error) of a gripper limit, the
    # measured length may fall on either side: such pieces are "borderline", counted neither way
    borderline = [pid for pid in truth_ids if min(abs(world.pieces[pid].length_mm - lo),
                                                  abs(world.pieces[pid].length_mm - hi)) < borderline_mm]  # fmt: skip
    feasible = [pid for pid in truth_ids if f"sim-{pid}" not in failed_refs and pid not in borderline
                and _feasible(world.pieces[pid], layout, gripper, ws)]  # fmt: skip
    in_bin = set(world.bin)
    return {
        "lost": len(lost),
        "lost_pieces": lost,
        "placed_twice": twice,
        "moves_executed_twice": len(keys) - len(set(keys)),
        "in_bin": len(world.bin),
        "wrong_piece": wrong,
        "in_bin_not_placed": len(unconfirmed),
        "on_floor": len(world.floor),
        "done_without_execution": len(done - set(keys)),
        "executed_without_done": len(set(keys) - done),
        "borderline_length": borderline,
        "feasible": len(feasible),
        "feasible_placed": sum(pid in in_bin for pid in feasible),
        "feasible_not_placed": [pid for pid in feasible if pid not in in_bin],
        "extra_reports": len(extras),
        "extra_outcomes": [{"piece": o.piece, "ref": o.ref, "outcome": o.outcome, "reason": o.reason} for o in extras],
    }


def run_simulation(
    config: SimConfig,
    *,
    log_path: str | Path | None = None,
    timeline_path: str | Path | None = None,
    inject: Callable[[SimWorld], None] | None = None,
) -> SimResult:
    """Run the cell in simulation and check it against the ground truth.

    ``inject(world)`` is called once everything is wired, before the cell starts (tests use it to
    script faults: ``world.emu`` is the gripper's emulated bus, ``world.ctrl`` the controller).

    Returns
    -------
    SimResult
    """
    faults, gripper_fail = parse_faults(config.faults, config.seed)
    ts = float(config.time_scale)
    # the run ends when every piece has its outcome; the idle timeout is only a safety net here
    # (a long device failure under load must not end the run before the last piece is reported)
    cell_cfg = config.cell if config.cell is not None else CellConfig(belt_speed_mm_s=config.belt_speed_mm_s,
                                                                      idle_timeout_s=600.0)
    layout = cell_cfg.layout
    gcfg = config.gripper if config.gripper is not None else sim_gripper_config(ts)
    if config.explicit_pieces is not None:
        pieces = [TruePiece(p.id, np.array(p.center_mm, dtype=float), p.orientation_rad, p.length_mm, p.width_mm,
                            p.height_mm) for p in config.explicit_pieces]  # fmt: skip
    else:
        pieces = make_pieces(config, layout)
    # only the rendered profiler stops the world; the modelled runs keep the plain monotonic clock
    wall_clock = FreezableClock() if config.sensor == "rendered" else None
    sensor = _make_sensor(config, pieces, wall_clock)  # rig tables built before the clock starts
    world = SimWorld(pieces, layout, gcfg, gripper_fail=gripper_fail, seed=config.seed,
                     capture_across_mm=config.capture_across_mm, capture_angle_rad=config.capture_angle_rad,
                     weak_grip_share=config.weak_grip_share)  # fmt: skip
    wall0 = time.perf_counter()
    ctrl = _WorldAbbController(world, time_scale=ts, faults=faults,
                               clock=wall_clock if wall_clock is not None else time.monotonic)
    with ctrl:
        clock = CellClock(ctrl.now, ts)
        conveyor = SimulatedConveyor(config.belt_speed_mm_s, clock.now)
        world.ctrl, world.conveyor = ctrl, conveyor
        emu = _WorldDynamixelBus(world, {j.servo_id: "AX-12A" for j in gcfg.jaws}, clock=ctrl.now)
        world.emu = emu
        with emu, EventLog(log_path, clock.now) as log:
            if inject is not None:
                inject(world)
            link = AbbLink(ctrl.port, timing=sim_link_timing(ts))
            # answer timeout 0.2 s: the emulator answers in about 1 ms, but shares 2 loaded cores
            with link, DynamixelBus(emu.port, 1_000_000, answer_timeout_s=0.2) as bus:
                gripper = AxGripper(bus, gcfg, clock=clock.now, sleep=clock.sleep)
                tracker = ConveyorTracker(conveyor, clock, config.belt_speed_mm_s)
                expected = getattr(sensor, "expected_reports", lambda: len(pieces))
                cell = _SimPickCell(link, gripper, sensor, tracker, clock, cell_cfg, log, expected=expected)
                report = cell.run(max_pieces=len(pieces))
            executed = ctrl.executed()
            device_errors = [e for e in (ctrl.error, emu.error) if e is not None]
        records = list(log.records)
    if device_errors:
        raise RuntimeError(f"pickcell simulation: an emulator thread failed: {device_errors[0]!r}")
    wall = time.perf_counter() - wall0
    failed_refs = {r["ref"] for r in records if r["kind"] == "intake" and "failure" in r}
    # the rendered profiler's lengths are biased by up to ~1.3 mm (docs/pickcell.md): borderline within 2 mm
    truth = truth_check(report, world, executed, failed_refs, layout, gcfg,
                        borderline_mm=2.0 if config.sensor == "rendered" else 1.0)
    tl = None
    if timeline_path is not None:
        tl = str(plot_timeline(records, timeline_path,
                               title=f"pickcell: {len(pieces)} pieces, seed {config.seed}, faults "
                                     f"'{config.faults or 'none'}'"))  # fmt: skip
    return SimResult(report, truth, executed, ctrl.stats.as_dict(), config, wall, gripper_fail, list(world.events),
                     str(log_path) if log_path is not None else None, tl, records, sensor,
                     wall_clock.frozen_s if wall_clock is not None else 0.0)  # fmt: skip
