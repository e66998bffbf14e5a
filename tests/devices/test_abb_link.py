"""The ABB link against the emulated controller over a real pseudo-terminal, and its framing."""

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from laserkit.devices.abb_link import (
    MAX_FRAME_BYTES,
    AbbCommandError,
    AbbLink,
    Frame,
    FrameError,
    FrameReader,
    LinkTiming,
    TargetPose,
    crc16,
    decode_frame,
    encode_frame,
)
from laserkit.devices.transport import open_serial
from laserkit.errors import DeviceError, DeviceTimeoutError, InputError, ProtocolError
from laserkit.geometry.pose import Pose
from laserkit.sim.abb_controller import EmulatedAbbController, FaultConfig, FaultRule, Irb140Motion

HYP = settings(max_examples=150, deadline=None, derandomize=True)
TS = 0.01  # wall seconds per robot second: a 1 s move takes 10 ms
TIMING = LinkTiming(ack_timeout_s=0.15, max_retries=4, max_move_s=30.0, done_margin_s=0.05, eta_scale=TS)
FAST = LinkTiming(ack_timeout_s=0.05, max_retries=6, max_move_s=30.0, done_margin_s=0.02, eta_scale=TS)

A = TargetPose(400.0, 100.0, 100.0, math.radians(30.0))
B = TargetPose(350.0, -150.0, 50.0, math.radians(-45.0))
C = TargetPose(500.0, 0.0, 200.0, 0.0)


@pytest.fixture
def ctrl():
    dev = EmulatedAbbController(time_scale=TS)
    with dev:
        yield dev
    assert dev.error is None


@pytest.fixture
def link(ctrl):
    with AbbLink(ctrl.port, timing=TIMING, session="5EED") as lk:
        yield lk


def executed_seqs(ctrl):
    return [m.seq for m in ctrl.executed()]


# ------------------------------------------------------------------------------ framing
def test_crc_check_value_and_frame_layout():
    assert crc16(b"123456789") == 0x29B1
    frame = encode_frame(["7", "PING"])
    assert frame == b"$7,PING*" + f"{crc16(b'7,PING'):04X}".encode() + b"\n"
    assert decode_frame(frame[:-1]) == Frame(7, "PING")
    assert Frame(7, "PING").encode() == frame


def test_encode_limits():
    with pytest.raises(InputError, match="only A-Z"):
        encode_frame(["1", "MOVE", "1,2"])
    with pytest.raises(InputError, match=f"limit is {MAX_FRAME_BYTES}"):
        encode_frame(["1", "PING", "x" * 80])
    longest = encode_frame(["99999", "MOVE", "L", "-9999.99", "-9999.99", "-9999.99", "-180.00", "5000.0"])
    assert len(longest) <= MAX_FRAME_BYTES


@pytest.mark.parametrize(
    ("raw", "reason"),
    [
        (b"no frame here", "FORMAT"),
        (b"$1,PING", "FORMAT"),
        (b"$1,PING*ZZZZ", "FORMAT"),
        (b"$1,PING*0000", "CRC"),
        (b"$" + b"1,PING," + b"x" * 80 + b"*0000", "LONG"),
        (encode_frame(["1", "ping"])[:-1], "FORMAT"),
        (encode_frame(["x", "PING"])[:-1], "FORMAT"),
    ],
)
def test_decode_errors(raw, reason):
    with pytest.raises(FrameError) as info:
        decode_frame(raw)
    assert info.value.reason == reason
    assert isinstance(info.value, ProtocolError)


def test_decode_skips_noise_and_cr():
    assert decode_frame(b"\x00\xffnoise$$" + encode_frame(["3", "ACK", "ABCD", "0.50"])[:-1] + b"\r") == Frame(
        3, "ACK", ("ABCD", "0.50")
    )


def test_frame_reader_partial_lines_and_overflow():
    r = FrameReader()
    f1, f2 = encode_frame(["1", "DONE"]), encode_frame(["2", "DONE"])
    assert r.feed(f1[:5]) == []
    assert r.feed(f1[5:] + f2[:3]) == [f1[:-1]]
    assert r.feed(f2[3:]) == [f2[:-1]]
    assert r.feed(b"x" * 1000) == [] and r.overflows == 1
    # a frame whose start was in the flood is kept when the flood is cut
    assert r.feed(b"y" * 400 + f1[:-1]) == [] and r.feed(b"\n")[-1].endswith(f1[:-1])
    with pytest.raises(InputError):
        FrameReader(max_line=10)


