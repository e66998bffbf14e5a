"""The emulated ABB controller: the RAPID logic (ControllerCore) with explicit time, and the pty
device with ReadStr chunking and seeded faults."""

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from laserkit.devices.abb_link import TargetPose, crc16, encode_frame
from laserkit.devices.transport import open_serial
from laserkit.errors import InputError
from laserkit.sim.abb_controller import (
    ControllerCore,
    EmulatedAbbController,
    FaultConfig,
    FaultRule,
    Irb140Motion,
    Irb140Workspace,
    rapid_crc16_hex,
)

HYP = settings(max_examples=150, deadline=None, derandomize=True)


def line(*fields: str) -> bytes:
    """A frame as RAPID's ReadStr returns it: without the line feed."""
    return encode_frame(list(fields))[:-1]


def verbs(frames: list[bytes]) -> list[str]:
    return [f.split(b",")[1].split(b"*")[0].decode() for f in frames]


def session_core(**kw) -> ControllerCore:
    core = ControllerCore(**kw)
    out = core.receive(line("1", "HELLO", "C0FFEE"), 0.0)
    assert verbs(out) == ["ACK", "DONE"]
    return core


MOVE = ("MOVE", "L", "400.00", "100.00", "100.00", "30.00", "500.0")


# ------------------------------------------------------------------------------ checksum
def test_rapid_crc_check_value():
    assert rapid_crc16_hex("123456789") == "29B1"


@HYP
@given(st.text(alphabet=st.characters(min_codepoint=0, max_codepoint=255), max_size=79))
def test_rapid_style_crc_equals_binascii(text):
    """The byte-wise algorithm of LASERKIT.mod equals CRC-16/CCITT-FALSE (binascii.crc_hqx)."""
    assert rapid_crc16_hex(text) == f"{crc16(text.encode('latin-1')):04X}"


# ------------------------------------------------------------------------------ models
def test_motion_model_hand_computed():
    m = Irb140Motion()  # v_max 2500 mm/s, a 20000 mm/s^2, v_ori 500 deg/s, settle 0.05 s
    # cruise reached: 1000 mm at 500 mm/s -> 1000/500 + 500/20000 = 2.025 s
    assert m.translation_s(1000.0, 500.0) == pytest.approx(2.025)
    # triangle: 5 mm < v^2/a = 12.5 mm -> 2 sqrt(5 / 20000) = 0.031623 s
    assert m.translation_s(5.0, 500.0) == pytest.approx(2 * math.sqrt(5 / 20000))
    # the speed is clamped to the IRB 140's 2500 mm/s: 1000/2500 + 2500/20000 = 0.525 s
    assert m.translation_s(1000.0, 5000.0) == pytest.approx(0.525)
    a, b = TargetPose(400, 0, 100, 0.0), TargetPose(400, 0, 100, math.radians(90))
    assert m.duration_s(a, b, 500.0) == pytest.approx(90 / 500 + 0.05)  # pure rotation
    assert m.duration_s(a, a, 500.0) == pytest.approx(0.05)


def test_workspace_reach_of_810_mm():
    w = Irb140Workspace()  # tool 150 mm: the wrist centre is 215 mm above the TCP
    z_shoulder = 352.0 - 215.0  # TCP height with the wrist centre at shoulder height
    assert w.why_unreachable(809.9, 0.0, z_shoulder) is None
    assert "beyond" in w.why_unreachable(810.5, 0.0, z_shoulder)
    assert "beyond" in w.why_unreachable(0.0, -900.0, 100.0)
    assert "base column" in w.why_unreachable(50.0, 50.0, 300.0)
    assert "outside" in w.why_unreachable(400.0, 0.0, -400.0)
    assert w.why_unreachable(450.0, 0.0, 100.0) is None
    with pytest.raises(InputError, match="inconsistent"):
        Irb140Workspace(arm_min_mm=800.0)


# ------------------------------------------------------------------------------ protocol of the core
def test_no_session_before_hello():
    core = ControllerCore()
    assert core.receive(line("1", "PING"), 0.0) == [encode_frame(["1", "ERR", "NOSESSION"])]
    assert core.log == []


