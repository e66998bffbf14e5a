"""The pickcell's simulated profiler on the real chain: rendered laser-sheet frames -> ``laserkit.scan``.

:class:`RenderedProfiler` is a :class:`~laserkit.apps.pickcell_sensor.PieceSensor` for the
simulated cell. As the belt carries the simulation's true pieces through the laser line it
renders the profiler camera's frames (:func:`laserkit.sim.conveyor.render_scan_frames`: the
physically based renderer, shot and read noise), runs :func:`laserkit.scan.pipeline.scan_pieces`
on them (stripes -> triangulation -> height map -> segmentation -> pieces) and hands each measured
:class:`~laserkit.scan.pieces.Piece` to the cell with :meth:`MeasuredPiece.from_piece`. Nothing
of the truth goes into a measurement; the truth is used only to decide *which* stretches of belt
to render (empty belt carries no information) and to keep the books (which true piece a
measurement belongs to, and a :class:`ScanFailure` for every true piece the scan did not measure).

Frames and the mapping
----------------------
* **Cell belt frame** ``belt`` (:mod:`laserkit.apps.conveyor`): fixed in space, x across the belt
  (0 on its centre line), y along the travel, z up, origin on the belt surface; the laser line
  lies across the belt at ``belt y = laser_y_mm``. A true piece (:class:`TruePiece`) is at
  ``center_mm + e * y`` when the encoder reads ``e``.
* **Scan frame** ``scan`` (:mod:`laserkit.scan`, DESIGN.md) of one scan window: the belt frame
  *at the window's frame 0*, origin on the belt under the laser line at the profiler's centre
  (the world frame of :class:`~laserkit.sim.conveyor.ConveyorRig`: its sheet is the plane
  ``y = 0``, its camera looks at the line from upstream), x along the line, y along the travel,
  z up. The profiler is mounted with its centre at ``belt x = profiler_x_mm``, its line
  perpendicular to the travel, so the two frames are parallel::

      p_belt = belt_from_scan @ p_scan = p_scan + (profiler_x_mm, laser_y_mm, 0)
      holding when the encoder reads e_w, the reading at the window's frame 0.

* **Encoder**: frame ``k`` of a window is taken when the encoder reads ``e_w + k * step_mm`` (the
  camera triggered by the encoder; ``e_w`` and ``step_mm`` are multiples of the 0.1 mm count),
  so the scan's ``travel_mm[k] = k * step_mm`` and a measured piece is reported with
  ``encoder_mm = e_w``: the cell then predicts it at ``center + (e - e_w) * y``.
* Rendering uses the same mapping backwards: a true piece is put in the window's scene at
  ``(c_x - profiler_x_mm, c_y + e_w - laser_y_mm)``, at its true orientation.

Scan windows
------------
A piece's window runs from ``margin_mm`` before its leading edge reaches the line to
``margin_mm`` after its trailing edge has passed it; overlapping windows (touching or close
pieces) are merged and scanned together, so the pipeline's segmentation separates touching
pieces. A window is rendered and scanned in one batch at the first poll after its last frame
plus ``report_lag_mm`` (the real pipeline's latency: ~0.5 ms of CPU per frame, docs/scan.md),
and each of its pieces is reported then, once.

Time: rendering a frame costs 20-40 ms of CPU (full camera), which a real camera does not. In the simulated cell
``run_simulation`` freezes the simulated world (robot, servos, belt: one clock) while the
profiler renders and scans (``freeze``), as if the profiler ran on its own hardware in real time.

Books (what becomes of every true piece and every measurement)
--------------------------------------------------------------
A measurement belongs to the true piece whose footprint contains its centre (1 mm tolerance).

* one measurement of a true piece -> :class:`MeasuredPiece` with ref ``sim-<id>@scan<w>.<label>``;
  when the scan marks it ``at_border`` (cut by the side of the field of view) -> a
  :class:`ScanFailure` instead: it was not seen whole;
* no measurement -> :class:`ScanFailure` (``the scan found no piece where it passed``, or
  ``merged with a neighbour`` when another measurement's rectangle covers its centre, or
  ``outside the profiler's view``), with its truth centre as the rough position;
* several -> the largest is its measurement, the others are *extra* measurements;
* a measurement on no true piece (a spurious one, or an extra part of a split piece) is an
  **extra**: reported as a :class:`MeasuredPiece` with ref ``extra@scan<w>.<label>``, because a
  real profiler could not tell it from a piece — the cell tries it like any other (it ends
  "grip failed" when nothing is there) — or as a :class:`ScanFailure` when it is ``at_border``.
  ``extras`` counts them; the simulation expects ``len(pieces) + extras`` outcomes.
"""