@HYP
@given(
    st.lists(st.tuples(st.integers(1, 99999), st.sampled_from(["ACK", "DONE", "ERR", "NAK"])), min_size=1, max_size=8),
    st.lists(st.binary(max_size=12), min_size=9, max_size=9),
    st.lists(st.integers(1, 40), min_size=1, max_size=30),
)
def test_reader_and_decoder_never_crash_and_keep_intact_frames(frames, garbage, cuts):
    """Garbage between frames and arbitrary chunking: no exception but FrameError, and every frame
    followed by a clean line end comes out intact."""
    stream = b""
    sent = []
    for (seq, verb), junk in zip(frames, garbage, strict=False):
        f = Frame(seq, verb, ("1.00",))
        sent.append(f)
        stream += junk.replace(b"\n", b"") + f.encode()
    stream += garbage[-1]
    r = FrameReader()
    got = []
    pos = 0
    for c in cuts * 20:
        if pos >= len(stream):
            break
        for ln in r.feed(stream[pos : pos + c]):
            try:
                got.append(decode_frame(ln))
            except FrameError:
                pass
        pos += c
    for ln in r.feed(stream[pos:]):
        try:
            got.append(decode_frame(ln))
        except FrameError:  # trailing garbage may form a line of its own
            pass
    assert got == sent


@st.composite
def garbled(draw):
    frame = bytearray(encode_frame(["12", "ACK", "ABCD", f"{draw(st.floats(0, 99)):.2f}"])[:-1])
    n = len(frame)
    kind = draw(st.sampled_from(["substitute", "swap", "truncate", "delete", "insert", "multi"]))
    if kind == "substitute":
        i = draw(st.integers(0, n - 1))
        frame[i] = draw(st.integers(0, 255).filter(lambda b: b != frame[i]))
    elif kind == "swap":
        i = draw(st.integers(0, n - 2))
        frame[i], frame[i + 1] = frame[i + 1], frame[i]
    elif kind == "truncate":
        frame = frame[: draw(st.integers(0, n - 1))]
    elif kind == "delete":
        del frame[draw(st.integers(0, n - 1))]
    elif kind == "insert":
        i = draw(st.integers(0, n))
        frame[i:i] = draw(st.binary(min_size=1, max_size=4))
    else:
        for _ in range(draw(st.integers(2, 5))):
            frame[draw(st.integers(0, n - 1))] = draw(st.integers(0, 255))
    return bytes(frame)


@HYP
@given(garbled())
def test_garbled_answers_are_rejected_or_unchanged(raw):
    original = decode_frame(encode_frame(["12", "ACK", "ABCD", "0.00"])[:-1])
    try:
        f = decode_frame(raw)
    except FrameError:
        return
    assert (f.seq, f.verb, f.args[0]) == (original.seq, original.verb, original.args[0])


# ------------------------------------------------------------------------------ values
def test_target_pose_validation_and_wire_format():
    t = TargetPose(1.0, -0.001, 2.5, math.radians(190.0))
    assert t.rz_deg == pytest.approx(-170.0)
    assert t.wire_fields() == ["1.00", "0.00", "2.50", "-170.00"]
    with pytest.raises(InputError, match="wire limit"):
        TargetPose(12000.0, 0.0, 0.0)
    with pytest.raises(InputError, match="not finite"):
        TargetPose(0.0, math.nan, 0.0)
    with pytest.raises(InputError, match="expected a number"):
        TargetPose("a", 0.0, 0.0)