def test_hello_new_same_and_new_session_resets_memory():
    core = session_core()
    assert core.receive(line("2", "HELLO", "C0FFEE"), 0.0)[1] == encode_frame(["2", "DONE", "1", "SAME"])
    core.receive(line("3", *MOVE), 0.0)
    core.poll(10.0)
    assert core.receive(line("3", *MOVE), 10.0)  # duplicate: re-reported
    assert len(core.log) == 1
    # another PC (new session) starting again at seq 1 is not mistaken for duplicates
    assert core.receive(line("1", "HELLO", "BEEF"), 11.0)[1] == encode_frame(["1", "DONE", "1", "NEW"])
    core.receive(line("2", "PING"), 11.0)
    core.receive(line("3", *MOVE[:2], "300.00", "0.00", "100.00", "0.00", "500.0"), 11.0)
    assert [(m.session, m.seq) for m in core.log] == [("C0FFEE", 3), ("BEEF", 3)]


def test_move_ack_eta_done_and_duration():
    core = session_core()
    start = core.position
    target = TargetPose(400.0, 100.0, 100.0, math.radians(30.0))
    expected = Irb140Motion().duration_s(start, target, 500.0)
    out = core.receive(line("2", *MOVE), 1.0)
    crc = rapid_crc16_hex("2," + ",".join(MOVE))
    assert out == [encode_frame(["2", "ACK", crc, f"{expected:.2f}"])]
    assert core.busy(1.0 + expected - 1e-6)
    assert core.poll(1.0 + expected - 1e-6) == []
    done = core.poll(1.0 + expected)
    assert done == [encode_frame(["2", "DONE", f"{expected:.3f}", "400.00", "100.00", "100.00", "30.00"])]
    (m,) = core.log
    assert (m.seq, m.command, m.start_s, m.duration_s) == (2, "MOVE L", 1.0, pytest.approx(expected))
    assert core.receive(line("3", "STATUS"), 5.0)[1] == encode_frame(
        ["3", "DONE", "400.00", "100.00", "100.00", "30.00", "2"]
    )


def test_deaf_while_moving_then_answers_in_order():
    core = session_core()
    assert verbs(core.receive(line("2", *MOVE), 0.0)) == ["ACK"]
    assert core.receive(line("2", *MOVE), 0.1) == []  # retransmission while moving: waits in the buffer
    assert core.receive(line("3", "PING"), 0.2) == []
    out = core.poll(100.0)
    assert verbs(out) == ["DONE", "ACK", "DONE", "ACK", "DONE"]  # DONE 2, re-ACK/re-DONE 2, PING 3
    assert [int(f[1:].split(b",")[0]) for f in out] == [2, 2, 2, 3, 3]
    assert len(core.log) == 1 and core.counts["duplicates"] == 1


def test_duplicate_is_reported_not_executed_and_stale_ignored():
    core = session_core()
    first = core.receive(line("2", *MOVE), 0.0) + core.poll(10.0)
    again = core.receive(line("2", *MOVE), 11.0)
    assert again == first
    core.receive(line("3", "PING"), 12.0)
    assert core.receive(line("2", *MOVE), 13.0) == []  # older than the last: a late copy, ignored
    assert len(core.log) == 1
    assert core.counts["stale"] == 1


@pytest.mark.parametrize(
    ("raw", "reason"),
    [
        (b"garbage without a frame", b"FORMAT"),
        (b"$2,PING*12", b"FORMAT"),
        (b"$*ABCD", b"FORMAT"),
        (b"$2,PING*0000", b"CRC"),
        (line("x2", "PING"), b"FORMAT"),
        (line("0", "PING"), b"FORMAT"),
        (line("2"), b"FORMAT"),
    ],
)
def test_nak_on_bad_data(raw, reason):
    core = session_core()
    out = core.receive(raw, 0.0)
    assert out == [encode_frame(["0", "NAK", reason.decode()])]
    assert core.last_seq == 1


def test_garbage_before_the_frame_and_crlf_are_tolerated():
    core = session_core()
    out = core.receive(b"\x00\xff noise $$ " + line("2", "PING") + b"\r", 0.0)
    assert verbs(out) == ["ACK", "DONE"]
    assert core.receive(b"", 0.0) == [] and core.receive(b"\r", 0.0) == []  # blank lines are skipped


