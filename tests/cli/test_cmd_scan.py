"""``laserkit scan DIR``: JSON contract, files written, exit codes."""

from __future__ import annotations

import json

import pytest

from laserkit.cli.main import main
from laserkit.scan.cloud import read_ply
from tests.scan._scans import copy_scan, small_scan


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_scan_json_contract_and_files(capsys, tmp_path):
    folder, truth = small_scan()
    ply, fig, cfig = tmp_path / "c.ply", tmp_path / "map.png", tmp_path / "cloud.png"
    code, out, err = run(capsys, "scan", folder, "--json", "--ply", ply, "--figure", fig, "--cloud-figure", cfig)
    assert code == 0, err
    r = json.loads(out)
    assert {"pieces", "frames", "points", "skipped_frames", "method", "heightmap"} <= set(r)
    assert len(r["pieces"]) == 3 and r["frames"] == truth["frames"] and r["skipped_frames"] == []
    for p in r["pieces"]:
        assert {"center_mm", "orientation_deg", "length_mm", "width_mm", "height_mm", "area_mm2",
                "volume_mm3"} <= set(p)
        assert p["length_mm"] >= p["width_mm"] and -90 < p["orientation_deg"] <= 90
        assert len(p["center_mm"]) == 3
    assert len(read_ply(ply)) == r["points"]
    assert fig.read_bytes()[:4] == b"\x89PNG" and cfig.read_bytes()[:4] == b"\x89PNG"
    code, out, _ = run(capsys, "scan", folder, "--json", "--method", "paper")
    assert code == 0 and json.loads(out)["method"] == "paper"
    code, out, _ = run(capsys, "scan", folder)
    assert code == 0 and "3 piece(s)" in out


def test_scan_reports_skipped_frames(capsys, tmp_path):
    folder = copy_scan(tmp_path / "s")
    (folder / "frame_0003.png").write_bytes(b"garbage")
    code, out, _ = run(capsys, "scan", folder, "--json")
    assert code == 0
    sk = json.loads(out)["skipped_frames"]
    assert len(sk) == 1 and sk[0]["frame"].endswith("frame_0003.png") and sk[0]["reason"]


@pytest.mark.parametrize("edit, code_expected, match", [
    (lambda f: (f / "scan.yaml").write_text((f / "scan.yaml").read_text().replace("step_mm", "stepmm")), 2,
     "unknown key"),
    (lambda f: (f / "sheet.yaml").write_text("normal: [0, 0, -1]\ndistance_mm: 100\n"), 2,
     "does not cross the camera's view"),
    (lambda f: [p.write_bytes(b"x") for p in f.glob("frame_*.png")], 3, "none of the"),
])
def test_scan_exit_codes(capsys, tmp_path, edit, code_expected, match):
    folder = copy_scan(tmp_path / "s")
    edit(folder)
    code, out, err = run(capsys, "scan", folder, "--json")
    assert code == code_expected and out == ""
    assert match in err and len(err.strip().splitlines()) == 1


def test_scan_bad_arguments(capsys, tmp_path):
    code, _, err = run(capsys, "scan", tmp_path / "missing", "--json")
    assert code == 2 and "not found" in err
    code, _, err = run(capsys, "scan", small_scan()[0], "--ply", tmp_path / "c.txt")
    assert code == 2 and ".ply" in err