def test_target_pose_round_trip_through_pose():
    p = B.to_pose()
    assert p.name == "base_from_tool"
    np.testing.assert_allclose(p.R[:, 2], [0, 0, -1], atol=1e-12)  # tool axis straight down
    np.testing.assert_allclose(p.R[:, 0], [math.cos(B.rz_rad), math.sin(B.rz_rad), 0], atol=1e-12)
    back = TargetPose.from_pose(p)
    assert back.rz_rad == pytest.approx(B.rz_rad) and back.position_mm == pytest.approx(B.position_mm)
    tilted = Pose.from_rotvec([0.2, 0, 0], [0, 0, 0], "base", "tool") @ Pose.from_rt(p.R, [0, 0, 0], "tool", "tool")
    with pytest.raises(InputError, match="tilted"):
        TargetPose.from_pose(tilted.renamed("base", "tool"))
    with pytest.raises(InputError, match="base_from_tool"):
        TargetPose.from_pose(p.renamed("cam", "tool"))


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [({"ack_timeout_s": 0}, "> 0"), ({"max_retries": -1}, ">= 0"), ({"eta_scale": math.nan}, "not finite")],
)
def test_timing_validation(kwargs, match):
    with pytest.raises(InputError, match=match):
        LinkTiming(**kwargs)


# ------------------------------------------------------------------------------ link against the emulator
def test_ping_status_and_session(ctrl, link):
    assert link.ping() >= 0.0
    assert ctrl.core.session == "5EED"
    s = link.status()
    assert s.position == ctrl.core.targets["HOME"] and s.last_move_seq == 0
    assert link.stats.commands == 3 and link.stats.retries == 0  # HELLO, PING, STATUS


def test_moves_report_done_with_model_durations(ctrl, link):
    model = Irb140Motion()
    start = ctrl.core.position
    results = [link.move_to(A, 500.0), link.move_to(B, 1200.0, linear=False), link.goto("PLACE", 2000.0)]
    place = ctrl.core.targets["PLACE"]
    expected = [model.duration_s(start, A, 500.0), model.duration_s(A, B, 1200.0), model.duration_s(B, place, 2000.0)]
    for r, want in zip(results, expected, strict=True):
        assert r.duration_s == pytest.approx(want, abs=1e-3)
        assert r.eta_s == pytest.approx(want, abs=5e-3)
        assert r.retries == 0 and r.elapsed_s > 0
    assert [r.command for r in results] == ["MOVE L", "MOVE J", "GOTO PLACE"]
    assert results[1].position.rz_deg == pytest.approx(-45.0)
    assert results[2].position == place
    log = ctrl.executed()
    assert [m.seq for m in log] == [r.seq for r in results]
    assert [m.command for m in log] == ["MOVE L", "MOVE J", "GOTO PLACE"]
    assert all(m.end_s <= n.start_s + 1e-9 for m, n in zip(log, log[1:], strict=False))  # one after the other
    assert link.status().last_move_seq == results[-1].seq


def test_bad_arguments_are_refused_before_sending(ctrl, link):
    link.ping()
    before = ctrl.stats.lines_in
    with pytest.raises(InputError, match="speed_mm_s"):
        link.move_to(A, 0.0)
    with pytest.raises(InputError, match="speed_mm_s"):
        link.move_to(A, math.nan)
    with pytest.raises(InputError, match="TargetPose"):
        link.move_to((400, 0, 100), 100.0)
    with pytest.raises(InputError, match="goto name"):
        link.goto("place", 100.0)
    assert ctrl.stats.lines_in == before


def test_unreachable_target_is_a_clear_error(ctrl, link):
    with pytest.raises(AbbCommandError, match="UNREACHABLE.*outside the robot's workspace") as info:
        link.move_to(TargetPose(900.0, 0.0, 100.0), 500.0)
    assert info.value.reason == "UNREACHABLE" and isinstance(info.value, DeviceError)
    with pytest.raises(AbbCommandError, match="NOTARGET"):
        link.goto("NOWHERE", 500.0)
    assert ctrl.executed() == [] and link.pending is None and link.stats.errors == 2
    r = link.move_to(A, 500.0)  # the link is still usable
    assert executed_seqs(ctrl) == [r.seq]


def test_lost_ack_and_done_are_retried_and_executed_once(ctrl, link):
    link.ping()
    ctrl.add_rule(FaultRule("out", "drop", "ACK"))
    ctrl.add_rule(FaultRule("out", "drop", "DONE"))
    r = link.move_to(A, 500.0)
    assert r.retries >= 1  # both answers of the first transmission were lost: asked again
    assert executed_seqs(ctrl) == [r.seq]
    assert ctrl.core.counts["duplicates"] >= 1
    r2 = link.move_to(B, 500.0)
    assert executed_seqs(ctrl) == [r.seq, r2.seq]


