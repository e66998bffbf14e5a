import math

import numpy as np
import pytest
import yaml

from laserkit.errors import InputError
from laserkit.geometry import Pose
from laserkit.robot.arm import (
    DEFAULT_LIMITS_DEG,
    Arm,
    arm_from_dict,
    arm_to_dict,
    load_arm,
    published_arm,
    save_arm,
)
from laserkit.robot.dh import DHChain, DHJoint, chain_from_rows, dh_matrix
from laserkit.robot.pointing import Beam, supports_analytic

D = math.radians


def test_published_preset():
    arm = published_arm()
    assert arm.n_joints == 3 and arm.free_joint == 1 and arm.name == "track-arm"
    assert supports_analytic(arm.chain, arm.beam)
    np.testing.assert_allclose(np.degrees(arm.chain.lower_rad), [lo for lo, _ in DEFAULT_LIMITS_DEG])
    np.testing.assert_allclose(np.degrees(arm.chain.upper_rad), [hi for _, hi in DEFAULT_LIMITS_DEG])
    o, d = arm.beam_in_base(np.zeros(3))
    np.testing.assert_allclose(o, [118.0, 0.0, 200.0], atol=1e-12)
    np.testing.assert_allclose(d, [1.0, 0.0, 0.0], atol=1e-12)
    assert arm.base_from_tool(np.zeros(3)).name == "base_from_tool"
    with pytest.raises(InputError, match=r"limits_deg: expected shape \(3, 2\)"):
        published_arm(limits_deg=[(-1, 1)])


def test_aim_policy_defaults():
    arm = published_arm()
    p = [320.0, -40.0, 90.0]
    assert arm.aim(p).policy == "max_margin"
    assert arm.aim(p, free_value_rad=D(10)).policy == "fixed"
    assert arm.aim(p, current_rad=np.zeros(3)).policy == "nearest"
    sol = arm.aim(p, free_value_rad=D(10))
    assert arm.residual_mm(sol.joints_rad, p) < 1e-9


def test_yaml_round_trip(tmp_path, rng):
    arm = published_arm()
    path = save_arm(arm, tmp_path / "arm.yaml")
    text = path.read_text()
    data = yaml.safe_load(text)
    # degrees in the file, the table's values exactly, the tool as a DH row
    assert data["joints"][1] == {"name": "theta1", "alpha_deg": -90.0, "a_mm": 50.0, "d_mm": 0.0, "offset_deg": -90.0,
                                 "direction": 1, "limits_deg": [-90.0, 90.0]}
    assert data["tool"] == {"alpha_deg": 90.0, "a_mm": 0.0, "d_mm": 68.0, "theta_deg": 0.0}
    assert data["beam"] == {"origin_mm": [0.0, 0.0, 0.0], "direction": [0.0, 0.0, 1.0]}
    back = load_arm(path)
    q = rng.uniform(-1, 1, (10, 3))
    np.testing.assert_allclose(back.chain.tool_matrices(q), arm.chain.tool_matrices(q), atol=1e-12)
    assert arm_to_dict(back) == arm_to_dict(arm)


def test_yaml_standard_convention_and_matrix_tool(tmp_path):
    tool = Pose.from_rotvec([0.1, 0.2, 0.3], [5.0, -3.0, 40.0], "link2", "tool")  # not one DH row
    chain = chain_from_rows([(90, 0, 80), (0, 30, 0)], convention="standard", directions=[1, -1],
                            limits_deg=[(-170, 170), (-80, 80)], tool=tool)
    arm = Arm(chain, Beam([1.0, 2.0, 3.0], [0.0, 1.0, 1.0]), "pan-tilt", 0)
    path = save_arm(arm, tmp_path / "pt.yaml")
    data = yaml.safe_load(path.read_text())
    assert data["convention"] == "standard" and "matrix" in data["tool"]
    back = load_arm(path)
    q = np.array([[0.3, -0.4], [1.0, 0.2]])
    np.testing.assert_allclose(back.chain.tool_matrices(q), chain.tool_matrices(q), atol=1e-12)
    np.testing.assert_allclose(back.beam.direction, [0.0, 1 / math.sqrt(2), 1 / math.sqrt(2)])
    assert back.free_joint == 0 and back.chain.joints[1].direction == -1
    # a standard-convention tool that is one DH row is written as a row
    chain2 = DHChain(chain.joints, "standard", dh_matrix(D(30), 12.0, D(-20), 7.0, "standard"))
    row = arm_to_dict(Arm(chain2))["tool"]
    assert row == pytest.approx({"alpha_deg": 30.0, "a_mm": 12.0, "d_mm": 7.0, "theta_deg": -20.0})


