"""The scan manifest: loading, frame numbering, and errors that name the file and key."""

import numpy as np
import pytest
import yaml

from laserkit.camera import mono_camera, save_camera
from laserkit.errors import InputError
from laserkit.geometry import Plane, Pose
from laserkit.scan.manifest import load_manifest, save_manifest
from laserkit.triangulation.sheet import save_sheet


@pytest.fixture
def folder(tmp_path):
    save_camera(mono_camera(), tmp_path / "camera.yaml")
    save_sheet(Plane([0, -0.3, 0.95], 180.0), tmp_path / "sheet.yaml")
    for k in (0, 1, 2, 4):   # frame 3 is missing
        (tmp_path / f"frame_{k:04d}.png").write_bytes(b"x")
    save_manifest(tmp_path, camera_file="camera.yaml", sheet="sheet.yaml",
                  camera_from_belt=Pose.identity("cam", "belt"), frames="frame_*.png", step_mm=0.5)
    return tmp_path


def edit(folder, **changes):
    p = folder / "scan.yaml"
    data = yaml.safe_load(p.read_text())
    for k, v in changes.items():
        if v is None:
            data.pop(k, None)
        else:
            data[k] = v
    p.write_text(yaml.safe_dump(data))
    return p


def test_manifest_loads_and_numbers_frames(folder):
    m = load_manifest(folder)
    assert m.camera.width == 640 and m.step_mm == 0.5
    assert [f.index for f in m.frames] == [0, 1, 2, 3, 4]
    assert [f.exists for f in m.frames] == [True, True, True, False, True]
    assert m.frames[3].path.name == "frame_0003.png"
    np.testing.assert_allclose(m.travel_mm, [0, 0.5, 1.0, 1.5, 2.0])
    assert m.camera_from_belt.name == "cam_from_belt"


def test_positions_and_frame_lists(folder):
    edit(folder, step_mm=None, positions_mm=[0.0, 1.0, 2.5, 3.0, 4.5])
    np.testing.assert_allclose(load_manifest(folder / "scan.yaml").travel_mm, [0, 1, 2.5, 3, 4.5])
    edit(folder, frames=["frame_0000.png", "frame_0009.png"])
    m = load_manifest(folder)
    assert [f.exists for f in m.frames] == [True, False]
    edit(folder, sheet={"normal": [0, 0, 1], "distance_mm": 200.0})
    assert load_manifest(folder).sheet.distance_mm == 200.0


@pytest.mark.parametrize("changes, match", [
    ({"camera": None}, "missing key 'camera'"),
    ({"stepmm": 1.0}, r"unknown key\(s\) \['stepmm'\]"),
    ({"step_mm": -1.0}, "'step_mm' must be > 0"),
    ({"step_mm": "fast"}, "'step_mm' must be a finite number"),
    ({"positions_mm": [0, 1]}, "exactly one of 'step_mm' and 'positions_mm'"),
    ({"step_mm": None, "positions_mm": [0, 1]}, "'positions_mm' has 2 entries but the frames need 5"),
    ({"camera_from_belt": [[1, 0, 0], [0, 1, 0]]}, "'camera_from_belt' must be a 4x4"),
    ({"camera_from_belt": np.diag([2.0, 2, 2, 1]).tolist()}, "'camera_from_belt'.*not a rotation"),
    ({"camera": "nope.yaml"}, "key 'camera': camera file .*nope.yaml not found"),
    ({"sheet": "nope.yaml"}, "key 'sheet': sheet file .*nope.yaml not found"),
    ({"sheet": {"normal": [0, 0, 1]}}, "key 'sheet': missing key 'distance_mm'"),
    ({"sheet": 3}, "key 'sheet' must be"),
    ({"frames": "none_*.png"}, "key 'frames': no file matches"),
    ({"frames": 7}, "key 'frames' must be"),
])
def test_manifest_errors_name_file_and_key(folder, changes, match):
    p = edit(folder, **changes)
    with pytest.raises(InputError, match=match) as exc:
        load_manifest(p)
    assert "scan.yaml" in str(exc.value)


def test_manifest_file_errors(tmp_path, folder):
    with pytest.raises(InputError, match="scan manifest not found"):
        load_manifest(tmp_path / "empty")
    (folder / "camera.yaml").write_text("image_width: 640\n")
    with pytest.raises(InputError, match="camera.yaml: missing key"):
        load_manifest(folder)
    with pytest.raises(InputError, match="exactly one"):
        save_manifest(tmp_path, camera_file="c.yaml", sheet="s.yaml", camera_from_belt=Pose.identity("cam", "belt"))
