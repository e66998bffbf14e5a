"""The scan pipeline on a small rendered scan: pieces against the truth, skipped frames, errors."""

import json

import numpy as np
import pytest

from laserkit.errors import EstimationError, InputError
from laserkit.images import read_image, write_image
from laserkit.scan.manifest import load_manifest
from laserkit.scan.pipeline import scan_folder, scan_pieces
from tests.scan._scans import copy_scan, small_scan


def matched(res, truth):
    out = []
    for t in truth["pieces"]:
        d = [np.linalg.norm(p.center_mm[:2] - np.asarray(t["center_mm"][:2])) for p in res.pieces]
        out.append((res.pieces[int(np.argmin(d))], t))
    return out


@pytest.fixture(scope="module")
def scanned():
    folder, truth = small_scan()
    return folder, truth, scan_folder(folder), scan_folder(folder, method="paper")


def test_pieces_match_the_truth(scanned):
    folder, truth, res, _ = scanned
    assert len(res.pieces) == len(truth["pieces"]) == 3
    assert res.frames == truth["frames"] and not res.skipped
    # 320x240 camera: 0.51-0.6 mm pixels and a 0.6 mm step (the benchmark uses the full camera).
    for p, t in matched(res, truth):
        assert np.linalg.norm(p.center_mm[:2] - np.asarray(t["center_mm"][:2])) < 0.4, t["name"]
        assert abs(p.length_mm - t["length_mm"]) < 0.8 and abs(p.width_mm - t["width_mm"]) < 0.8, t["name"]
        assert abs((p.orientation_deg - t["orientation_deg"] + 90) % 180 - 90) < 0.6, t["name"]
        assert abs(p.height_mm - t["height_mm"]) < 0.1 and p.center_mm[2] == pytest.approx(p.height_mm / 2)
        assert not p.at_border
    hm = res.heightmap
    assert hm.cell_mm == pytest.approx(0.6, abs=0.01)
    assert np.isnan(hm.z_mm[~hm.valid]).all() and hm.holes().any()   # occlusion shadows stay holes
    assert len(res.cloud) > 10000 and np.isfinite(res.cloud.points_mm).all()
    d = res.to_dict()
    assert {"pieces", "frames", "points", "skipped_frames"} <= set(d)
    json.dumps(d)


def test_pieces_beyond_the_side_of_the_view_are_flagged(scanned):
    from laserkit.scan.pieces import Piece
    from laserkit.scan.pipeline import ScanSetup, _check_side

    folder, _, _, _ = scanned
    man = load_manifest(folder)
    lut = ScanSetup(man.camera, man.sheet, man.camera_from_belt).lut
    lo, hi = lut.x_range_mm(30.0)
    inside = Piece(np.array([0.0, 0, 15]), 0.0, 40, 20, 30, 800, 24000, np.array([[-20, -10], [20, -10], [20, 10],
                                                                                  [-20, 10.0]]))
    assert not _check_side(inside, lut).at_border
    out = Piece(np.array([hi, 0, 15]), 0.0, 40, 20, 30, 800, 24000, inside.corners_mm + [hi, 0])
    assert _check_side(out, lut).at_border


def test_paper_chain_merges_the_touching_pair(scanned):
    _, truth, res, paper = scanned
    assert len(paper.pieces) == 2 and paper.method == "paper"
    assert paper.pieces[0].height_mm > 0


def test_points_are_mapped_back_by_the_travel(scanned):
    folder, truth, res, _ = scanned
    # Belt points (z ~ 0) lie on the belt plane; each frame's points sit at y = -travel (the sheet
    # is the plane y = 0 of the belt frame at frame 0).
    c = res.cloud
    belt = np.abs(c.points_mm[:, 2]) < 1.0
    assert np.abs(c.points_mm[belt, 2]).mean() < 0.05
    man = load_manifest(folder)
    t = man.travel_mm[c.frame]
    assert np.abs(c.points_mm[belt, 1] + t[belt]).max() < 1e-6


def test_corrupt_and_missing_frames_are_skipped_and_reported(tmp_path):
    folder = copy_scan(tmp_path / "scan")
    (folder / "frame_0010.png").write_bytes(b"not a png")
    (folder / "frame_0020.png").unlink()
    res = scan_folder(folder)
    reasons = {s.frame.rsplit("/", 1)[-1]: s.reason for s in res.skipped}
    assert set(reasons) == {"frame_0010.png", "frame_0020.png"}
    assert reasons["frame_0020.png"] == "missing" and "corrupt" in reasons["frame_0010.png"]
    assert res.frames == small_scan()[1]["frames"] - 2 and len(res.pieces) == 3


def test_wrong_frame_size_and_bad_sheet_are_input_errors(tmp_path):
    folder = copy_scan(tmp_path / "scan")
    img = read_image(folder / "frame_0005.png")
    write_image(folder / "frame_0005.png", img[:100])
    with pytest.raises(InputError, match="frame_0005.png: frame is 320x100 px"):
        scan_folder(folder)
    folder2 = copy_scan(tmp_path / "scan2")
    (folder2 / "sheet.yaml").write_text("normal: [0, 0, -1]\ndistance_mm: 100\n")
    with pytest.raises(InputError, match="scan.yaml: key 'sheet'.*does not cross the camera's view"):
        scan_folder(folder2)


def test_scan_pieces_errors(scanned):
    folder, truth, res, _ = scanned
    man = load_manifest(folder)
    frames = np.zeros((3, man.camera.height, man.camera.width), np.uint8)
    args = (man.camera, man.sheet, man.camera_from_belt)
    with pytest.raises(InputError, match="travel_mm: expected 3 values"):
        scan_pieces(frames, [0.0, 1.0], *args)
    with pytest.raises(InputError, match="frames: expected frames of 320x240"):
        scan_pieces(np.zeros((3, 10, 10), np.uint8), [0, 1, 2], *args)
    with pytest.raises(InputError, match="method"):
        scan_pieces(frames, [0, 1, 2], *args, method="magic")
    with pytest.raises(EstimationError, match="no laser line"):
        scan_pieces(frames, [0, 1, 2], *args)
    from laserkit.scan.pipeline import ScanSetup

    other = ScanSetup(man.camera, man.sheet, man.camera_from_belt.inverse().renamed(dst="cam", src="belt"),
                      z_range_mm=None)
    with pytest.raises(InputError, match="ScanSetup was built for another"):
        scan_pieces(frames, [0, 1, 2], *args, setup=other)
    # An iterator of frames is taken like an array (here: still no line in them).
    with pytest.raises(EstimationError, match="no laser line found in any of the 3 frames"):
        scan_pieces(iter(list(frames)), [0, 1, 2], *args)