@pytest.mark.parametrize(
    ("fields", "reason"),
    [
        (("MOVE", "X", "400.00", "0.00", "100.00", "0.00", "500.0"), "BADARG"),
        (("MOVE", "L", "400.00", "0.00", "100.00", "0.00"), "BADARG"),
        (("MOVE", "L", "4e2", "0.00", "100.00", "0.00", "500.0"), "BADARG"),
        (("MOVE", "L", "400.00", "0.00", "100.00", "190.00", "500.0"), "BADARG"),
        (("MOVE", "L", "400.00", "0.00", "100.00", "0.00", "0.0"), "BADARG"),
        (("MOVE", "L", "900.00", "0.00", "100.00", "0.00", "500.0"), "UNREACHABLE"),
        (("GOTO", "NOWHERE", "500.0"), "NOTARGET"),
        (("GOTO", "PLACE"), "BADARG"),
        (("PING", "extra"), "BADARG"),
        (("FLY",), "UNKNOWN"),
    ],
)
def test_err_for_intact_but_invalid_commands(fields, reason):
    core = session_core()
    out = core.receive(line("2", *fields), 0.0)
    assert verbs(out) == ["ACK", "ERR"]
    assert out[1] == encode_frame(["2", "ERR", reason])
    assert core.log == []
    assert core.receive(line("2", *fields), 1.0) == out  # the refusal is remembered too


def test_goto_named_target():
    core = session_core()
    core.receive(line("2", "GOTO", "PLACE", "1000.0"), 0.0)
    core.poll(100.0)
    (m,) = core.log
    assert m.command == "GOTO PLACE" and m.target == core.targets["PLACE"]


# ------------------------------------------------------------------------------ properties
def _move_fields(x, y, z, rz, v):
    return ["MOVE", "L", f"{x:.2f}", f"{y:.2f}", f"{z:.2f}", f"{rz:.2f}", f"{v:.1f}"]


move_args = st.tuples(
    st.floats(200, 600), st.floats(-400, 400), st.floats(0, 300), st.floats(-179, 179), st.floats(10, 2000)
)


@st.composite
def mutated(draw):
    """A MOVE frame and a mutation of it: corruption, truncation, deletion, swap, insertion."""
    args = draw(move_args)
    frame = bytearray(encode_frame(["2", *_move_fields(*args)])[:-1])
    kind = draw(st.sampled_from(["substitute", "corrupt", "truncate", "delete", "swap", "insert"]))
    n = len(frame)
    if kind == "substitute":
        i = draw(st.integers(0, n - 1))
        frame[i] = draw(st.integers(0, 255).filter(lambda b: b != frame[i]))
    elif kind == "corrupt":
        for _ in range(draw(st.integers(2, 6))):
            frame[draw(st.integers(0, n - 1))] = draw(st.integers(0, 255))
    elif kind == "truncate":
        frame = frame[draw(st.integers(0, n - 1)) :] if draw(st.booleans()) else frame[: draw(st.integers(0, n - 1))]
    elif kind == "delete":
        del frame[draw(st.integers(0, n - 1))]
    elif kind == "swap":
        i = draw(st.integers(0, n - 2))
        frame[i], frame[i + 1] = frame[i + 1], frame[i]
    else:
        i = draw(st.integers(0, n))
        frame[i:i] = draw(st.binary(min_size=1, max_size=5))
    return args, bytes(frame)


@HYP
@given(mutated())
def test_garbled_commands_are_never_executed(case):
    """Whatever happens to a MOVE frame on the wire, the controller either rejects it or runs
    exactly the command that was sent (the CRC catches the garble)."""
    args, garbled = case
    core = session_core()
    out = []
    for piece in garbled.split(b"\n"):
        out += core.receive(piece, 0.0)
    out += core.poll(100.0)
    sent = TargetPose(*[float(f) for f in _move_fields(*args)[2:5]], math.radians(float(f"{args[3]:.2f}")))
    assert all(m.target == sent for m in core.log)
    assert len(core.log) <= 1
    assert all(v in ("ACK", "NAK", "DONE", "ERR") for v in verbs(out))


@HYP
@given(st.lists(st.integers(2, 8), min_size=1, max_size=25))
def test_reordered_and_repeated_commands_execute_at_most_once_in_order(order):
    """Frames of commands 2..8 arriving in any order, repeated: each runs at most once, and never
    after a newer one (a late copy of an old command is ignored)."""
    core = session_core()
    t = 0.0
    for seq in order:
        fields = _move_fields(300 + 10 * seq, 0.0, 100.0, 0.0, 1000.0)
        core.receive(line(str(seq), *fields), t)
        t += 10.0
        core.poll(t)
    seqs = [m.seq for m in core.log]
    assert seqs == sorted(set(seqs))
    assert seqs[0] == order[0]


