import numpy as np
import pytest
import yaml

from laserkit.errors import InputError
from laserkit.markers.rig import Beam, BeamRig, load_rig, objective_rig, rig_preset, save_rig, subject_rig


def test_presets_follow_the_published_layout():
    s = subject_rig()
    assert len(s) == 3 and s.max_divergence_rad() == 0
    o = s.origins
    # Quadrants 1, 2, 4 with x right, y down.
    assert (o[0, 0] > 0 > o[0, 1]) and (o[1, 0] < 0 and o[1, 1] < 0) and (o[2, 0] > 0 and o[2, 1] > 0)
    ob = objective_rig()
    assert len(ob) == 5 and ob.max_divergence_rad() > np.radians(5)
    assert rig_preset("objective").names == ob.names


def test_yaml_roundtrip_normalises_direction(tmp_path):
    p = tmp_path / "rig.yaml"
    p.write_text(yaml.safe_dump({"beams": [
        {"name": "a", "color": "red", "origin_mm": [0, 0, 0], "direction": [0, 0, 2]},
        {"name": "b", "color": "green", "origin_mm": [10, 0, 0], "direction": [0, 0.1, 1]},
        {"name": "c", "color": "red", "origin_mm": [0, 10, 0], "direction": [0, 0, 1]}]}))
    rig = load_rig(p)
    np.testing.assert_allclose(np.linalg.norm(rig.directions, axis=1), 1.0)
    save_rig(rig, tmp_path / "out.yaml")
    assert load_rig(tmp_path / "out.yaml").names == ["a", "b", "c"]


@pytest.mark.parametrize("data, msg", [
    ({}, "missing key 'beams'"),
    ({"beams": [{"name": "a", "color": "red", "origin_mm": [0, 0, 0]}]}, r"beams\[0\]: missing key 'direction'"),
    ({"beams": [{"name": "a", "color": "blue", "origin_mm": [0, 0, 0], "direction": [0, 0, 1]}] * 3}, "color"),
    ({"beams": [{"name": "a", "color": "red", "origin_mm": [0, 0], "direction": [0, 0, 1]}]}, r"expected shape \(3,\)"),
    ({"beams": [{"name": "a", "color": "red", "origin_mm": [0, 0, 0], "direction": [0, 0, 1]}] * 3}, "unique"),
    ({"beams": [{"name": "a", "color": "red", "origin_mm": [0, 0, 0], "direction": [0, 0, 1]}]}, "at least 3"),
])
def test_bad_rig_files_name_file_and_key(tmp_path, data, msg):
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump(data))
    with pytest.raises(InputError, match=msg) as exc:
        load_rig(p)
    assert str(p) in str(exc.value)


def test_zero_direction_rejected():
    with pytest.raises(InputError, match="zero"):
        Beam("a", "red", [0, 0, 0], [0, 0, 0])
    with pytest.raises(InputError, match="no beam"):
        BeamRig(subject_rig().beams).beam("zz")