from __future__ import annotations

import contextlib
import math
import time
from collections.abc import Callable, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from laserkit.apps.pickcell_sensor import MeasuredPiece, ScanFailure, SensorReading, TruePiece
from laserkit.errors import EstimationError, InputError, LaserkitError
from laserkit.geometry import Pose

__all__ = ["RenderedProfilerConfig", "RenderedProfiler", "ScanWindow", "plan_windows", "accuracy_summary"]

#: Encoder resolution of the simulated belt (``SimulatedConveyor.mm_per_count``), mm.
ENCODER_COUNT_MM = 0.1

#: A true piece whose length exceeds its width by less than this is square: its orientation
#: error is counted modulo 90 deg in the records (``make_pieces`` clamps the width to the length).
SQUARE_MM = 1.0


@dataclass(frozen=True)
class RenderedProfilerConfig:
    """The simulated profiler's rig, sampling and reporting.

    Parameters
    ----------
    camera_scale : float
        The 640x480 mono camera (:func:`laserkit.camera.mono_camera`) scaled by this (0.5: 320x240).
    design_piece_mm : float
        The rig is ``ConveyorRig.design(design_piece_mm)``: the working distance at which a piece
        this long fills the sensor's short side. 350 mm (the default) gives a 525 mm working
        distance and a view 494 mm wide on the belt (468 mm at 30 mm height): the cell's 500 mm
        belt, with 0.73 mm pixels at the centre (full resolution). 120 mm is the scan bench's
        rig (172 mm view, 0.26 mm pixels).
    fan_angle_deg, power_mw : float
        The line laser, 300 mm above the belt: a 90 deg fan draws a line 600 mm long (the scan
        bench's 40 deg fan covers only 218 mm); 14 mW keeps the irradiance at the line's centre
        near that of the bench's 7 mW over 40 deg.
    step_mm : float
        Belt travel between frames, a multiple of the encoder count (0.1 mm).
    margin_mm : float
        Belt scanned before a piece's leading edge and after its trailing edge.
    report_lag_mm : float
        A window's pieces are reported once the belt has moved this far past its last frame.
    laser_y_mm : float
        Belt y of the laser line (cell frame).
    profiler_x_mm : float
        Belt x of the profiler's centre (where its optical axis meets the line), cell frame.
    method : str
        ``laserkit.scan`` chain, ``"better"`` or ``"paper"``.
    match_tol_mm : float
        A measured centre up to this far outside a true footprint still belongs to it.
    """

    camera_scale: float = 1.0
    design_piece_mm: float = 350.0
    fan_angle_deg: float = 90.0
    power_mw: float = 14.0
    step_mm: float = 0.7
    margin_mm: float = 10.0
    report_lag_mm: float = 5.0
    laser_y_mm: float = 0.0
    profiler_x_mm: float = 0.0
    method: str = "better"
    match_tol_mm: float = 1.0

    def __post_init__(self) -> None:
        for key in ("camera_scale", "design_piece_mm", "fan_angle_deg", "power_mw", "step_mm", "margin_mm",
                    "report_lag_mm", "laser_y_mm", "profiler_x_mm", "match_tol_mm"):  # fmt: skip
            v = getattr(self, key)
            try:
                v = float(v)
            except (TypeError, ValueError):
                raise InputError(f"RenderedProfilerConfig {key}: expected a number, got {v!r}") from None
            if not math.isfinite(v):
                raise InputError(f"RenderedProfilerConfig {key}: not finite ({v})")
            object.__setattr__(self, key, v)
        for key in ("camera_scale", "design_piece_mm", "fan_angle_deg", "power_mw", "step_mm"):
            if getattr(self, key) <= 0:
                raise InputError(f"RenderedProfilerConfig {key} must be > 0, got {getattr(self, key)}")
        for key in ("margin_mm", "report_lag_mm", "match_tol_mm"):
            if getattr(self, key) < 0:
                raise InputError(f"RenderedProfilerConfig {key} must be >= 0, got {getattr(self, key)}")
        counts = self.step_mm / ENCODER_COUNT_MM
        if abs(counts - round(counts)) > 1e-6:
            raise InputError(f"RenderedProfilerConfig step_mm must be a multiple of the encoder count "
                             f"{ENCODER_COUNT_MM} mm, got {self.step_mm}")  # fmt: skip
        from laserkit.scan.pieces import METHODS

        if self.method not in METHODS:
            raise InputError(f"RenderedProfilerConfig method: expected one of {list(METHODS)}, got {self.method!r}")

    @classmethod
    def quick(cls, **kw: Any) -> RenderedProfilerConfig:
        """The tests' rig: the scan bench's (120 mm design: a view 172 mm wide across the belt,
        centred on it; 40 deg, 7 mW laser) with the half-resolution camera (0.51 mm pixels) and a
        0.6 mm step."""
        base: dict[str, Any] = {"camera_scale": 0.5, "design_piece_mm": 120.0, "fan_angle_deg": 40.0, "power_mw": 7.0,
                                "step_mm": 0.6}
        return cls(**{**base, **kw})

    def rig(self) -> Any:
        """The :class:`~laserkit.sim.conveyor.ConveyorRig` of this configuration."""
        from laserkit.camera import mono_camera
        from laserkit.sim.conveyor import ConveyorRig

        cam = mono_camera("profiler")
        if self.camera_scale != 1.0:
            cam = cam.scaled(self.camera_scale)
        return ConveyorRig.design(self.design_piece_mm, camera=cam, fan_angle_deg=self.fan_angle_deg,
                                  power_mw=self.power_mw)

    @property
    def belt_from_scan(self) -> Pose:
        """``belt_from_scan``: the scan frame at a window's frame 0 in the cell's belt frame (mm)."""
        return Pose.from_rt(np.eye(3), [self.profiler_x_mm, self.laser_y_mm, 0.0], "belt", "scan")


