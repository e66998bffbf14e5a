import numpy as np
import pytest
import yaml

from laserkit.camera import camera_to_dict, load_camera, save_camera, webcam_camera
from laserkit.errors import InputError


def write(tmp_path, data, name="cam.yaml"):
    p = tmp_path / name
    p.write_text(yaml.safe_dump(data))
    return p


def test_roundtrip(tmp_path):
    cam = webcam_camera("left")
    p = save_camera(cam, tmp_path / "left.yaml")
    back = load_camera(p)
    assert back == cam
    data = yaml.safe_load(p.read_text())
    assert data["distortion_model"] == "plumb_bob"
    assert data["camera_matrix"]["rows"] == 3 and len(data["projection_matrix"]["data"]) == 12


@pytest.mark.parametrize("mutate, key", [
    (lambda d: d.pop("camera_matrix"), "camera_matrix"),
    (lambda d: d.pop("image_width"), "image_width"),
    (lambda d: d["camera_matrix"].update(data=[1, 2, 3, 4, 5, 6]), "camera_matrix"),
    (lambda d: d["camera_matrix"].update(rows=2), "camera_matrix"),
    (lambda d: d["camera_matrix"]["data"].__setitem__(0, -500.0), "camera_matrix"),
    (lambda d: d["camera_matrix"]["data"].__setitem__(2, float("nan")), "camera_matrix"),
    (lambda d: d["distortion_coefficients"].update(data=[0.1, 0.2]), "distortion_coefficients"),
    (lambda d: d.update(image_height=-3), "image_height"),
    (lambda d: d.update(distortion_model="equidistant"), "distortion_model"),
])
def test_bad_files_name_file_and_key(tmp_path, mutate, key):
    d = camera_to_dict(webcam_camera())
    mutate(d)
    p = write(tmp_path, d)
    with pytest.raises(InputError) as exc:
        load_camera(p)
    assert str(p) in str(exc.value) and key in str(exc.value)


def test_missing_and_garbage_files(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_camera(tmp_path / "nope.yaml")
    p = tmp_path / "bad.yaml"
    p.write_text("image_width: [unclosed")
    with pytest.raises(InputError, match="not valid YAML"):
        load_camera(p)
    p.write_text("- 1\n- 2\n")
    with pytest.raises(InputError, match="mapping"):
        load_camera(p)


def test_save_is_atomic(tmp_path, monkeypatch):
    import laserkit._fileio as fio

    target = tmp_path / "cam.yaml"
    target.write_text("old")

    def boom(*a, **k):
        raise RuntimeError("disk full")

    monkeypatch.setattr(fio.os, "replace", boom)
    with pytest.raises(RuntimeError):
        save_camera(webcam_camera(), target)
    assert target.read_text() == "old"
    assert list(tmp_path.iterdir()) == [target]


def test_four_coefficients_accepted(tmp_path):
    d = camera_to_dict(webcam_camera())
    d["distortion_coefficients"] = {"rows": 1, "cols": 4, "data": [0.1, -0.2, 0.0, 0.0]}
    cam = load_camera(write(tmp_path, d))
    np.testing.assert_allclose(cam.dist, [0.1, -0.2, 0, 0, 0])