def test_lost_ack_during_a_long_move(ctrl, link):
    """The RAPID task reads nothing while it moves: the retransmission waits in its buffer, DONE
    comes first, then the duplicate is re-acknowledged and re-reported, never re-executed."""
    link.ping()
    ctrl.add_rule(FaultRule("out", "drop", "ACK"))
    r = link.move_to(A, 20.0)  # ~21 s of robot time = 0.21 s of wall time, longer than ack_timeout
    assert r.duration_s > 20.0 and r.retries >= 1 and r.eta_s is None
    assert executed_seqs(ctrl) == [r.seq]
    r2 = link.move_to(B, 500.0)  # the late re-ACK and re-DONE of r.seq are ignored
    assert executed_seqs(ctrl) == [r.seq, r2.seq]
    assert link.stats.stale_frames >= 2


def test_lost_done_is_asked_again_and_not_re_executed(ctrl, link):
    link.ping()
    ctrl.add_rule(FaultRule("out", "drop", "DONE"))
    r = link.move_to(A, 500.0)
    assert r.retries == 1 and r.eta_s is not None
    assert executed_seqs(ctrl) == [r.seq]
    assert ctrl.core.counts["duplicates"] == 1


def test_nak_and_corrupted_command_are_retransmitted(ctrl, link):
    link.ping()
    ctrl.add_rule(FaultRule("in", "nak", "MOVE"))
    r = link.move_to(A, 500.0)
    assert r.retries == 1 and link.stats.naks == 1
    ctrl.add_rule(FaultRule("in", "corrupt", "MOVE"))
    r2 = link.move_to(B, 500.0)
    assert r2.retries == 1 and link.stats.naks == 2 and ctrl.core.counts["naks"] == 2
    log = ctrl.executed()
    assert [m.seq for m in log] == [r.seq, r2.seq]
    assert log[1].target == TargetPose(350.0, -150.0, 50.0, math.radians(-45.0))  # exactly what was sent


def test_corrupted_and_delayed_answers(ctrl, link):
    link.ping()
    ctrl.add_rule(FaultRule("out", "corrupt", "DONE"))
    r = link.move_to(A, 500.0)
    assert link.stats.bad_frames == 1 and r.retries == 1
    ctrl.add_rule(FaultRule("out", "delay", "ACK", delay_s=0.5))  # arrives after DONE: reordered
    r2 = link.move_to(B, 500.0)
    link.ping()
    assert executed_seqs(ctrl) == [r.seq, r2.seq]


def test_repeated_naks_give_up_with_protocol_error(ctrl, link):
    link.ping()
    ctrl.add_rule(FaultRule("in", "nak", "PING", count=10))
    with pytest.raises(ProtocolError, match="NAK CRC after 4 retransmissions"):
        link.ping()
    ctrl.clear_rules()
    assert link.ping() >= 0


def test_timeout_is_bounded_and_resume_recovers(ctrl, link):
    link.ping()
    ctrl.disconnect()
    lost = ctrl.stats.lost_while_disconnected
    with pytest.raises(DeviceTimeoutError, match=r"no answer to PING .* 4 retransmissions"):
        link.ping()
    assert ctrl.stats.lost_while_disconnected - lost == TIMING.max_retries + 1
    assert link.pending is not None and link.stats.timeouts == 1
    ctrl.reconnect()
    assert link.resume() >= 0
    assert link.pending is None
    with pytest.raises(InputError, match="no command is pending"):
        link.resume()


def test_move_executed_but_all_answers_lost_then_resume(ctrl):
    timing = LinkTiming(ack_timeout_s=0.1, max_retries=2, max_move_s=30.0, done_margin_s=0.02, eta_scale=TS)
    with AbbLink(ctrl.port, timing=timing) as link:
        link.ping()
        for verb in ("ACK", "DONE"):
            ctrl.add_rule(FaultRule("out", "drop", verb, count=100))
        with pytest.raises(DeviceTimeoutError, match="MOVE L"):
            link.move_to(A, 500.0)
        assert link.pending.startswith("MOVE L")
        ctrl.clear_rules()
        r = link.resume()
        assert r.position == link.status().position
        assert executed_seqs(ctrl) == [r.seq]  # ran once, although sent 3 + 1 times


