import json
import math

import numpy as np
import pytest

from laserkit.cli.main import main
from laserkit.robot.arm import published_arm, save_arm


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_arm_is_listed(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0 and "arm" in capsys.readouterr().out
    for sub in ("aim", "fk"):
        with pytest.raises(SystemExit) as exc:
            main(["arm", sub, "--help"])
        assert exc.value.code == 0


def test_aim_json(capsys):
    code, out, err = run(capsys, "arm", "aim", "300", "50", "150", "--json")
    assert code == 0 and err == ""
    res = json.loads(out)
    assert set(res) == {"joints_deg", "residual_mm"}
    assert len(res["joints_deg"]) == 3 and res["residual_mm"] < 1e-6
    arm = published_arm()
    assert arm.residual_mm(np.radians(res["joints_deg"]), [300, 50, 150]) < 1e-6
    assert len(out.strip().splitlines()) == 1


def test_aim_with_theta1_and_negative_coordinates(capsys):
    code, out, _ = run(capsys, "arm", "aim", "-250", "-80", "-20", "--theta1-deg", "-75", "--json")
    assert code == 0
    res = json.loads(out)
    assert res["joints_deg"][1] == pytest.approx(-75.0)
    assert res["residual_mm"] < 1e-6
    code, out, _ = run(capsys, "arm", "aim", "300", "50", "150")
    assert code == 0 and "theta1 =" in out


def test_aim_unreachable_is_exit_3_one_line(capsys):
    code, out, err = run(capsys, "arm", "aim", "0", "0", "50", "--json")
    assert code == 3 and out == ""
    assert len(err.strip().splitlines()) == 1 and "behind the beam origin" in err
    code, out, err = run(capsys, "arm", "aim", "5", "0", "180", "--theta1-deg", "-30")
    assert code == 3 and "inside the arm" in err


def test_aim_bad_input_is_exit_2(capsys, tmp_path):
    code, _, err = run(capsys, "arm", "aim", "300", "0", "100", "--theta1-deg", "120")
    assert code == 2 and "outside its limits" in err
    code, _, err = run(capsys, "arm", "aim", "300", "0", "100", "--arm", str(tmp_path / "none.yaml"))
    assert code == 2 and "not found" in err
    with pytest.raises(SystemExit) as exc:
        main(["arm", "aim", "300", "x", "100"])
    assert exc.value.code == 2


def test_fk_json(capsys):
    code, out, _ = run(capsys, "arm", "fk", "10", "20", "-30", "--json")
    assert code == 0
    res = json.loads(out)
    assert set(res) == {"base_from_tool", "beam_origin_mm", "beam_direction"}
    T = np.array(res["base_from_tool"])
    arm = published_arm()
    np.testing.assert_allclose(T, arm.base_from_tool(np.radians([10, 20, -30])).matrix, atol=1e-12)
    np.testing.assert_allclose(res["beam_origin_mm"], T[:3, 3], atol=1e-12)
    assert np.linalg.norm(res["beam_direction"]) == pytest.approx(1.0)
    # the beam leaves at elevation -(theta1 + theta2) = +10 deg
    assert math.degrees(math.asin(res["beam_direction"][2])) == pytest.approx(10.0)
    code, out, _ = run(capsys, "arm", "fk", "0", "0", "0")
    assert code == 0 and "base_from_tool" in out


def test_fk_errors(capsys):
    code, _, err = run(capsys, "arm", "fk", "0", "0")
    assert code == 2 and "expected 3 joint angles" in err
    code, _, err = run(capsys, "arm", "fk", "0", "100", "0")
    assert code == 2 and "theta1 = 100.000 deg is outside its limits" in err


def test_aim_and_fk_with_arm_file(capsys, tmp_path):
    arm = published_arm(limits_deg=[(-150, 150), (-10, 10), (-30, 30)])
    path = save_arm(arm, tmp_path / "stiff.yaml")
    code, _, err = run(capsys, "arm", "aim", "100", "0", "-500", "--arm", str(path))
    assert code == 3 and "[joint_limits]" in err
    code, out, _ = run(capsys, "arm", "aim", "400", "0", "150", "--arm", str(path), "--json")
    assert code == 0
    q = json.loads(out)["joints_deg"]
    code, out, _ = run(capsys, "arm", "fk", *[str(v) for v in q], "--arm", str(path), "--json")
    res = json.loads(out)
    o, d = np.array(res["beam_origin_mm"]), np.array(res["beam_direction"])
    w = np.array([400.0, 0.0, 150.0]) - o
    assert np.linalg.norm(w - (w @ d) * d) < 1e-6 and w @ d > 0
