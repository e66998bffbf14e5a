"""``laserkit calibrate camera|stereo``: the JSON contract, exit codes, bad input and files."""

from __future__ import annotations

import json
import sys
import types

import numpy as np
import pytest
import yaml

from laserkit.camera import load_camera
from laserkit.camera.stereo import load_stereo
from laserkit.cli import cmd_calibrate
from laserkit.cli.main import main
from laserkit.images import write_image
from tests.camera.test_calibration import (
    charuco_pose,
    charuco_scene,
    rendered_pairs,
    stereo_truth,
    true_right_from_left,
)

N = 5


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("calib")
    lefts, rights = rendered_pairs()
    left = [write_image(d / f"left{k:02d}.png", lefts[k]) for k in range(N)]
    right = [write_image(d / f"right{k:02d}.png", rights[k]) for k in range(N)]
    blank = write_image(d / "blank.png", np.full((480, 640), 128, np.uint8))
    corrupt = d / "corrupt.png"
    corrupt.write_bytes(b"\x89PNG\r\n\x1a\n broken")
    return types.SimpleNamespace(dir=d, left=left, right=right, blank=blank, corrupt=corrupt)


def one_line(err: str) -> str:
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    return lines[0]


# ---------------------------------------------------------------------------------- camera
def test_camera_json_contract(files, tmp_path, capsys):
    out_yaml, fig = tmp_path / "cam.yaml", tmp_path / "residuals.png"
    code, out, err = run(capsys, "calibrate", "camera", *files.left, files.blank, "--board", "9x6", "--square", "25",
                         "-o", out_yaml, "--figure", fig, "--name", "left", "--json")
    assert code == 0, err
    assert len(out.strip().splitlines()) == 1
    res = json.loads(out)
    assert {"rms_px", "images_used", "images_rejected", "output"} <= set(res)
    assert res["images_used"] == N and res["output"] == str(out_yaml)
    assert res["images_rejected"] == [{"image": str(files.blank),
                                       "reason": "no chessboard with 9x6 inner corners found"}]
    assert 0 < res["rms_px"] < 0.1
    assert set(res["std"]) >= {"fx_px", "fy_px", "cx_px", "cy_px", "k1", "k2", "p1", "p2", "k3"}
    assert [e["image"] for e in res["per_image"]] == [str(f) for f in files.left]
    cam = load_camera(out_yaml)
    assert cam.name == "left" and cam.fx == pytest.approx(stereo_truth()[0].fx, rel=0.01)
    assert yaml.safe_load(out_yaml.read_text())["calibration"]["images_used"] == N
    assert fig.read_bytes()[:4] == b"\x89PNG"


def test_camera_human_output_and_glob(files, tmp_path, capsys):
    code, out, err = run(capsys, "calibrate", "camera", str(files.dir / "left0*.png"), "--board", "9x6",
                         "--square", "25", "-o", tmp_path / "cam.yaml")
    assert code == 0, err
    assert f"calibrated from {N} image(s)" in out and "RMS reprojection error" in out and "wrote" in out
    code, out, err = run(capsys, "calibrate", "camera", str(files.dir / "nothing*.png"), "--board", "9x6",
                         "--square", "25", "-o", tmp_path / "cam2.yaml")
    assert code == 2 and "no file matches" in one_line(err)


def test_too_few_usable_images_exit_3_and_no_file(files, tmp_path, capsys):
    target = tmp_path / "cam.yaml"
    target.write_text("previous\n")
    code, out, err = run(capsys, "calibrate", "camera", *files.left[:2], files.blank, "--board", "9x6",
                         "--square", "25", "-o", target, "--json")
    assert code == 3 and out == ""
    line = one_line(err)
    assert "CalibrationError" in line and "only 2 usable image(s)" in line and "blank.png: no chessboard" in line
    assert target.read_text() == "previous\n"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cam.yaml"]


def test_wrong_corner_count_exit_3_names_the_reason(files, tmp_path, capsys):
    code, out, err = run(capsys, "calibrate", "camera", files.left[0], "--board", "10x7", "--square", "25",
                         "-o", tmp_path / "cam.yaml")
    assert code == 3
    assert "wrong corner count: found a chessboard of 9x6 inner corners, expected 10x7" in one_line(err)
    assert not (tmp_path / "cam.yaml").exists()


def test_unreadable_image_exit_2_names_the_file(files, tmp_path, capsys):
    code, out, err = run(capsys, "calibrate", "camera", *files.left, files.corrupt, "--board", "9x6",
                         "--square", "25", "-o", tmp_path / "cam.yaml", "--json")
    assert code == 2 and out == ""
    assert f"{files.corrupt}: not a readable image" in one_line(err)
    code, out, err = run(capsys, "calibrate", "camera", files.dir / "missing.png", "--board", "9x6",
                         "--square", "25", "-o", tmp_path / "cam.yaml")
    assert code == 2 and "missing.png: image file not found" in one_line(err)
    assert not (tmp_path / "cam.yaml").exists()


@pytest.mark.parametrize("argv, match", [
    (["--board", "9-6", "--square", "25"], "--board: expected COLSxROWS"),
    (["--board", "9x6", "--square", "big"], "--square: expected a size in mm"),
    (["--charuco", "7x5", "--square", "30"], "--charuco needs --marker"),
    (["--board", "9x6", "--square", "25", "--marker", "20"], "apply to --charuco boards only"),
    (["--charuco", "7x5", "--square", "30", "--marker", "22", "--dictionary", "DICT_X"], "unknown ArUco dictionary"),
])
def test_bad_board_options_exit_2(files, tmp_path, capsys, argv, match):
    code, out, err = run(capsys, "calibrate", "camera", *files.left[:3], *argv, "-o", tmp_path / "cam.yaml")
    assert code == 2 and match in one_line(err)