def test_minimal_yaml_uses_defaults(tmp_path):
    p = tmp_path / "a.yaml"
    p.write_text("joints:\n  - {alpha_deg: 0, a_mm: 0, d_mm: 50}\n  - {alpha_deg: 90, a_mm: 0, d_mm: 0}\n")
    arm = load_arm(p)
    assert arm.chain.convention == "modified" and arm.free_joint == 1
    np.testing.assert_allclose(arm.chain.tool.matrix, np.eye(4))
    np.testing.assert_allclose(np.degrees(arm.chain.upper_rad), [180, 180])
    assert arm.chain.names == ("q0", "q1")


GOOD = {"joints": [{"alpha_deg": 0, "a_mm": 0, "d_mm": 100}]}


@pytest.mark.parametrize(
    ("patch", "match"),
    [
        ({"colour": "red"}, r"unknown key\(s\) \['colour'\]"),
        ({"convention": "craig"}, "key 'convention'"),
        ({"joints": []}, "key 'joints' must be a non-empty list"),
        ({"joints": [{"a_mm": 0, "d_mm": 0}]}, r"joints\[0\]: missing key 'alpha_deg'"),
        ({"joints": [{"alpha_deg": 0, "a_mm": "x", "d_mm": 0}]}, r"joints\[0\]\.a_mm: expected a number"),
        ({"joints": [{"alpha_deg": 0, "a_mm": 0, "d_mm": 0, "direction": 2}]}, r"direction: expected 1 or -1"),
        ({"joints": [{"alpha_deg": 0, "a_mm": 0, "d_mm": 0, "limits_deg": [10, -10]}]}, "lower < upper"),
        ({"joints": [{"alpha_deg": 0, "a_mm": 0, "d_mm": 0, "limit_deg": [1, 2]}]}, r"unknown key.*'limit_deg'"),
        ({"tool": {"matrix": [[2, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1]]}}, "not a rotation"),
        ({"tool": {"alpha_deg": 90, "b_mm": 3}}, r"key 'tool': unknown key"),
        ({"beam": {"origin_mm": [0, 0], "direction": [0, 0, 1]}}, r"beam\.origin_mm: expected a list of 3"),
        ({"beam": {"direction": [0, 0, 0]}}, "zero vector"),
        ({"free_joint": 3}, "free_joint: expected an index in 0..0"),
    ],
)
def test_yaml_errors_name_the_key(tmp_path, patch, match):
    p = tmp_path / "bad.yaml"
    p.write_text(yaml.safe_dump({**GOOD, **patch}))
    with pytest.raises(InputError, match=match) as exc:
        load_arm(p)
    assert str(p) in str(exc.value)


def test_file_errors(tmp_path):
    with pytest.raises(InputError, match="not found"):
        load_arm(tmp_path / "missing.yaml")
    (tmp_path / "list.yaml").write_text("- 1\n- 2\n")
    with pytest.raises(InputError, match="mapping"):
        load_arm(tmp_path / "list.yaml")
    with pytest.raises(InputError, match="expected a mapping"):
        arm_from_dict([1, 2])  # type: ignore[arg-type]
    with pytest.raises(InputError, match="Arm chain"):
        Arm("chain")  # type: ignore[arg-type]
    with pytest.raises(InputError, match="free_joint"):
        Arm(DHChain((DHJoint(0, 0, 0),)), free_joint=1)
