"""The rendered profiler (``laserkit.apps.pickcell_profiler``): the mapping between the cell's and
the scan's frames, the books (every true piece measured or a ScanFailure, extra measurements),
and a short simulated cell run on the real chain (render -> stripes -> triangulation -> pieces ->
pick pose -> ABB link -> gripper).

Rendering uses the tests' rig, ``RenderedProfilerConfig.quick()``: the scan bench's 120 mm design
(view 172 mm across the belt) with the half-resolution 320x240 camera (0.51 mm pixels) and a
0.6 mm step, about 100 frames and 3 s of rendering per piece on the loaded 2-core machine.

Tolerances on the measured pieces against the truth: centre 0.6 mm, length and width 1.2 mm,
orientation 1.0 deg, height 0.2 mm. Measured on these pieces with this rig: 0.35 mm, 0.82 mm,
0.62 deg, 0.003 mm (``tests/scan/test_scan_sim.py`` allows 0.4 mm, 0.8 mm, 0.6 deg for one
320x240 scan; the margin covers other noise seeds). The cell needs far less: it grasps a piece
within 10 mm of the jaw centre and 15 deg of their axis, and checks the length against a 3 mm
squeeze.
"""

from __future__ import annotations

import contextlib
import math

import numpy as np
import pytest

from laserkit.apps.pickcell_profiler import (
    RenderedProfiler,
    RenderedProfilerConfig,
    ScanWindow,
    accuracy_summary,
    plan_windows,
)
from laserkit.apps.pickcell_sensor import MeasuredPiece, PieceSensor, TruePiece
from laserkit.apps.pickcell_sim import FreezableClock, SimConfig, run_simulation, truth_id
from laserkit.errors import EstimationError, InputError
from laserkit.scan.pieces import Piece, wrap_orientation
from tests.apps.test_pickcell import LOAD_REASONS, assert_invariants, disturbed, placed_unless_disturbed

TOL = {"center_err_mm": 0.6, "length_err_mm": 1.2, "width_err_mm": 1.2, "orientation_err_deg": 1.0,
       "height_err_mm": 0.2}  # fmt: skip


def piece(pid, x, y, L, W, H, theta):
    """A true piece whose centre is at belt (x, y) when the encoder reads 0."""
    return TruePiece(pid, np.array([x, y, 0.0]), theta, L, W, H)


def within_tolerances(rec):
    return all(abs(rec[k]) <= v for k, v in TOL.items())


class CountingFreeze:
    """A ``freeze`` hook that counts how often the profiler stops the world."""

    def __init__(self):
        self.entered = 0

    @contextlib.contextmanager
    def __call__(self):
        self.entered += 1
        yield


# ------------------------------------------------------------------------------ no rendering
def test_config_windows_and_mapping_algebra():
    with pytest.raises(InputError, match="multiple of the encoder count"):
        RenderedProfilerConfig(step_mm=0.65)
    with pytest.raises(InputError, match="camera_scale must be > 0"):
        RenderedProfilerConfig(camera_scale=0)
    with pytest.raises(InputError, match="method"):
        RenderedProfilerConfig(method="hough")
    with pytest.raises(InputError, match="margin_mm must be >= 0"):
        RenderedProfilerConfig(margin_mm=-1)
    with pytest.raises(InputError, match="--sensor: expected one of modelled, rendered"):
        SimConfig(sensor="camera")
    cfg = RenderedProfilerConfig.quick(laser_y_mm=12.0, profiler_x_mm=-30.0)
    T = cfg.belt_from_scan
    assert (T.dst, T.src) == ("belt", "scan")
    assert np.allclose(T.R, np.eye(3)) and np.allclose(T.t_mm, [-30.0, 12.0, 0.0])
    # a touching pair is one window; a piece far upstream another
    a = piece(1, 0.0, -40.0, 40.0, 20.0, 10.0, 0.0)          # y -50..-30
    b = piece(2, 30.0, -40.0, 20.0, 16.0, 15.0, 0.0)         # x 20..40, touches a along x = 20
    c = piece(3, 0.0, -300.0, 30.0, 20.0, 10.0, math.pi / 2)  # extent along y: 30
    ws = plan_windows([c, b, a], cfg)
    assert [w.ids for w in ws] == [(1, 2), (3,)]
    for w, (lead, trail) in zip(ws, [(12 + 30, 12 + 50), (12 + 285, 12 + 315)], strict=True):
        assert isinstance(w, ScanWindow)
        assert round(w.start_mm / 0.1, 6) == round(w.start_mm / 0.1)          # on the encoder grid
        assert w.start_mm <= lead - cfg.margin_mm < w.start_mm + 0.1
        assert trail + cfg.margin_mm <= w.end_mm < trail + cfg.margin_mm + cfg.step_mm
        assert np.allclose(np.diff(w.travel_mm), cfg.step_mm) and w.travel_mm[0] == 0
    # rendering places a true piece by the same mapping: scan = belt - (x0, y_line) at encoder e_w
    prof = RenderedProfiler([a], cfg)
    s = prof.spec_of(a, 100.0)
    assert s.center_xy_mm == pytest.approx((0.0 + 30.0, -40.0 + 100.0 - 12.0))
    assert s.angle_rad == a.orientation_rad and (s.length_mm, s.width_mm, s.height_mm) == (40.0, 20.0, 10.0)
    with pytest.raises(InputError, match="ids must be unique"):
        RenderedProfiler([a, a], cfg)
    assert isinstance(prof, PieceSensor)