def test_disconnect_every_n_messages_recovers(ctrl):
    with EmulatedAbbController(time_scale=TS, faults=FaultConfig(disconnect_every=4, disconnect_s=5.0)) as dev:
        with AbbLink(dev.port, timing=TIMING) as link:
            targets = [A, B, C] * 3
            results = [link.move_to(t, 1500.0) for t in targets]
            assert dev.stats.disconnects >= 2 and link.stats.retries >= 2
            assert executed_seqs(dev) == [r.seq for r in results]
            assert [m.target for m in dev.executed()] == [r.position for r in results]
    assert dev.error is None


def run_cell_moves(link, targets):
    """What the cell does: move, and after a timeout or NAK storm ask again with resume()."""
    results = []
    for t in targets:
        try:
            results.append(link.move_to(t, 1500.0))
        except (DeviceTimeoutError, ProtocolError):
            for _ in range(5):
                try:
                    results.append(link.resume())
                    break
                except (DeviceTimeoutError, ProtocolError):
                    continue
            else:
                raise
    return results


def test_random_faults_never_duplicate_or_garble_a_move():
    faults = FaultConfig(drop=0.1, corrupt=0.1, delay=0.1, delay_s=0.3, nak=0.05, seed=3)
    with EmulatedAbbController(time_scale=TS, faults=faults) as dev:
        with AbbLink(dev.port, timing=FAST) as link:
            targets = [TargetPose(300.0 + 20 * k, (-1) ** k * 100.0, 80.0 + 5 * k, 0.1 * k) for k in range(12)]
            results = run_cell_moves(link, targets)
            log = dev.executed()
            assert [m.seq for m in log] == [r.seq for r in results]  # each once, in order
            wire = [[float(v) for v in t.wire_fields()] for t in targets]
            sent = [TargetPose(x, y, z, math.radians(rz)) for x, y, z, rz in wire]
            assert [m.target for m in log] == sent
            assert link.stats.retries > 0
            assert dev.stats.dropped_out + dev.stats.corrupted_out + dev.stats.corrupted_in > 0
    assert dev.error is None


def test_reconnect_keeps_the_session(ctrl):
    port = open_serial(ctrl.port, timeout_s=0.02)
    reopened = []

    def reopen():
        p = open_serial(ctrl.port, timeout_s=0.02)
        reopened.append(p)
        return p

    with AbbLink(port, timing=TIMING, reopen=reopen) as link:
        r1 = link.move_to(A, 500.0)
        assert link.reconnect() is True  # the controller still knows this session
        port.close()  # not the link's port any more: nothing happens
        r2 = link.move_to(B, 500.0)
        reopened[-1].close()  # the port dies under the link: it reopens and resends
        r3 = link.move_to(C, 500.0)
        assert link.stats.reconnects == 2 and len(reopened) == 2
        assert executed_seqs(ctrl) == [r1.seq, r2.seq, r3.seq]


def test_port_failure_without_reopen_is_a_device_error(ctrl):
    port = open_serial(ctrl.port, timeout_s=0.02)
    link = AbbLink(port, timing=TIMING)
    link.ping()
    port.close()
    with pytest.raises(DeviceError, match="serial port failed during PING"):
        link.ping()
    with pytest.raises(DeviceError, match="without reopen"):
        link.reconnect()
    link.close()
    with pytest.raises(DeviceError, match="closed"):
        link.ping()


def test_a_talking_loopback_is_a_protocol_error():
    """On loop:// the link hears its own HELLO: a valid frame that no controller would send."""
    with AbbLink("loop://", timing=TIMING) as link:
        with pytest.raises(ProtocolError, match="unexpected HELLO"):
            link.ping()


def test_missing_port_is_a_device_error():
    with pytest.raises(DeviceError, match="/dev/nonexistent-abb"):
        AbbLink("/dev/nonexistent-abb")
