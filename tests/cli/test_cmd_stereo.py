"""``laserkit stereo locate|live``: JSON contract, accuracy against the renderer's truth, exit codes."""

from __future__ import annotations

import json

import cv2
import numpy as np
import pytest

from laserkit.apps.track_sim import TrackWorld
from laserkit.camera.stereo import save_stereo
from laserkit.cli.main import main
from laserkit.images import write_image
from laserkit.sim.renderer import render
from laserkit.sim.truth import beam_hits


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("stereo")
    w = TrackWorld(distance_mm=1100.0, lighting="office")
    left, right, sc = w.render_pair(np.zeros(3), w.on_board([-60.0, 40.0]), seed=5)
    blank = render(sc.replace(lasers=()), "left").image
    truth = next(h for h in beam_hits(sc, "left") if h.beam == "green").point_cam_mm
    return {
        "dir": d, "truth": truth, "frames": (left, right, blank),
        "stereo": save_stereo(w.rig, d / "stereo.yaml"),
        "left": write_image(d / "left.png", left), "right": write_image(d / "right.png", right),
        "blank": write_image(d / "blank.png", blank),
        "gray": write_image(d / "gray.png", cv2.cvtColor(left, cv2.COLOR_RGB2GRAY)),
    }


def test_stereo_is_listed(capsys):
    for argv in (["--help"], ["stereo", "--help"], ["stereo", "locate", "--help"], ["stereo", "live", "--help"]):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 0
    assert "stereo" in capsys.readouterr().out


@pytest.mark.parametrize("method", ["template", "hsv", "excess"])
def test_locate_json(capsys, files, method):
    code, out, err = run(capsys, "stereo", "locate", files["left"], files["right"], "--stereo", files["stereo"],
                         "--method", method, "--json")
    assert code == 0 and err == ""
    assert len(out.strip().splitlines()) == 1
    res = json.loads(out)
    assert {"point_mm", "left_px", "right_px", "reprojection_error_px"} <= set(res)
    assert {"std_mm", "covariance_mm2", "epipolar_distance_px", "range_mm", "left_sigma_px"} <= set(res)
    assert len(res["point_mm"]) == 3 and len(res["left_px"]) == 2
    err_mm = np.linalg.norm(np.array(res["point_mm"]) - files["truth"])
    assert err_mm < 4 * np.linalg.norm(res["std_mm"]) + 0.2
    assert res["reprojection_error_px"] < 0.5 and res["detection_method"] == method


def test_locate_human_output(capsys, files):
    code, out, _ = run(capsys, "stereo", "locate", files["left"], files["right"], "--stereo", files["stereo"])
    assert code == 0 and "point (left camera)" in out and "epipolar" in out


def test_locate_estimation_failures_exit_3(capsys, files):
    cases = [
        ((files["blank"], files["right"]), "in the right image only: none in the left"),
        ((files["left"], files["blank"]), "in the left image only"),
        ((files["blank"], files["blank"]), "no green dot in either image"),
        ((files["left"], files["left"]), "not the same dot"),
    ]
    for (a, b), msg in cases:
        code, out, err = run(capsys, "stereo", "locate", a, b, "--stereo", files["stereo"], "--json")
        assert code == 3 and out == "", msg
        assert len(err.strip().splitlines()) == 1 and msg in err
    code, _, err = run(capsys, "stereo", "locate", files["left"], files["right"], "--stereo", files["stereo"],
                       "--color", "red", "--json")
    assert code == 0  # the arm's red dot is there too (at the board centre)


def test_locate_bad_input_exit_2(capsys, files, tmp_path):
    bad = tmp_path / "bad.png"
    bad.write_bytes(b"not a png")
    (tmp_path / "s.yaml").write_text("left: {}\n")
    cases = [
        (("stereo", "locate", tmp_path / "none.png", files["right"], "--stereo", files["stereo"]), "not found"),
        (("stereo", "locate", bad, files["right"], "--stereo", files["stereo"]), "not a readable image"),
        (("stereo", "locate", files["gray"], files["right"], "--stereo", files["stereo"]), "grey image"),
        (("stereo", "locate", files["left"], files["right"], "--stereo", tmp_path / "s.yaml"), "missing key"),
        (("stereo", "locate", files["left"], files["right"], "--stereo", files["stereo"], "--electrons-per-dn",
          "x"), "--electrons-per-dn"),
    ]
    for argv, msg in cases:
        code, out, err = run(capsys, *argv)
        assert code == 2 and out == "" and msg in err and len(err.strip().splitlines()) == 1
    with pytest.raises(SystemExit) as exc:
        main(["stereo", "locate", str(files["left"])])
    assert exc.value.code == 2


def _video(path, frames):
    w = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"FFV1"), 10, (640, 480))
    if not w.isOpened():
        pytest.skip("OpenCV cannot write FFV1 video here")
    for f in frames:
        w.write(cv2.cvtColor(f, cv2.COLOR_RGB2BGR))
    w.release()
    return path


def test_live_from_video_files(capsys, files, tmp_path):
    left, right, blank = files["frames"]
    a = _video(tmp_path / "left.avi", [left, blank, left])
    b = _video(tmp_path / "right.avi", [right, right, right])
    code, out, err = run(capsys, "stereo", "live", "--left", a, "--right", b, "--stereo", files["stereo"], "--json")
    assert code == 0
    lines = [json.loads(x) for x in out.strip().splitlines()]
    assert [x["frame"] for x in lines] == [0, 1, 2]
    assert [x["ok"] for x in lines] == [True, False, True]
    assert "none in the left" in lines[1]["reason"]
    assert np.linalg.norm(np.array(lines[0]["point_mm"]) - files["truth"]) < 2.0
    assert "3 pair(s), dot in 2" in err
    code, out, _ = run(capsys, "stereo", "live", "--left", a, "--right", b, "--stereo", files["stereo"],
                       "--frames", "1")
    assert code == 0 and len(out.strip().splitlines()) == 1 and " mm" in out


def test_live_missing_sources(capsys, files, tmp_path):
    code, _, err = run(capsys, "stereo", "live", "--left", "63", "--right", "64", "--stereo", files["stereo"])
    assert code == 4 and "cannot open camera 63" in err
    code, _, err = run(capsys, "stereo", "live", "--left", tmp_path / "x.avi", "--right", "1", "--stereo",
                       files["stereo"])
    assert code == 2 and "video file not found" in err
    code, _, err = run(capsys, "stereo", "live", "--left", "0", "--right", "1", "--stereo", files["stereo"],
                       "--frames", "0")
    assert code == 2 and "--frames" in err