def test_freezable_clock_stops_and_resumes():
    now = [10.0]
    clk = FreezableClock(lambda: now[0])
    assert clk() == 10.0
    with clk.frozen():
        now[0] = 15.0
        assert clk() == 10.0
        with clk.frozen():       # nested: counted once
            now[0] = 16.0
        assert clk() == 10.0
    assert clk() == 10.0 and clk.frozen_s == pytest.approx(6.0)
    now[0] = 17.0
    assert clk() == 11.0


def rect_piece(center_xy, L, W, H, theta, label, *, at_border=False):
    """A scan Piece (scan frame): a rectangle at ``center_xy`` with its long axis at ``theta``."""
    c, s = math.cos(theta), math.sin(theta)
    local = np.array([[-L / 2, -W / 2], [L / 2, -W / 2], [L / 2, W / 2], [-L / 2, W / 2]])
    corners = local @ np.array([[c, s], [-s, c]]) + np.asarray(center_xy)
    return Piece(np.array([*center_xy, H / 2]), theta, L, W, H, L * W, L * W * H, corners, label, at_border=at_border)


def scan_piece_of(spec, label):
    """The scan Piece a perfect scan would give for a PieceSpec."""
    t = spec.truth()
    return rect_piece(t["center_mm"][:2], t["length_mm"], t["width_mm"], t["height_mm"],
                      math.radians(t["orientation_deg"]), label)  # fmt: skip


def test_books_merged_spurious_outside_and_failed_scans(monkeypatch):
    """Every true piece is reported once, measured or as a ScanFailure with a reason; measurements
    on no true piece are 'extras' (reported as pieces, or failures when at_border). The scan is
    replaced by one that returns chosen pieces (no rendering)."""
    cfg = RenderedProfilerConfig.quick()
    a = piece(1, 0.0, -40.0, 40.0, 20.0, 10.0, 0.0)          # x -20..20
    b = piece(2, 30.0, -40.0, 20.0, 16.0, 10.0, 0.0)         # x 20..40: touches a, same height
    far = piece(3, 400.0, -300.0, 30.0, 20.0, 10.0, 0.0)     # beyond the 172 mm view
    broken = piece(4, 0.0, -600.0, 30.0, 20.0, 10.0, 0.0)    # its scan raises EstimationError
    freeze = CountingFreeze()
    prof = RenderedProfiler([a, b, far, broken], cfg, seed=3, freeze=freeze)
    assert [w.ids for w in prof.windows] == [(1, 2), (3,), (4,)]
    y0 = prof.spec_of(a, prof.windows[0].start_mm).center_xy_mm[1]
    first = (rect_piece((10.0, y0), 60.0, 20.0, 10.0, 0.0, 1),                      # a and b as one
             rect_piece((-60.0, y0), 15.0, 10.0, 6.0, 0.0, 2),                      # spurious
             rect_piece((80.0, y0), 15.0, 10.0, 6.0, 0.0, 3, at_border=True))       # spurious, cut

    def fake_scan(frames, travel, *args, **kwargs):
        w = int(frames[0, 0, 0])  # the fake render writes the window's index
        if w == 2:
            raise EstimationError("no laser line found in any of the frames")
        return type("Result", (), {"pieces": first if w == 0 else ()})()

    monkeypatch.setattr(RenderedProfiler, "render_window", lambda self, w: np.full((w.frames, 1, 1), w.index, np.uint8))
    monkeypatch.setattr("laserkit.scan.pipeline.scan_pieces", fake_scan)
    r = prof.poll(1e5)
    assert prof.remaining == 0 and sorted(prof.reported) == [1, 2, 3, 4] and freeze.entered == 3
    assert not prof.poll(2e5)                                                    # each reported once
    refs = {p.ref: p for p in r.pieces}
    fails = {f.ref: f for f in r.failures}
    assert set(refs) == {"sim-1@scan0.1", "extra@scan0.2"}
    assert set(fails) == {"sim-2@scan0", "sim-3@scan1", "sim-4@scan2", "extra@scan0.3"}
    m = refs["sim-1@scan0.1"]
    assert m.length_mm == pytest.approx(60.0) and m.encoder_mm == prof.windows[0].start_mm  # the pair's size
    assert np.allclose(m.center_at(0.0)[:2], [10.0, -40.0])                    # back in the cell frame
    assert fails["sim-2@scan0"].reason == "not measured on its own: merged with a neighbour in the scan"
    assert fails["sim-3@scan1"].reason == "outside the profiler's view (across the belt)"
    assert fails["sim-4@scan2"].reason.startswith("scan failed: no laser line")
    assert "at_border" in fails["extra@scan0.3"].reason
    assert all(f.center_mm is not None for f in r.failures)                     # a rough position for each
    assert prof.extras == 2 and prof.expected_reports() == 4 + 2
    assert accuracy_summary(prof.records)["n"] == 1 and accuracy_summary([]) == {"n": 0}