@dataclass(frozen=True)
class ScanWindow:
    """A stretch of belt scanned in one go.

    Attributes
    ----------
    index : int
    start_mm : float
        Encoder reading at frame 0 (a multiple of the encoder count).
    frames : int
        Frames ``k = 0 .. frames - 1`` at ``start_mm + k * step_mm``.
    step_mm : float
    ids : tuple of int
        The true pieces that pass the line during the window.
    """

    index: int
    start_mm: float
    frames: int
    step_mm: float
    ids: tuple[int, ...]

    @property
    def end_mm(self) -> float:
        """Encoder reading at the last frame."""
        return self.start_mm + (self.frames - 1) * self.step_mm

    @property
    def travel_mm(self) -> NDArray[np.float64]:
        """Travel of each frame since frame 0, shape (frames,), mm."""
        return np.arange(self.frames, dtype=np.float64) * self.step_mm


def _lead_trail(p: TruePiece, laser_y_mm: float) -> tuple[float, float]:
    """Encoder readings at which the piece's leading edge reaches the line and its trailing edge leaves it."""
    hy = p.half_extent_y_mm()
    return laser_y_mm - p.center_mm[1] - hy, laser_y_mm - p.center_mm[1] + hy


def plan_windows(pieces: Sequence[TruePiece], config: RenderedProfilerConfig) -> list[ScanWindow]:
    """The scan windows of a set of true pieces, in belt order (see the module docstring).

    Returns
    -------
    list of ScanWindow
    """
    spans = []
    for p in pieces:
        lead, trail = _lead_trail(p, config.laser_y_mm)
        spans.append((lead - config.margin_mm, trail + config.margin_mm, p.id))
    spans.sort()
    groups: list[list[Any]] = []
    for lo, hi, pid in spans:
        if groups and lo <= groups[-1][1]:
            groups[-1][1] = max(groups[-1][1], hi)
            groups[-1][2].append(pid)
        else:
            groups.append([lo, hi, [pid]])
    out = []
    c = ENCODER_COUNT_MM
    for k, (lo, hi, ids) in enumerate(groups):
        start = math.floor(lo / c + 1e-9) * c
        n = int(math.ceil((hi - start) / config.step_mm - 1e-9)) + 1
        out.append(ScanWindow(k, round(start, 6), n, config.step_mm, tuple(ids)))
    return out


