"""``laserkit calibrate sheet``: JSON contract, the sheet file, exit codes."""

from __future__ import annotations

import json

import numpy as np
import pytest

from laserkit.camera import save_camera
from laserkit.cli.main import main
from laserkit.images import write_image
from laserkit.triangulation.sheet import load_sheet
from tests.triangulation.test_sheet import TRUE_PLANE


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    from tests.triangulation.test_sheet import render_board_images

    cam, imgs = render_board_images()
    d = tmp_path_factory.mktemp("sheet")
    paths = [write_image(d / f"laser{k}.png", im) for k, im in enumerate(imgs)]
    save_camera(cam, d / "cam.yaml")
    return d, paths


def test_calibrate_sheet_json_and_file(capsys, files):
    d, paths = files
    out_yaml = d / "sheet.yaml"
    code, out, err = run(capsys, "calibrate", "sheet", *paths, "--camera", d / "cam.yaml", "--board", "9x6",
                         "--square", "25", "-o", out_yaml, "--json")
    assert code == 0, err
    r = json.loads(out)
    assert {"plane", "rms_mm", "points", "images_used", "output", "normal_std_deg", "distance_std_mm",
            "images_rejected"} <= set(r)
    assert set(r["plane"]) == {"normal", "distance_mm"} and r["images_used"] >= 3
    got = load_sheet(out_yaml)
    assert np.degrees(got.angle_to(TRUE_PLANE)) < 0.1
    assert r["output"] == str(out_yaml)
    code, out, _ = run(capsys, "calibrate", "sheet", *paths, "--camera", d / "cam.yaml", "--board", "9x6",
                       "--square", "25", "-o", d / "s2.yaml")
    assert code == 0 and "RMS residual" in out


def test_calibrate_sheet_exit_codes(capsys, files):
    d, paths = files
    base = ["calibrate", "sheet", "--camera", d / "cam.yaml", "--board", "9x6", "--square", "25"]
    code, out, err = run(capsys, *base, paths[0], "-o", d / "x.yaml", "--json")
    assert code == 3 and out == "" and "at least 2" in err
    assert not (d / "x.yaml").exists()
    code, _, err = run(capsys, *base, d / "missing.png", paths[1], "-o", d / "x.yaml")
    assert code == 2 and "missing.png" in err
    code, _, err = run(capsys, *base, *paths, "-o", d / "x.txt")
    assert code == 2 and ".yaml" in err
    code, _, err = run(capsys, "calibrate", "sheet", *paths, "--camera", d / "nocam.yaml", "--board", "9x6",
                       "--square", "25", "-o", d / "x.yaml")
    assert code == 2 and "nocam.yaml" in err