def test_a_window_that_cannot_be_scanned_reports_its_pieces_as_failures(monkeypatch):
    a, b = piece(1, 0.0, -40.0, 40.0, 20.0, 10.0, 0.0), piece(2, 0.0, -300.0, 40.0, 20.0, 10.0, 0.0)
    prof = RenderedProfiler([a, b], RenderedProfilerConfig.quick())

    def broken(self, w):
        if w.index == 0:
            raise InputError("frames: expected frames of 320x240 px")
        return np.zeros((w.frames, 1, 1), np.uint8)

    monkeypatch.setattr(RenderedProfiler, "render_window", broken)
    monkeypatch.setattr("laserkit.scan.pipeline.scan_pieces", lambda *a, **k: type("R", (), {"pieces": ()})())
    r = prof.poll(1e4)
    assert [f.ref for f in r.failures] == ["sim-1@scan0", "sim-2@scan1"] and r.pieces == ()
    assert r.failures[0].reason == "scan failed: frames: expected frames of 320x240 px"
    assert prof.reported == [1, 2] and len(prof.records) == 2 and prof.remaining == 0


# ------------------------------------------------------------------------------ rendered
def test_a_rendered_piece_comes_back_at_its_pose_in_the_cell_frame():
    """Cell frame -> scan frame -> rendered frames -> scan_pieces -> cell frame, with the profiler
    off the belt's centre line and the laser line off y = 0: the piece comes back where it is."""
    cfg = RenderedProfilerConfig.quick(profiler_x_mm=20.0, laser_y_mm=15.0)
    p = piece(7, 35.0, -60.0, 60.0, 25.0, 18.0, 0.5)
    freeze = CountingFreeze()
    prof = RenderedProfiler([p], cfg, seed=1, freeze=freeze)
    (w,) = prof.windows
    hy = p.half_extent_y_mm()
    # frame 0: the leading edge is margin_mm (to the encoder count) before the line
    assert prof.spec_of(p, w.start_mm).corners_xy()[:, 1].max() == pytest.approx(-cfg.margin_mm, abs=0.1)
    # not reported (nor rendered) before the belt is report_lag_mm past the last frame
    due = w.end_mm + cfg.report_lag_mm
    assert due >= 15.0 + 60.0 + hy + cfg.margin_mm + cfg.report_lag_mm  # trailing edge past the line + lag
    early = prof.poll(due - 0.1)
    assert not early and prof.stats.frames == 0 and freeze.entered == 0
    r = prof.poll(due)
    assert freeze.entered == 1 and prof.stats.frames == w.frames and not r.failures
    (m,) = r.pieces
    assert isinstance(m, MeasuredPiece) and m.ref.startswith("sim-7@scan0.")
    assert m.encoder_mm == w.start_mm
    truth_then = p.center_at(m.encoder_mm)
    assert np.hypot(*(m.center_mm[:2] - truth_then[:2])) < TOL["center_err_mm"]
    later = m.encoder_mm + 700.0                                 # in the pick window: the cell's prediction
    assert np.hypot(*(m.center_at(later)[:2] - p.center_at(later)[:2])) < TOL["center_err_mm"]
    assert m.center_mm[2] == pytest.approx(m.height_mm / 2)
    assert abs(math.degrees(m.orientation_rad - p.orientation_rad)) < TOL["orientation_err_deg"]
    assert abs(m.length_mm - 60.0) < TOL["length_err_mm"] and abs(m.width_mm - 25.0) < TOL["width_err_mm"]
    assert abs(m.height_mm - 18.0) < TOL["height_err_mm"]
    (rec,) = prof.records
    assert rec["outcome"] == "measured" and within_tolerances(rec), rec
    assert not prof.poll(due + 500.0) and prof.remaining == 0 and prof.reported == [7]