def _angle_diff_deg(a_rad: float, b_rad: float) -> float:
    """Signed difference of two axis directions, degrees in [-90, 90)."""
    return float((math.degrees(a_rad - b_rad) + 90.0) % 180.0 - 90.0)


@dataclass
class _Stats:
    windows: int = 0
    frames: int = 0
    render_s: float = 0.0
    scan_cpu_s: float = 0.0
    frozen_s: float = 0.0
    setup_s: float = 0.0


class RenderedProfiler:
    """A :class:`~laserkit.apps.pickcell_sensor.PieceSensor` that renders the belt and runs the
    real scan pipeline (see the module docstring for the frames, windows and books).

    Parameters
    ----------
    pieces : sequence of TruePiece
        The simulation's true pieces (read once, here: their poses at encoder 0).
    config : RenderedProfilerConfig, optional
    seed : int
        Image noise (window ``w`` renders with seed ``seed * 1000 + w``).
    freeze : callable, optional
        ``freeze()`` returns a context manager during which the simulated world's clock stands
        still; rendering and scanning run inside it. Default: nothing is frozen.

    Attributes
    ----------
    windows : list of ScanWindow
    records : list of dict
        One per true piece reported and per extra measurement: ``id`` (None for extras),
        ``window``, ``outcome`` (``measured``, ``failure``, ``extra``), ``reason``, and for
        measured pieces the truth and the errors (``center_err_mm``, ``dx_mm``, ``dy_mm``,
        ``orientation_err_deg`` — modulo 90 deg for a ``square`` piece —, ``length_err_mm``,
        ``width_err_mm``, ``height_err_mm``).
    extras : int
        Measurements reported that belong to no true piece.
    """

    def __init__(
        self,
        pieces: Sequence[TruePiece],
        config: RenderedProfilerConfig | None = None,
        *,
        seed: int = 0,
        freeze: Callable[[], AbstractContextManager[Any]] | None = None,
    ) -> None:
        from laserkit.scan.pipeline import ScanSetup

        self.config = config if config is not None else RenderedProfilerConfig()
        self.seed = int(seed)
        self._freeze = freeze if freeze is not None else contextlib.nullcontext
        t0 = time.perf_counter()
        self.rig = self.config.rig()
        self.setup = ScanSetup(self.rig.camera, self.rig.sheet_plane_cam, self.rig.camera_from_belt)
        self.stats = _Stats(setup_s=time.perf_counter() - t0)
        self._truth = {p.id: TruePiece(p.id, np.array(p.center_mm, dtype=np.float64), float(p.orientation_rad),
                                       float(p.length_mm), float(p.width_mm), float(p.height_mm))
                       for p in pieces}  # fmt: skip
        if len(self._truth) != len(pieces):
            raise InputError("RenderedProfiler: the true pieces' ids must be unique")
        self.windows = plan_windows(list(self._truth.values()), self.config)
        self._next = 0
        self.records: list[dict[str, Any]] = []
        self.extras = 0
        self.reported: list[int] = []
        """Ids of the true pieces reported so far (measured or failed), in order."""

    # ------------------------------------------------------------------ sensor interface
    @property
    def remaining(self) -> int:
        """True pieces not reported yet."""
        return sum(len(w.ids) for w in self.windows[self._next :])

    def expected_reports(self) -> int:
        """Reports the cell will have received in all: every true piece plus the extras so far."""
        return len(self._truth) + self.extras

    def poll(self, encoder_mm: float) -> SensorReading:
        """Pieces and failures of every window completed by encoder reading ``encoder_mm``.

        A window is complete once the encoder has passed its last frame by ``report_lag_mm``;
        it is rendered and scanned then (inside ``freeze()``). A window whose rendering or scan
        raises a :class:`~laserkit.errors.LaserkitError` reports each of its pieces as a
        :class:`ScanFailure` ("scan failed: ...").
        """
        try:
            e_now = float(encoder_mm)
        except (TypeError, ValueError):
            raise InputError(f"encoder_mm: expected a number, got {encoder_mm!r}") from None
        if not math.isfinite(e_now):
            raise InputError(f"encoder_mm: not finite ({e_now})")
        pieces: list[MeasuredPiece] = []
        failures: list[ScanFailure] = []
        lag = self.config.report_lag_mm
        while self._next < len(self.windows) and self.windows[self._next].end_mm + lag <= e_now + 1e-9:
            w = self.windows[self._next]
            self._next += 1
            t0 = time.perf_counter()
            with self._freeze():
                try:
                    ps, fs = self.scan_window(w)
                except LaserkitError as exc:  # the window's pieces are reported all the same
                    ps, fs = self._book(w, [], f"scan failed: {exc}")
            self.stats.frozen_s += time.perf_counter() - t0
            pieces += ps
            failures += fs
        return SensorReading(tuple(pieces), tuple(failures))

    # ------------------------------------------------------------------ the chain
    def to_belt(self, piece: Any) -> Any:
        """A scan :class:`~laserkit.scan.pieces.Piece` (scan frame at a window's frame 0) with its
        centre and corners in the cell's belt frame (same encoder reading; the frames are parallel)."""
        T = self.config.belt_from_scan
        return replace(piece, center_mm=T.apply(piece.center_mm)[0], corners_mm=piece.corners_mm + T.t_mm[:2])

    def spec_of(self, p: TruePiece, start_mm: float) -> Any:
        """The true piece as a :class:`~laserkit.sim.conveyor.PieceSpec` in the scan frame of a
        window whose frame 0 is at encoder ``start_mm``."""
        from laserkit.sim.conveyor import PieceSpec

        cfg = self.config
        return PieceSpec((float(p.center_mm[0]) - cfg.profiler_x_mm, float(p.center_mm[1]) + start_mm - cfg.laser_y_mm),
                         p.orientation_rad, p.length_mm, p.width_mm, p.height_mm, texture_seed=1000 + p.id,
                         name=f"sim-{p.id}")  # fmt: skip

    def render_window(self, w: ScanWindow) -> NDArray[np.uint8]:
        """The window's frames, shape (frames, H, W), uint8 (every true piece near the line is in
        the scene, not only the window's own)."""
        from laserkit.sim.conveyor import render_scan_frames

        lo, hi = w.start_mm - 300.0, w.end_mm + 300.0
        spans = {pid: _lead_trail(p, self.config.laser_y_mm) for pid, p in self._truth.items()}
        specs = [self.spec_of(p, w.start_mm) for pid, p in self._truth.items()
                 if spans[pid][1] >= lo and spans[pid][0] <= hi]  # fmt: skip
        return render_scan_frames(self.rig, specs, w.travel_mm.tolist(), seed=self.seed * 1000 + w.index)

    def scan_window(self, w: ScanWindow) -> tuple[list[MeasuredPiece], list[ScanFailure]]:
        """Render, scan and book one window (normally called by :meth:`poll`)."""
        from laserkit.scan.pipeline import scan_pieces

        rig = self.rig
        t0 = time.perf_counter()
        frames = self.render_window(w)
        self.stats.render_s += time.perf_counter() - t0
        self.stats.windows += 1
        self.stats.frames += w.frames
        c0 = time.process_time()
        try:
            res = scan_pieces(frames, w.travel_mm, rig.camera, rig.sheet_plane_cam, rig.camera_from_belt,
                              method=self.config.method, setup=self.setup)  # fmt: skip
            measured = list(res.pieces)
            why_none = "the scan found no piece where it passed"
        except EstimationError as exc:
            measured, why_none = [], f"scan failed: {exc}"
        finally:
            self.stats.scan_cpu_s += time.process_time() - c0
        del frames
        return self._book(w, measured, why_none)

    def _book(self, w: ScanWindow, measured: list[Any], why_none: str) -> tuple[list[MeasuredPiece], list[ScanFailure]]:
        """The window's reports from its measured pieces (scan frame); the books (``records``,
        ``reported``, ``extras``) change only once all of them are made."""
        cfg = self.config
        records: list[dict[str, Any]] = []
        reported: list[int] = []
        extras = 0
        to_belt = cfg.belt_from_scan
        specs = {pid: self.spec_of(self._truth[pid], w.start_mm) for pid in w.ids}
        owner: dict[int, int | None] = {}
        for j, m in enumerate(measured):
            owner[j] = None
            for pid, s in specs.items():
                if _inside(s, m.center_mm[:2], cfg.match_tol_mm):
                    owner[j] = pid
                    break
        pieces: list[MeasuredPiece] = []
        failures: list[ScanFailure] = []
        x_lo, x_hi = self.setup.lut.x_range_mm(0.0)
        for pid in sorted(w.ids, key=lambda i: -specs[i].center_xy_mm[1]):  # downstream first
            s = specs[pid]
            mine = [j for j in owner if owner[j] == pid]
            truth = s.truth()
            center_belt = to_belt.apply([*s.center_xy_mm, s.height_mm / 2])[0]
            ref = f"sim-{pid}"
            rec: dict[str, Any] = {"id": pid, "window": w.index, "truth": truth}
            reported.append(pid)
            if not mine:
                corners = s.corners_xy()
                if corners[:, 0].max() < x_lo or corners[:, 0].min() > x_hi:
                    reason = "outside the profiler's view (across the belt)"
                elif any(_inside_rect(m.corners_mm, s.center_xy_mm) for m in measured):
                    reason = "not measured on its own: merged with a neighbour in the scan"
                else:
                    reason = why_none
                failures.append(ScanFailure(w.start_mm, reason, center_belt, f"{ref}@scan{w.index}"))
                records.append({**rec, "outcome": "failure", "reason": reason})
                continue
            mine.sort(key=lambda j: -measured[j].area_mm2)
            for j in mine[1:]:
                owner[j] = None  # parts of a split piece: extras
            m = measured[mine[0]]
            mref = f"{ref}@scan{w.index}.{m.label}"
            if m.at_border:
                reason = "not seen whole: cut by the side of the profiler's view (at_border)"
                failures.append(ScanFailure(w.start_mm, reason, to_belt.apply(m.center_mm)[0], mref))
                records.append({**rec, "outcome": "failure", "reason": reason})
                continue
            pieces.append(MeasuredPiece.from_piece(self.to_belt(m), w.start_mm, mref))
            d = np.asarray(m.center_mm[:2]) - np.asarray(s.center_xy_mm)
            dang = _angle_diff_deg(m.orientation_rad, math.radians(truth["orientation_deg"]))
            square = truth["length_mm"] - truth["width_mm"] < SQUARE_MM
            if square:  # no long axis: the orientation is defined modulo 90 deg
                dang = (dang + 45.0) % 90.0 - 45.0
            records.append({
                **rec, "outcome": "measured", "reason": "", "ref": mref, "square": square,
                "center_err_mm": float(np.hypot(*d)), "dx_mm": float(d[0]), "dy_mm": float(d[1]),
                "orientation_err_deg": dang,
                "length_err_mm": m.length_mm - truth["length_mm"], "width_err_mm": m.width_mm - truth["width_mm"],
                "height_err_mm": m.height_mm - truth["height_mm"], "occluded_fraction": m.occluded_fraction,
            })  # fmt: skip
        for j, m in enumerate(measured):
            if owner[j] is not None:
                continue
            extras += 1
            ref = f"extra@scan{w.index}.{m.label}"
            c = to_belt.apply(m.center_mm)[0]
            rec = {"id": None, "window": w.index, "ref": ref, "center_mm": c.tolist(), "length_mm": m.length_mm,
                   "width_mm": m.width_mm, "height_mm": m.height_mm}  # fmt: skip
            if m.at_border:
                reason = "extra measurement cut by the side of the profiler's view (at_border)"
                failures.append(ScanFailure(w.start_mm, reason, c, ref))
                records.append({**rec, "outcome": "extra", "reason": reason})
            else:
                pieces.append(MeasuredPiece.from_piece(self.to_belt(m), w.start_mm, ref))
                records.append({**rec, "outcome": "extra", "reason": "reported as a piece (no true piece there)"})
        self.records += records
        self.reported += reported
        self.extras += extras
        return pieces, failures

    def summary(self) -> dict[str, Any]:
        """Rig, sampling, cost and accuracy against the truth (for the CLI's JSON)."""
        cfg, st = self.config, self.stats
        cam = self.rig.camera
        return {
            "kind": "rendered",
            "camera_px": [cam.width, cam.height],
            "design_piece_mm": cfg.design_piece_mm,
            "working_distance_mm": self.rig.working_distance_mm,
            "footprint_mm": self.rig.footprint_mm(),
            "view_mm": [float(v) for v in self.setup.lut.x_range_mm(0.0)],
            "step_mm": cfg.step_mm,
            "method": cfg.method,
            "windows": st.windows,
            "frames": st.frames,
            "render_s": st.render_s,
            "scan_cpu_s": st.scan_cpu_s,
            "frozen_s": st.frozen_s,
            "setup_s": st.setup_s,
            "measured": sum(r["outcome"] == "measured" for r in self.records),
            "failures": [{"piece": r["id"], "reason": r["reason"]} for r in self.records if r["outcome"] == "failure"],
            "extras": self.extras,
            "accuracy": accuracy_summary(self.records),
        }


