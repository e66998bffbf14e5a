"""``laserkit track``: the simulated run's JSON contract, failures counted, hardware errors (exit 4)."""

from __future__ import annotations

import json

import pytest

from laserkit.apps.track import save_hand_eye
from laserkit.apps.track_sim import TRUE_TOOL_FROM_CAM, track_rig
from laserkit.camera.stereo import save_stereo
from laserkit.cli.main import main
from laserkit.robot.arm import published_arm, save_arm


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_track_is_listed(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["track", "--help"])
    assert exc.value.code == 0 and "--sim" in capsys.readouterr().out


def test_track_sim_json(capsys, tmp_path):
    code, out, err = run(capsys, "track", "--sim", "--steps", "3", "--seed", "4", "--distance-mm", "900",
                         "--hand-eye-mode", "true", "--dropout", "1", "--images", tmp_path, "--save-images", "1",
                         "--json")
    assert code == 0, err
    assert len(out.strip().splitlines()) == 1
    res = json.loads(out)
    assert res["steps"] == 3 and len(res["records"]) == 3
    assert set(res["hit_error_mm"]) >= {"median", "max", "n"}
    assert res["hit_error_mm"]["n"] == 2 and res["hit_error_mm"]["median"] < 3.0
    assert res["detection_failures"] == 1 and res["unreachable"] == 0 and res["aimed"] == 2
    assert res["failures"][0]["step"] == 1 and res["failures"][0]["status"] == "no_dot"
    assert res["distance_mm"] == 900 and res["hand_eye"]["mode"] == "true"
    assert (tmp_path / "step000_left.png").is_file() and (tmp_path / "step000_right.png").is_file()
    rec = res["records"][0]
    assert {"step", "status", "joints_image_deg", "joints_goal_deg", "joints_after_deg", "point_cam_mm",
            "point_base_mm", "hit_error_mm", "target_world_mm"} <= set(rec)


def test_track_sim_human(capsys):
    code, out, _ = run(capsys, "track", "--sim", "--steps", "1", "--hand-eye-mode", "measured")
    assert code == 0 and "hit error on the board" in out and "hand-eye measured" in out


def test_track_bad_input_exit_2(capsys):
    code, _, err = run(capsys, "track", "--sim", "--steps", "0")
    assert code == 2 and "--steps" in err
    code, _, err = run(capsys, "track")
    assert code == 2 and "needs --port, --left, --right, --stereo, --hand-eye" in err
    with pytest.raises(SystemExit) as exc:
        main(["track", "--sim", "--lighting", "disco"])
    assert exc.value.code == 2


def test_track_hardware_absent_exit_4(capsys, tmp_path):
    stereo = save_stereo(track_rig(), tmp_path / "stereo.yaml")
    arm = save_arm(published_arm(), tmp_path / "arm.yaml")
    he = save_hand_eye(TRUE_TOOL_FROM_CAM, tmp_path / "tool_from_cam.yaml")
    code, out, err = run(capsys, "track", "--port", tmp_path / "ttyUSB9", "--left", "0", "--right", "1",
                         "--stereo", stereo, "--arm", arm, "--hand-eye", he, "--json")
    assert code == 4 and out == ""
    assert len(err.strip().splitlines()) == 1 and "ttyUSB9" in err
    # Bad files are input errors before any device is touched.
    code, _, err = run(capsys, "track", "--port", tmp_path / "ttyUSB9", "--left", "0", "--right", "1",
                       "--stereo", stereo, "--hand-eye", tmp_path / "none.yaml")
    assert code == 2 and "none.yaml" in err