def test_pieces_that_cannot_be_measured_become_scan_failures():
    cfg = RenderedProfilerConfig.quick()
    flat = piece(1, 10.0, -40.0, 40.0, 22.0, 1.5, 0.3)    # 1.5 mm: below the scan's 2 mm piece height
    edge = piece(2, 70.0, -200.0, 50.0, 20.0, 15.0, 0.2)  # reaches beyond the side of the 172 mm view
    prof = RenderedProfiler([flat, edge], cfg, seed=2)
    r = prof.poll(1e4)
    assert r.pieces == () and len(r.failures) == 2 and sorted(prof.reported) == [1, 2]
    f1, f2 = sorted(r.failures, key=lambda f: f.ref)
    assert f1.ref == "sim-1@scan0" and f1.reason == "the scan found no piece where it passed"
    assert f1.center_mm is not None and np.allclose(f1.center_mm[:2], flat.center_at(f1.encoder_mm)[:2])
    assert f2.ref.startswith("sim-2@scan1.") and "at_border" in f2.reason
    assert np.hypot(*(f2.center_mm[:2] - edge.center_at(f2.encoder_mm)[:2])) < 20.0


def test_short_rendered_cell_run(tmp_path):
    """Three pieces, two of them touching (different heights), through the whole chain: every one
    placed or rejected with a reason, none lost, the measurements within the tolerances, and the
    robot's grasps where the true pieces were."""
    pieces = [piece(1, 10.0, -50.0, 60.0, 25.0, 18.0, 0.4),
              piece(2, -25.0, -250.0, 50.0, 24.0, 20.0, 0.0),   # x -50..0
              piece(3, 15.0, -250.0, 30.0, 20.0, 12.0, 0.0)]    # x 0..30: touches piece 2
    cfg = SimConfig(explicit_pieces=pieces, seed=4, time_scale=0.1, sensor="rendered",
                    rendered=RenderedProfilerConfig.quick())  # fmt: skip
    res = run_simulation(cfg, log_path=tmp_path / "ev.jsonl")
    d = assert_invariants(res)
    prof = res.sensor
    assert isinstance(prof, RenderedProfiler)
    # the touching pair was scanned in one window and segmented into its two pieces
    assert [w.ids for w in prof.windows] == [(1,), (2, 3)]
    recs = {r["id"]: r for r in prof.records}
    assert {k: r["outcome"] for k, r in recs.items()} == {1: "measured", 2: "measured", 3: "measured"}
    assert recs[2]["window"] == recs[3]["window"] == 1 and prof.extras == 0
    for r in recs.values():
        assert within_tolerances(r), r
    # the cell got them with the encoder at each window's frame 0
    intake = [r for r in res.records if r["kind"] == "intake"]
    assert sorted(truth_id(r["ref"]) for r in intake) == ["sim-1", "sim-2", "sim-3"]
    starts = {w.index: w.start_mm for w in prof.windows}
    for r in intake:
        assert r["encoder_mm"] == starts[int(r["ref"].split("@scan")[1].split(".")[0])]
    by_ref = {truth_id(o["ref"]): o for o in d["outcomes"]}
    for o in by_ref.values():
        assert placed_unless_disturbed(res, o), o
    assert d["truth"]["feasible"] == 3
    held = [e for e in res.world_events if e.get("result") == "held"]
    assert len(held) == d["placed"]
    if held:
        assert np.abs(np.array([e["offset_mm"] for e in held])).max() < (6.0 if not disturbed(res) else 10.0)
    # the world stood still while the profiler rendered: that time is not in the cell's time
    s = d["sensor"]
    assert s["kind"] == "rendered" and s["frames"] == sum(w.frames for w in prof.windows) and s["accuracy"]["n"] == 3
    assert d["frozen_s"] > 0 and d["cell_time_s"] * cfg.time_scale < d["duration_s"] - 0.5 * d["frozen_s"]