def accuracy_summary(records: Sequence[dict[str, Any]]) -> dict[str, Any]:
    """Max, RMS and mean (bias) of each error over the measured pieces of ``records``.

    Returns
    -------
    dict
        ``{"n": N, "center_err_mm": {"max", "rms", "mean"}, "orientation_err_deg": .., "length_err_mm": ..,
        "width_err_mm": .., "height_err_mm": ..}`` (``max`` of the absolute values; empty without pieces).
    """
    rows = [r for r in records if r.get("outcome") == "measured"]
    out: dict[str, Any] = {"n": len(rows)}
    if not rows:
        return out
    for key in ("center_err_mm", "dx_mm", "dy_mm", "orientation_err_deg", "length_err_mm", "width_err_mm",
                "height_err_mm"):  # fmt: skip
        v = np.array([r[key] for r in rows], dtype=np.float64)
        out[key] = {"max": float(np.abs(v).max()), "rms": float(np.sqrt(np.mean(v**2))), "mean": float(v.mean())}
    return out


def _inside(spec: Any, xy: NDArray[np.float64], tol_mm: float) -> bool:
    """Whether ``xy`` (scan frame) lies within a true footprint grown by ``tol_mm``."""
    c, s = math.cos(spec.angle_rad), math.sin(spec.angle_rad)
    d = np.asarray(xy, dtype=np.float64) - np.asarray(spec.center_xy_mm)
    return (abs(d[0] * c + d[1] * s) <= spec.length_mm / 2 + tol_mm
            and abs(-d[0] * s + d[1] * c) <= spec.width_mm / 2 + tol_mm)  # fmt: skip


def _inside_rect(corners: NDArray[np.float64], xy: Any) -> bool:
    """Whether ``xy`` lies inside the convex quadrilateral ``corners`` (4, 2)."""
    p = np.asarray(corners, dtype=np.float64)
    q = np.asarray(xy, dtype=np.float64)
    e = np.roll(p, -1, axis=0) - p
    r = q - p
    cross = e[:, 0] * r[:, 1] - e[:, 1] * r[:, 0]
    return bool(np.all(cross >= 0) or np.all(cross <= 0))