def test_usage_errors_exit_2(files, tmp_path, capsys):
    for argv in (["calibrate"], ["calibrate", "camera", str(files.left[0]), "--board", "9x6", "-o", "c.yaml"],
                 ["calibrate", "camera", str(files.left[0]), "--board", "9x6", "--charuco", "5x7",
                  "--square", "25", "-o", "c.yaml"]):
        with pytest.raises(SystemExit) as exc:
            main(argv)
        assert exc.value.code == 2
        one_line(capsys.readouterr().err)
    code, out, err = run(capsys, "calibrate", "camera", *files.left[:3], "--board", "9x6", "--square", "25",
                         "-o", tmp_path / "cam.txt")
    assert code == 2 and "expected a .yaml file" in one_line(err)


def test_charuco_camera(tmp_path, capsys):
    from laserkit.camera import webcam_camera
    from laserkit.camera.boards import CharucoBoard
    from laserkit.sim import render

    cam, board = webcam_camera(), CharucoBoard(7, 5, 30.0, 22.0, "DICT_5X5_100")
    paths = []
    for k, (a, z) in enumerate([([0.35, -0.25, 0.1], 550), ([-0.4, 0.3, -0.1], 600), ([0.2, 0.45, 0.3], 650),
                                ([-0.3, -0.4, 0.0], 500)]):
        img = render(charuco_scene(board, charuco_pose(board, a, z), cam, seed=k)).image
        paths.append(write_image(tmp_path / f"ch{k}.png", img))
    code, out, err = run(capsys, "calibrate", "camera", *paths, "--charuco", "7x5", "--square", "30", "--marker", "22",
                         "-o", tmp_path / "cam.yaml", "--json")
    assert code == 0, err
    res = json.loads(out)
    assert res["images_used"] == 4 and res["board"]["type"] == "charuco"
    assert res["camera"]["fx_px"] == pytest.approx(cam.fx, rel=0.01)


# ---------------------------------------------------------------------------------- stereo
def test_stereo_json_contract(files, tmp_path, capsys):
    out_yaml, rect = tmp_path / "stereo.yaml", tmp_path / "rectified.png"
    code, out, err = run(capsys, "calibrate", "stereo", "--left", *files.left, "--right", *files.right,
                         "--board", "9x6", "--square", "25", "-o", out_yaml, "--rectified", rect, "--json")
    assert code == 0, err
    res = json.loads(out)
    assert {"rms_px", "baseline_mm", "pairs_used", "output"} <= set(res)
    assert res["pairs_used"] == N and res["output"] == str(out_yaml) and res["pairs_rejected"] == []
    truth = true_right_from_left()
    assert res["baseline_mm"] == pytest.approx(np.linalg.norm(truth.t_mm), abs=0.5)
    assert res["rms_px"] < 0.1 and res["epipolar_error_px"] < 0.1 and res["refine_intrinsics"] is True
    rig = load_stereo(out_yaml)
    np.testing.assert_allclose(rig.T_mm, res["T_mm"])
    assert rect.read_bytes()[:4] == b"\x89PNG"
    code, out, err = run(capsys, "calibrate", "stereo", "--left", *files.left, "--right", *files.right,
                         "--board", "9x6", "--square", "25", "-o", tmp_path / "s2.yaml", "--fix-intrinsics")
    assert code == 0 and "baseline" in out and "pair(s)" in out


def test_stereo_bad_input(files, tmp_path, capsys):
    code, out, err = run(capsys, "calibrate", "stereo", "--left", *files.left, "--right", *files.right[:3],
                         "--board", "9x6", "--square", "25", "-o", tmp_path / "s.yaml", "--json")
    assert code == 2 and "--left has 5 images, --right 3" in one_line(err)
    code, out, err = run(capsys, "calibrate", "stereo", "--left", *files.left[:2], files.blank,
                         "--right", *files.right[:3], "--board", "9x6", "--square", "25", "-o", tmp_path / "s.yaml")
    assert code == 3 and "left camera: only 2 usable image(s)" in one_line(err)
    code, out, err = run(capsys, "calibrate", "stereo", "--left", *files.left[:3], "--right", files.corrupt,
                         *files.right[1:3], "--board", "9x6", "--square", "25", "-o", tmp_path / "s.yaml")
    assert code == 2 and "corrupt.png: not a readable image" in one_line(err)
    assert not (tmp_path / "s.yaml").exists()


# ---------------------------------------------------------------------------------- extension point
def test_a_further_calibrate_subcommand_plugs_in(monkeypatch, capsys):
    """``laserkit calibrate sheet`` will live in its own module, listed in CALIBRATE_MODULES."""
    mod = types.ModuleType("laserkit_test_calibrate_sheet")

    def register(csub):
        p = csub.add_parser("sheet", help="laser-sheet calibration")
        p.add_argument("images", nargs="+")
        cmd_calibrate.add_board_arguments(p)
        p.add_argument("--json", action="store_true")
        p.set_defaults(func=lambda args: print(json.dumps({"board": cmd_calibrate.board_from_args(args).to_dict()}))
                       or 0)

    mod.register = register
    monkeypatch.setitem(sys.modules, mod.__name__, mod)
    monkeypatch.setattr(cmd_calibrate, "CALIBRATE_MODULES", (mod.__name__,))
    code, out, err = run(capsys, "calibrate", "sheet", "a.png", "--board", "11x7", "--square", "21.167", "--json")
    assert code == 0
    assert json.loads(out)["board"]["inner_corners"] == [11, 7]
