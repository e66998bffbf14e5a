"""``laserkit cell``: JSON contract, exit codes, --faults parsing, hardware ports."""

import json
import re

import pytest

from laserkit.cli.main import main

DESIGN_KEYS = {"pieces", "placed", "rejected", "lost", "retries"}


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_cell_is_listed(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0 and "cell" in capsys.readouterr().out
    with pytest.raises(SystemExit) as exc:
        main(["cell", "--help"])
    assert exc.value.code == 0 and "--faults" in capsys.readouterr().out


def test_sim_json_contract(capsys, tmp_path):
    log, tl = tmp_path / "events.jsonl", tmp_path / "timeline.png"
    code, out, err = run(capsys, "cell", "--sim", "--pieces", "4", "--seed", "2", "--faults",
                         "drop=0.05,corrupt=0.05,nak=0.05,gripper_fail=0.1,disconnect_every=40",
                         "--log", str(log), "--timeline", str(tl), "--json")  # fmt: skip
    assert code == 0 and err == ""
    assert len(out.strip().splitlines()) == 1
    res = json.loads(out)
    assert DESIGN_KEYS <= set(res)
    assert {"outcomes", "duration_s", "moves_executed", "moves_executed_twice", "placed_twice", "truth"} <= set(res)
    assert res["pieces"] == 4 and res["lost"] == 0 and res["moves_executed_twice"] == 0
    assert res["placed"] + len(res["rejected"]) == 4
    assert all(set(r) == {"piece", "reason"} and r["reason"] for r in res["rejected"])
    assert isinstance(res["retries"], int)
    assert res["log"] == str(log) and log.is_file() and tl.is_file()
    kinds = {json.loads(line)["kind"] for line in log.read_text().splitlines()}
    assert {"start", "transition", "command", "phase", "intake", "outcome"} <= kinds


def test_sim_human_output(capsys):
    code, out, _ = run(capsys, "cell", "--sim", "--pieces", "2", "--seed", "7")
    assert code == 0 and "pieces 2: placed" in out and "lost 0" in out


@pytest.mark.parametrize(
    ("faults", "match"),
    [
        ("bogus=1", "unknown key 'bogus'"),
        ("drop=x", "cannot parse"),
        ("drop", "expected key=value"),
        ("gripper_fail=1.5", r"gripper_fail: probability must be in \[0, 1\]"),
        ("nak=-0.1", r"nak: probability must be in \[0, 1\]"),
        ("disconnect_every=2.5", "cannot parse"),
    ],
)
def test_bad_faults_are_exit_2_one_line(capsys, faults, match):
    code, out, err = run(capsys, "cell", "--sim", "--pieces", "1", "--faults", faults, "--json")
    assert code == 2 and out == ""
    assert len(err.strip().splitlines()) == 1
    assert re.search(match, err), err


@pytest.mark.parametrize(
    ("argv", "match"),
    [
        ([], "give --sim, or --robot-port and --gripper-port"),
        (["--sim", "--robot-port", "/dev/null"], "not both"),
        (["--sim", "--pieces", "-3"], "--pieces must be >= 0"),
        (["--sim", "--time-scale", "0"], "time_scale"),
        (["--sim", "--belt-speed", "0"], "--belt-speed must be > 0"),
        (["--robot-port", "/dev/ttyS0"], "needs both"),
        (["--robot-port", "/dev/a", "--gripper-port", "/dev/b", "--gripper-ids", "1,x"], "--gripper-ids"),
    ],
)
def test_usage_errors_are_exit_2(capsys, argv, match):
    code, out, err = run(capsys, "cell", *argv)
    assert code == 2 and out == "" and match in err
    assert len(err.strip().splitlines()) == 1


def test_absent_hardware_ports_are_exit_4(capsys, tmp_path):
    robot, gripper = str(tmp_path / "ttyS0"), str(tmp_path / "ttyUSB0")
    code, out, err = run(capsys, "cell", "--robot-port", robot, "--gripper-port", gripper, "--json")
    assert code == 4 and out == ""
    assert len(err.strip().splitlines()) == 1 and "DeviceError" in err and robot in err


def test_hardware_gripper_port_absent_is_exit_4(capsys, tmp_path):
    from laserkit.sim.abb_controller import EmulatedAbbController

    with EmulatedAbbController(time_scale=0.01) as ctrl:  # a robot that answers, no gripper
        code, out, err = run(capsys, "cell", "--robot-port", ctrl.port, "--gripper-port", str(tmp_path / "usb"))
    assert code == 4 and out == "" and "usb" in err and len(err.strip().splitlines()) == 1


def test_sensor_option(capsys):
    code, out, err = run(capsys, "cell", "--sim", "--pieces", "1", "--seed", "3", "--json")
    assert code == 0 and json.loads(out)["sensor"]["kind"] == "modelled"   # the default
    with pytest.raises(SystemExit) as exc:
        main(["cell", "--sim", "--sensor", "camera"])
    _, err = capsys.readouterr()
    assert exc.value.code == 2 and "--sensor" in err and len(err.strip().splitlines()) == 1
    with pytest.raises(SystemExit):
        main(["cell", "--help"])
    assert "--sensor" in capsys.readouterr().out


def test_sim_rendered_sensor_json(capsys):
    # the default rendered rig (640x480, 500 mm view, 0.7 mm step): one piece, ~120 frames. Limits:
    # about 1.5x the largest errors measured at this setting (docs/pickcell.md, 'The sensors')
    code, out, err = run(capsys, "cell", "--sim", "--sensor", "rendered", "--pieces", "1", "--json")
    assert code == 0 and err == ""
    res = json.loads(out)
    assert DESIGN_KEYS <= set(res) and res["pieces"] == 1 and res["lost"] == 0
    assert res["placed"] + len(res["rejected"]) == 1
    s = res["sensor"]
    assert s["kind"] == "rendered" and s["camera_px"] == [640, 480] and s["step_mm"] == 0.7
    assert s["frames"] > 0 and s["windows"] == 1 and res["frozen_s"] > 0
    assert s["measured"] + len(s["failures"]) == 1
    if s["measured"]:
        a = s["accuracy"]
        assert a["center_err_mm"]["max"] < 1.0 and a["length_err_mm"]["max"] < 2.0 and a["width_err_mm"]["max"] < 2.0
        assert a["orientation_err_deg"]["max"] < 1.0 and a["height_err_mm"]["max"] < 0.2
    assert res["outcomes"][0]["ref"].startswith("sim-1@scan0")