# ------------------------------------------------------------------------------ faults config
def test_fault_spec_parsing():
    f = FaultConfig.from_spec("drop=0.1, corrupt=0.05,nak=0.02,disconnect_every=20,gripper_fail=0.3",
                              seed=7, ignore={"gripper_fail"})  # fmt: skip
    assert (f.drop, f.corrupt, f.nak, f.disconnect_every, f.seed) == (0.1, 0.05, 0.02, 20, 7)
    assert FaultConfig.from_spec("") == FaultConfig()
    assert FaultConfig.from_spec("seed=3", seed=7).seed == 3
    with pytest.raises(InputError, match="unknown key 'gripper_fail'"):
        FaultConfig.from_spec("gripper_fail=0.3")
    with pytest.raises(InputError, match="key=value"):
        FaultConfig.from_spec("drop")
    with pytest.raises(InputError, match="cannot parse"):
        FaultConfig.from_spec("disconnect_every=0.5")
    with pytest.raises(InputError, match=r"\[0, 1\]"):
        FaultConfig(drop=1.5)
    with pytest.raises(InputError, match="direction"):
        FaultRule("sideways", "drop")
    with pytest.raises(InputError, match="action"):
        FaultRule("out", "nak")


# ------------------------------------------------------------------------------ the pty device
class FakeClock:
    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def drive(ctrl: EmulatedAbbController, clock: FakeClock, frames: list[bytes]) -> bytes:
    """Feed frames to the device hooks directly (no thread) and return what it wrote."""
    port = open_serial(ctrl.port, timeout_s=0.05)
    try:
        for f in frames:
            ctrl.on_bytes(f)
            clock.t += 100.0
            ctrl.on_idle()
        out = b""
        while chunk := port.read(4096):
            out += chunk
        return out
    finally:
        port.close()
        ctrl.stop()


def traffic(n: int) -> list[bytes]:
    frames = [encode_frame(["1", "HELLO", "AB"])]
    for seq in range(2, n + 2):
        frames.append(encode_frame([str(seq), *_move_fields(300 + seq, 0.0, 100.0, 0.0, 800.0)]))
    return frames


def test_seeded_faults_are_reproducible():
    faults = FaultConfig(drop=0.2, corrupt=0.2, delay=0.2, delay_s=50.0, nak=0.2, seed=11)
    outs = []
    for _ in range(2):
        clock = FakeClock()
        ctrl = EmulatedAbbController(faults=faults, clock=clock)
        outs.append((drive(ctrl, clock, traffic(30)), ctrl.stats.as_dict(), [m.seq for m in ctrl.executed()]))
    assert outs[0] == outs[1]
    stats = outs[0][1]
    assert stats["dropped_in"] and stats["corrupted_out"] and stats["delayed_out"] and stats["spurious_naks"]
    clock = FakeClock()
    other = EmulatedAbbController(faults=FaultConfig(drop=0.2, corrupt=0.2, delay=0.2, nak=0.2, seed=12), clock=clock)
    assert drive(other, clock, traffic(30)) != outs[0][0]


def test_readstr_cuts_at_80_characters():
    clock = FakeClock()
    ctrl = EmulatedAbbController(clock=clock)
    out = drive(ctrl, clock, [traffic(0)[0], b"x" * 100 + b"\n"])
    # HELLO answered; 100 characters without '$' = an 80-character ReadStr and a 20-character one
    assert out.count(b"NAK,FORMAT") == 2
    assert ctrl.core.counts["lines"] == 3


def test_disconnect_every_n_lines():
    clock = FakeClock()
    ctrl = EmulatedAbbController(faults=FaultConfig(disconnect_every=3, disconnect_s=50.0), clock=clock)
    port = open_serial(ctrl.port, timeout_s=0.05)
    try:
        frames = traffic(4)
        for f in frames[:3]:
            ctrl.on_bytes(f)
            clock.t += 100.0 if f is not frames[2] else 0.0
            ctrl.on_idle()
        # the third line (seq 3) was executed, but the controller went silent before answering
        assert [m.seq for m in ctrl.executed()] == [2, 3]
        clock.t += 10.0
        ctrl.on_idle()
        assert ctrl.silent
        ctrl.on_bytes(frames[3])  # lost: nobody listens
        clock.t += 60.0
        ctrl.on_idle()
        assert not ctrl.silent
        ctrl.on_bytes(frames[2])  # the PC retries seq 3: re-reported, not re-run
        out = port.read(4096)
    finally:
        port.close()
        ctrl.stop()
    assert [m.seq for m in ctrl.executed()] == [2, 3]
    assert out.count(b"$3,DONE") == 1 and b"$4," not in out
    assert ctrl.stats.lost_while_disconnected >= 2
