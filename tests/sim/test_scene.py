import numpy as np
import pytest
import yaml

from laserkit.errors import InputError
from laserkit.sim import load_scene, look_at, render

SCENE = {
    "seed": 2,
    "cameras": [{"name": "cam1", "preset": "webcam-640",
                 "pose": {"position_mm": [0, 0, 0], "look_at_mm": [0, 0, 1000]}}],
    "surfaces": [
        {"type": "plane", "name": "wall",
         "pose": {"position_mm": [0, 0, 1000], "euler_deg": {"seq": "x", "angles": [180]}},
         "albedo": 0.6, "texture": {"type": "noise", "amplitude": 0.1, "scale_mm": 30}},
        {"type": "box", "pose": {"position_mm": [200, 0, 900]}, "size_mm": [50, 50, 50], "albedo": [0.5, 0.4, 0.3]},
        {"type": "chessboard", "pose": {"position_mm": [-300, -100, 950]}, "inner_corners": [5, 4], "square_mm": 20},
    ],
    "lasers": [{"type": "beam", "name": "g1", "color": "green", "origin_mm": [0, 0, 0], "direction": [0, 0, 1],
                "power_mw": 0.05}],
    "lighting": {"ambient_mw_mm2": 0.008},
    "sensor": {"saturation_mw_mm2": 0.02},
}


def test_load_and_render(tmp_path):
    p = tmp_path / "s.yaml"
    p.write_text(yaml.safe_dump(SCENE))
    sc = load_scene(p)
    assert [s.name for s in sc.surfaces] == ["wall", "box1", "chessboard2"]
    r = render(sc)
    assert r.image.shape == (480, 640, 3)
    assert r.surface_index[240, 320] == 0


@pytest.mark.parametrize("mutate, msg", [
    (lambda d: d.pop("cameras"), "cameras"),
    (lambda d: d["surfaces"].append({"type": "sphere"}), "unknown surface type 'sphere'"),
    (lambda d: d["surfaces"][1].pop("size_mm"), r"surfaces\[1\].*size_mm"),
    (lambda d: d["lasers"][0].update(color="purple"), "unknown laser colour"),
    (lambda d: d["lasers"][0].update(direction=[0, 0]), "direction"),
    (lambda d: d["sensor"].update(exposure=3), "unknown key"),
    (lambda d: d["cameras"][0].update(preset="nikon"), "unknown camera preset"),
    (lambda d: d["surfaces"][0]["pose"].update(position_mm=[0, "x", 1]), "position_mm"),
])
def test_bad_scenes_name_file_and_key(tmp_path, mutate, msg):
    d = yaml.safe_load(yaml.safe_dump(SCENE))
    mutate(d)
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(d))
    with pytest.raises(InputError, match=msg) as exc:
        load_scene(p)
    assert str(p) in str(exc.value)


def test_look_at_orientation():
    pose = look_at([0, 0, 0], [0, 0, 100])
    np.testing.assert_allclose(pose.R, np.eye(3), atol=1e-12)
    with pytest.raises(InputError, match="parallel"):
        look_at([0, 0, 0], [0, 100, 0], up=[0, 1, 0])
