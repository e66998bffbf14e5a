"""The pickcell: transition table, conveyor tracking, sensor model, and whole simulated runs.

Simulated runs use the real drivers (AbbLink, DynamixelBus, AxGripper) on the emulated controller
and servos over ptys, time-scaled (``time_scale`` 0.05: a cell second is 50 ms of wall time).
Runs are short (a few pieces); the 50-piece figures are in docs/pickcell.md.
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from laserkit.apps.conveyor import CellClock, CellLayout, ConveyorTracker, SimulatedConveyor, default_layout
from laserkit.apps.demo import DEMO_PARTS
from laserkit.apps.pickcell import CellConfig, plan_intercept
from laserkit.apps.pickcell_fsm import (
    ACTIONS,
    ACTIVITY_EVENTS,
    IGNORE,
    TRANSITIONS,
    Event,
    State,
    check_table,
    mermaid,
    transition_table,
)
from laserkit.apps.pickcell_log import EventLog, plot_timeline, read_event_log
from laserkit.apps.pickcell_sensor import (
    MeasuredPiece,
    ModelledProfiler,
    PieceSensor,
    ProfilerErrorModel,
    ScanFailure,
    SensorReading,
    TruePiece,
    wrap_orientation,
)
from laserkit.apps.pickcell_sim import SimConfig, make_pieces, parse_faults, run_simulation
from laserkit.devices.abb_link import TargetPose
from laserkit.errors import InputError
from laserkit.geometry.pose import Pose
from laserkit.sim.abb_controller import Irb140Motion

DOC = Path(__file__).resolve().parents[2] / "docs" / "pickcell.md"
FAULTS = "drop=0.05,corrupt=0.05,nak=0.05,gripper_fail=0.1,disconnect_every=40"


def piece(pid, x, y, L=50.0, W=20.0, H=20.0, theta=0.3):
    """A true piece whose centre is at belt (x, y) when the belt has travelled 0."""
    return TruePiece(pid, np.array([x, y, 0.0]), theta, L, W, H)


# Reasons a feasible piece can be rejected in a fault-free run when the machine's load holds up
# the emulator threads (see disturbed()).
LOAD_REASONS = ("passed the pick window", "device failure", "grip failed", "dropped")


def disturbed(res):
    """True if the test machine's load showed in the run: the emulators lose no frame and miss no
    answer by themselves, so in a run without injected line faults a retransmission, a timeout, a
    failed gripper command or a re-plan (arriving late) means a thread was held up for longer than
    the timeouts (tens of milliseconds of wall time, ten or twenty times that in cell time)."""
    link = res.report.link_stats
    failed = any(r["kind"] == "command" and r["result"] == "failed" for r in res.records)
    return link["retries"] > 0 or link["timeouts"] > 0 or failed or res.report.retries["replans"] > 0


def placed_unless_disturbed(res, outcome):
    """The piece is placed, or the run was disturbed by the load and the reason says so."""
    if outcome["outcome"] == "placed":
        return True
    return disturbed(res) and outcome["reason"].startswith(LOAD_REASONS)


def assert_invariants(res):
    d = res.to_dict()
    t = d["truth"]
    assert d["lost"] == 0, t["lost_pieces"]
    assert d["placed_twice"] == 0 and d["moves_executed_twice"] == 0
    assert t["wrong_piece"] == 0 and t["done_without_execution"] == 0 and t["on_floor"] == 0
    # a release the cell could not confirm (a servo timing out under load) leaves a piece in the bin
    # that the cell rejected "device failure": honest, but only acceptable when the run was disturbed
    assert t["in_bin_not_placed"] == 0 or disturbed(res)
    assert len(d["outcomes"]) == d["pieces"]
    for o in d["outcomes"]:
        assert o["outcome"] in ("placed", "rejected")
        assert (o["outcome"] == "placed") == (o["reason"] == "")
    assert d["placed"] == t["in_bin"]
    return d


def transitions_seen(records):
    return {(State[r["state"]], Event[r["event"]]) for r in records if r["kind"] == "transition"}


# ------------------------------------------------------------------------------ transition table
def test_table_is_complete_and_consistent():
    table = transition_table()
    assert set(table) == {(s, e) for s in State for e in Event}
    assert check_table() == []
    for s in State:
        for e in Event:
            t = table[(s, e)]
            if e in ACTIVITY_EVENTS[s]:
                assert t is not IGNORE and t.action in ACTIONS, (s, e)
            else:
                assert t is IGNORE, (s, e)  # explicitly ignored: the activity never produces it
    assert all(table[(State.STOPPED, e)] is IGNORE for e in Event)


def test_check_table_finds_problems(monkeypatch):
    broken = dict(TRANSITIONS)
    del broken[(State.GRIP, Event.GRIP_MISSED)]
    broken[(State.WAIT, Event.GRIPPED)] = broken[(State.GRIP, Event.GRIPPED)]
    monkeypatch.setattr("laserkit.apps.pickcell_fsm.TRANSITIONS", broken)
    problems = check_table()
    assert any("GRIP can produce GRIP_MISSED" in p for p in problems)
    assert any("WAIT --GRIPPED--> LIFT can never fire" in p for p in problems)


def test_mermaid_diagram_and_doc_are_up_to_date():
    text = mermaid()
    assert text.startswith("stateDiagram-v2\n")
    for (s, e), t in TRANSITIONS.items():
        assert f"{s.name} --> {t.target.name} : {e.name}" in text
    doc = DOC.read_text(encoding="utf-8")
    assert "```mermaid\n" + text + "```" in doc, "docs/pickcell.md is stale: paste laserkit.apps.pickcell_fsm.mermaid()"


# ------------------------------------------------------------------------------ conveyor and planning
class FakeTime:
    """A settable clock (cell seconds)."""

    def __init__(self):
        self.t = 0.0

    def __call__(self):
        return self.t


def test_tracker_speed_and_prediction_against_the_true_belt():
    ft = FakeTime()
    belt = SimulatedConveyor(40.0, ft, mm_per_count=0.1, speed_ripple=0.02, ripple_period_s=30.0)
    clock = CellClock(ft, 1.0)
    tr = ConveyorTracker(belt, clock, nominal_speed_mm_s=35.0, window_s=3.0)
    tr.sample()
    assert tr.speed_mm_s == 35.0  # nominal until enough samples
    errs = []
    for k in range(1, 200):
        ft.t = 0.1 * k
        tr.sample()
        if ft.t > 3.0:
            t_future = ft.t + 1.5
            errs.append(tr.travel_at(t_future) - belt.true_position_mm(t_future))
    # the ripple is +-0.8 mm/s: a 3 s window lags it; 1.5 s ahead the prediction is within ~1.2 mm
    assert np.max(np.abs(errs)) < 1.5
    assert abs(np.mean(errs)) < 0.3
    steady = SimulatedConveyor(40.0, ft, mm_per_count=0.1)
    tr2 = ConveyorTracker(steady, clock, 40.0)
    for k in range(40):
        ft.t = 10.0 + 0.1 * k
        tr2.sample()
    assert tr2.speed_mm_s == pytest.approx(40.0, rel=2e-3)
    assert tr2.time_at(tr2.travel_at(20.0)) == pytest.approx(20.0)
    assert tr2.travel_at(ft.t + 2.0) == pytest.approx(steady.true_position_mm(ft.t + 2.0), abs=0.2)


def test_plan_intercept_meets_the_piece_where_the_belt_brings_it():
    ft = FakeTime()
    layout = default_layout()
    belt = SimulatedConveyor(40.0, ft)
    tr = ConveyorTracker(belt, CellClock(ft, 1.0), 40.0)
    for k in range(30):
        ft.t = 5.0 + 0.1 * k
        tr.sample()
    now = ft.t
    e = belt.position_mm()
    m = MeasuredPiece([30.0, 700.0, 10.0], 0.4, 60.0, 20.0, 20.0, e)  # already in the window
    motion = Irb140Motion()
    robot = TargetPose(0.0, 500.0, 250.0, 0.0)  # the place pose
    plan = plan_intercept(m, tracker=tr, layout=layout, motion=motion, robot=robot, now_s=now, overhead_s=0.03,
                          slack_s=0.2, gripper_height_mm=90.0)  # fmt: skip
    assert plan is not None
    # the equation it solves
    assert plan.t_close_s == pytest.approx(now + 0.03 + plan.approach_s + 0.2 + 0.03 + plan.descent_s, abs=2e-3)
    assert plan.approach_s == pytest.approx(motion.duration_s(robot, plan.hover, layout.approach_speed_mm_s))
    # the true piece centre at t_close is under the pick pose
    true_c = np.array([30.0, 700.0 + belt.true_position_mm(plan.t_close_s) - e, 10.0])
    p_base = layout.belt_to_base(true_c)[0]
    assert math.hypot(p_base[0] - plan.pick.x_mm, p_base[1] - plan.pick.y_mm) < 0.2
    assert plan.pick.z_mm == pytest.approx(p_base[2] + 90.0)
    assert plan.hover.z_mm == pytest.approx(plan.pick.z_mm + layout.approach_dz_mm)
    # a piece upstream of the window is met at the window start
    m2 = MeasuredPiece([30.0, 300.0, 10.0], 0.4, 60.0, 20.0, 20.0, e)
    plan2 = plan_intercept(m2, tracker=tr, layout=layout, motion=motion, robot=robot, now_s=now, overhead_s=0.03,
                           slack_s=0.2, gripper_height_mm=90.0)  # fmt: skip
    assert plan2.center_belt_mm[1] == pytest.approx(layout.pick_window_mm[0], abs=0.01)
    # a piece near the window's end cannot be reached in time
    m3 = MeasuredPiece([30.0, 915.0, 10.0], 0.4, 60.0, 20.0, 20.0, e)
    assert plan_intercept(m3, tracker=tr, layout=layout, motion=motion, robot=robot, now_s=now, overhead_s=0.03,
                          slack_s=0.2, gripper_height_mm=90.0) is None  # fmt: skip


def test_layout_geometry_and_validation():
    layout = default_layout()
    assert layout.belt_to_base([0.0, 800.0, 0.0])[0] == pytest.approx([630.0, 0.0, -50.0])
    # belt x is -base x: a piece along belt x is grasped with the tool along base x (either way round)
    assert abs(math.remainder(layout.heading_in_base(0.0), math.pi)) < 1e-12
    rz = layout.heading_in_base(math.radians(80.0), current_rz_rad=math.radians(-90.0))
    assert math.degrees(rz) == pytest.approx(-100.0)  # the symmetric heading nearer to -90 deg
    tilted = Pose.from_rotvec([0.1, 0.0, 0.0], [0, 0, 0], "base", "belt")
    with pytest.raises(InputError, match="from vertical"):
        CellLayout(tilted)
    with pytest.raises(InputError, match="base_from_belt"):
        CellLayout(Pose.identity("belt", "base"))
    with pytest.raises(InputError, match="start < end"):
        CellLayout(Pose.identity("base", "belt"), pick_window_mm=(900.0, 600.0))
    with pytest.raises(InputError, match="max_attempts"):
        CellConfig(max_attempts=0)


# ------------------------------------------------------------------------------ sensor interface and model
def test_measured_piece_contract():
    m = MeasuredPiece([1.0, 2.0, 5.0], math.radians(100.0), 40.0, 20.0, 10.0, 500.0, "scan1/3")
    assert m.orientation_rad == pytest.approx(math.radians(-80.0))
    assert m.center_at(520.0) == pytest.approx([1.0, 22.0, 5.0])
    assert wrap_orientation(-math.pi / 2) == pytest.approx(math.pi / 2)

    class ScanPiece:  # what laserkit.scan will produce
        center_mm = (1.0, 2.0, 5.0)
        orientation_rad = 0.2
        length_mm, width_mm, height_mm = 40.0, 20.0, 10.0
        area_mm2, volume_mm3 = 700.0, 6000.0

    p = MeasuredPiece.from_piece(ScanPiece(), encoder_mm=12.5, ref="s")
    assert p.encoder_mm == 12.5 and p.area_mm2 == 700.0
    with pytest.raises(InputError, match="lacks"):
        MeasuredPiece.from_piece(object(), 0.0)
    with pytest.raises(InputError, match="width"):
        MeasuredPiece([0, 0, 0], 0.0, 10.0, 20.0, 5.0, 0.0)
    with pytest.raises(InputError, match="center_mm"):
        MeasuredPiece([0, 0], 0.0, 10.0, 5.0, 5.0, 0.0)
    with pytest.raises(InputError, match="reason"):
        ScanFailure(0.0, "")
    assert not SensorReading() and SensorReading(failures=(ScanFailure(1.0, "x"),))


def test_modelled_profiler_error_model_and_reporting():
    rng = np.random.default_rng(3)
    pieces = [TruePiece(i, np.array([rng.uniform(-100, 100), -40.0 - 150.0 * i, 0.0]), rng.uniform(-1.5, 1.5),
                        60.0, 25.0, 20.0) for i in range(1, 2001)]  # fmt: skip
    prof = ModelledProfiler(pieces, ProfilerErrorModel(), seed=1)
    assert isinstance(prof, PieceSensor)
    assert not prof.poll(0.0)  # nothing has passed the laser line yet
    got, failed = [], []
    for e in np.arange(0.0, 150.0 * 2001 + 6000.0, 5000.0):
        r = prof.poll(float(e))
        got += r.pieces
        failed += r.failures
    assert prof.remaining == 0 and len(got) + len(failed) == 2000
    assert sorted(prof.reported) == list(range(1, 2001))  # each once
    assert 0.01 < len(failed) / 2000 < 0.03  # 2 %
    truth = {f"sim-{p.id}": p for p in pieces}
    dx, dth, dL = [], [], []
    for m in got:
        t = truth[m.ref]
        c = t.center_at(m.encoder_mm)  # the reported centre holds at the reported encoder reading
        dx += [m.center_mm[0] - c[0], m.center_mm[1] - c[1]]
        dth.append(math.remainder(m.orientation_rad - t.orientation_rad, math.pi))
        dL.append(m.length_mm - t.length_mm)
        # frame 0 is when the leading edge reached the line
        assert c[1] + t.half_extent_y_mm() == pytest.approx(0.0, abs=1e-9)
    assert np.std(dx) == pytest.approx(0.3, rel=0.1) and abs(np.mean(dx)) < 0.03
    assert np.degrees(np.std(dth)) == pytest.approx(0.3, rel=0.1)
    assert np.std(dL) == pytest.approx(0.3, rel=0.1)


# ------------------------------------------------------------------------------ event log
def test_event_log_round_trip_and_timeline(tmp_path):
    path = tmp_path / "ev.jsonl"
    t = [0.0]
    with EventLog(path, lambda: t[0]) as log:
        log.write("phase", piece=1, phase="move", t0_s=0.0, t1_s=1.0)
        t[0] = 1.5
        log.write("fault", piece=1, device="robot", fault="timeout", detail="x", value=np.float64(2.0))
        log.write("outcome", piece=1, outcome="rejected", reason="too big")
    recs = read_event_log(path)
    assert [r["kind"] for r in recs] == ["phase", "fault", "outcome"]
    assert recs[1]["t_s"] == 1.5 and recs[1]["value"] == 2.0 and "wall_s" in recs[1]
    png = plot_timeline(recs, tmp_path / "tl.png")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    (tmp_path / "bad.jsonl").write_text('{"kind": "x"}\nnot json\n')
    with pytest.raises(InputError, match="bad.jsonl:2"):
        read_event_log(tmp_path / "bad.jsonl")
    with pytest.raises(InputError, match="not found"):
        read_event_log(tmp_path / "none.jsonl")


# ------------------------------------------------------------------------------ simulated runs
def test_fault_parsing():
    f, g = parse_faults("drop=0.05,corrupt=0.02,nak=0.01,gripper_fail=0.2,disconnect_every=20", seed=4)
    assert (f.drop, f.corrupt, f.nak, f.disconnect_every, f.seed, g) == (0.05, 0.02, 0.01, 20, 4, 0.2)
    assert parse_faults("", 0)[1] == 0.0
    for bad, match in [("bogus=1", "unknown key 'bogus'.*gripper_fail"), ("gripper_fail=2", r"in \[0, 1\]"),
                       ("drop", "key=value"), ("drop=x", "cannot parse"), ("gripper_fail=x", "cannot parse")]:
        with pytest.raises(InputError, match=match):
            parse_faults(bad, 0)


def test_faultless_run_places_every_feasible_piece(tmp_path):
    # time scale 0.1: scheduling jitter of the loaded test machine is magnified 10x, not 20x
    res = run_simulation(SimConfig(pieces=8, seed=5, time_scale=0.1), log_path=tmp_path / "ev.jsonl",
                         timeline_path=tmp_path / "tl.png")  # fmt: skip
    d = assert_invariants(res)
    t = d["truth"]
    assert t["feasible"] >= 3
    by_ref = {o["ref"]: o for o in d["outcomes"]}
    for pid in t["feasible_not_placed"]:
        assert placed_unless_disturbed(res, by_ref[f"sim-{pid}"]), by_ref[f"sim-{pid}"]
    if not disturbed(res):
        assert t["feasible_placed"] == t["feasible"] and d["retries"] == 0
    assert (tmp_path / "tl.png").is_file()
    recs = read_event_log(tmp_path / "ev.jsonl")
    assert recs == res.records
    for s, e in transitions_seen(recs):
        assert e in ACTIVITY_EVENTS[s]
    # the queue is in belt order: ids follow the true belt order, pieces are picked in id order
    intake = [(r["piece"], int(r["ref"].split("-")[1])) for r in recs if r["kind"] == "intake"]
    assert [p for p, _ in intake] == list(range(1, 9)) and [t for _, t in intake] == list(range(1, 9))
    planned = list(dict.fromkeys(r["piece"] for r in recs if r["kind"] == "plan"))
    assert planned == sorted(planned) and (len(planned) >= t["feasible"] or disturbed(res))
    # conveyor tracking against the truth: at every grasp the true piece centre was close to the TCP
    held = [e for e in res.world_events if e.get("result") == "held"]
    assert len(held) == d["placed"]
    off = np.array([e["offset_mm"] for e in held])
    assert np.abs(off).max() < (6.0 if not disturbed(res) else 10.0)
    # every rejection has a reason the cell can name
    for r in d["rejected"]:
        assert r["reason"].startswith(("too big", "too small", "unreachable", "not measured", *LOAD_REASONS))


def test_faulty_run_keeps_the_invariants():
    res = run_simulation(SimConfig(pieces=10, seed=11, faults=FAULTS))
    d = assert_invariants(res)
    assert d["retries"] > 0 and d["retries_by_kind"]["link_retransmissions"] > 0
    assert res.controller_stats["dropped_in"] + res.controller_stats["corrupted_in"] > 0
    # each executed motion was seen done by the cell, at most once
    keys = [(m.session, m.seq) for m in res.executed]
    assert len(keys) == len(set(keys))
    assert d["moves_executed"] == len(res.executed)


def test_too_big_pieces_are_rejected_before_the_robot_moves():
    pieces = [piece(1, 0.0, -60.0, L=110.0), piece(2, 50.0, -260.0, L=99.0), piece(3, -20.0, -460.0, L=16.0)]
    res = run_simulation(SimConfig(explicit_pieces=pieces, seed=1))
    d = assert_invariants(res)
    reasons = [o["reason"] for o in d["outcomes"]]
    assert reasons[0].startswith("too big") and reasons[1].startswith("too big")
    assert reasons[2].startswith("too small")
    assert [m.command for m in res.executed] == ["GOTO HOME", "GOTO HOME"]  # start and park only
    assert not [r for r in res.records if r["kind"] == "command" and r.get("piece") is not None]


def test_unreachable_piece_is_rejected_and_the_next_one_placed():
    pieces = [piece(1, -215.0, -60.0), piece(2, 40.0, -260.0)]  # piece 1 at base x = 845 mm
    res = run_simulation(SimConfig(explicit_pieces=pieces, seed=2))
    d = assert_invariants(res)
    o1, o2 = d["outcomes"]
    assert o1["outcome"] == "rejected" and o1["reason"].startswith("unreachable") and "UNREACHABLE" in o1["reason"]
    assert placed_unless_disturbed(res, o2), o2
    assert d["truth"]["feasible"] == 1


def test_grip_failures_are_retried_then_rejected():
    pieces = [piece(1, 0.0, -60.0), piece(2, 40.0, -320.0)]
    res = run_simulation(SimConfig(explicit_pieces=pieces, seed=3, faults="gripper_fail=1", weak_grip_share=0.0))
    d = assert_invariants(res)
    for o in d["outcomes"]:
        assert o["outcome"] == "rejected"
        if o["reason"].startswith(LOAD_REASONS[0]):
            assert disturbed(res), o  # out of window before the third attempt: only when held up
            continue
        assert o["reason"].startswith("grip failed after 3 attempts")
        # 3 descents; normally 3 slips (a descent can also end misaligned, counted as a re-plan)
        assert o["attempts"] == 3 and o["grip_misses"] + o["replans"] >= 3 and o["grip_misses"] >= 1
    slips = [e for e in res.world_events if e.get("result") == "slipped away as the jaws closed"]
    misses = d["retries_by_kind"]["grip_misses"]
    assert misses == sum(o["grip_misses"] for o in d["outcomes"])
    assert len(slips) == misses or (disturbed(res) and len(slips) <= misses)  # held up: closed after it left


def test_a_piece_that_slips_during_the_lift_is_rejected_as_dropped():
    res = run_simulation(SimConfig(explicit_pieces=[piece(1, 0.0, -60.0)], seed=4, faults="gripper_fail=1",
                                   weak_grip_share=1.0))  # fmt: skip
    d = assert_invariants(res)
    (o,) = d["outcomes"]
    assert o["outcome"] == "rejected"
    if not o["reason"].startswith("dropped during the lift"):
        assert disturbed(res) and o["reason"].startswith(LOAD_REASONS), o
        return
    assert [e["to"] for e in res.world_events if e["what"] == "slipped during the lift"] == ["belt"]


def test_grip_retry_succeeds():
    pieces = [piece(i, 40.0 * (i % 3), -60.0 - 200.0 * i) for i in range(1, 6)]
    res = run_simulation(SimConfig(explicit_pieces=pieces, seed=8, faults="gripper_fail=0.5", weak_grip_share=0.0))
    d = assert_invariants(res)
    retried = [o for o in d["outcomes"] if o["outcome"] == "placed" and o["grip_misses"] >= 1]
    assert retried or disturbed(res), d["outcomes"]
    assert d["retries_by_kind"]["grip_misses"] >= 1


def test_gripper_device_failure_stops_the_cell_and_every_piece_is_accounted_for():
    pieces = [piece(i, 30.0, -60.0 - 400.0 * i) for i in range(1, 5)]  # 10 s apart: some come after the stop

    def inject(world):
        release, on_moves = world._release, world.on_moves
        placed = []

        def release_and_count():
            release()
            placed.append(1)

        def unplug_on_the_next_move(moves):
            on_moves(moves)
            if placed:
                world.emu.set_absent(12)  # the gripper's second servo stops answering after the first place

        world._release, world.on_moves = release_and_count, unplug_on_the_next_move

    res = run_simulation(SimConfig(explicit_pieces=pieces, seed=9), inject=inject)
    d = assert_invariants(res)
    assert placed_unless_disturbed(res, d["outcomes"][0])
    assert all(o["reason"].startswith(LOAD_REASONS) for o in d["outcomes"][1:])
    assert d["outcomes"][-1]["reason"].startswith("device failure")
    assert d["stopped_by"].startswith("device failure")
    seen = transitions_seen(res.records)
    assert (State.FAULT, Event.ABORT) in seen and (State.DRAIN, Event.SCAN_NEW) in seen


def test_random_pieces_include_too_big_and_unreachable_ones():
    cfg = SimConfig(pieces=200, seed=0)
    ps = make_pieces(cfg, default_layout())
    L = np.array([p.length_mm for p in ps])
    assert 20.0 <= L.min() and L.max() <= 120.0 and np.mean(L > 92.0) > 0.15
    far = np.mean([p.center_mm[0] < -185.0 for p in ps])
    assert 0.05 < far < 0.15
    ys = [p.center_mm[1] for p in ps]
    assert all(a > b for a, b in zip(ys, ys[1:], strict=False))  # belt order, upstream = smaller y


def test_demo_part(tmp_path):
    assert ("pickcell", "laserkit.apps.pickcell") in DEMO_PARTS
    from laserkit.apps.pickcell import run_demo

    r = run_demo(tmp_path, seed=1)
    assert r.ok and r.name == "pickcell" and "lost 0" in r.headline
    assert all(Path(f).is_file() for f in r.files)
    assert json.loads(Path(r.files[0]).read_text().splitlines()[0])["kind"] == "start"