def test_an_extra_measurement_is_tried_and_the_run_waits_for_every_true_piece(monkeypatch):
    """A spurious segment in the first window: the cell tries it like a piece (nothing is there:
    'grip failed'), the run does not end before the last true piece has its outcome, nothing is
    lost. Rendering is replaced by a scan that returns the true pieces plus the spurious one."""
    pieces = [piece(1, 0.0, -40.0, 50.0, 22.0, 15.0, 0.2), piece(2, 10.0, -260.0, 40.0, 20.0, 15.0, -0.3)]
    cfg = SimConfig(explicit_pieces=pieces, seed=6, time_scale=0.1, sensor="rendered",
                    rendered=RenderedProfilerConfig.quick())  # fmt: skip

    def fake_scan_window(self, w):
        specs = [self.spec_of(self._truth[pid], w.start_mm) for pid in w.ids]
        measured = [scan_piece_of(s, k + 1) for k, s in enumerate(specs)]
        if w.index == 0:  # a 40 mm segment 60 mm beside the first piece, where nothing lies
            measured.append(rect_piece((-60.0, specs[0].center_xy_mm[1] - 10.0), 40.0, 20.0, 10.0, 0.3, 9))
        return self._book(w, measured, "the scan found no piece where it passed")

    monkeypatch.setattr(RenderedProfiler, "scan_window", fake_scan_window)
    res = run_simulation(cfg)
    d = res.to_dict()
    assert d["lost"] == 0 and d["placed_twice"] == 0 and d["moves_executed_twice"] == 0
    assert d["truth"]["wrong_piece"] == 0
    assert len(d["outcomes"]) == 3 and d["truth"]["extra_reports"] == 1
    (extra,) = d["truth"]["extra_outcomes"]
    assert extra["ref"] == "extra@scan0.9" and extra["outcome"] == "rejected"
    assert extra["reason"].startswith(("grip failed", *LOAD_REASONS)), extra
    true = [o for o in d["outcomes"] if o["ref"].startswith("sim-")]
    assert sorted(truth_id(o["ref"]) for o in true) == ["sim-1", "sim-2"]
    for o in true:
        assert placed_unless_disturbed(res, o), o
    assert d["sensor"]["extras"] == 1



def test_a_square_piece_measured_turned_by_90_deg_is_gripped(monkeypatch):
    """A square has no long axis: the scan may give either. The simulated jaws then close across
    the piece's width axis, at its width, and the piece is placed (before, 'grip failed')."""
    sq = piece(1, 20.0, -40.0, 30.0, 30.0, 15.0, 0.3)

    def turned_scan_window(self, w):
        s = self.spec_of(self._truth[1], w.start_mm)
        m = rect_piece(s.center_xy_mm, 30.0, 30.0, 15.0, wrap_orientation(0.3 + math.pi / 2), 1)
        return self._book(w, [m], "the scan found no piece where it passed")

    monkeypatch.setattr(RenderedProfiler, "scan_window", turned_scan_window)
    res = run_simulation(SimConfig(explicit_pieces=[sq], seed=7, time_scale=0.1, sensor="rendered",
                                   rendered=RenderedProfilerConfig.quick()))  # fmt: skip
    d = assert_invariants(res)
    (rec,) = res.sensor.records
    assert rec["square"] and abs(rec["orientation_err_deg"]) < 1e-6    # modulo 90 deg for a square
    assert placed_unless_disturbed(res, d["outcomes"][0]), d["outcomes"][0]
    held = [e for e in res.world_events if e.get("result", "").startswith("held")]
    if not disturbed(res):  # (a late arrival under load can also end 'grip failed')
        assert d["outcomes"][0]["outcome"] == "placed" and len(held) == 1, res.world_events
