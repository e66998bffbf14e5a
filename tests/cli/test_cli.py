import json
import subprocess
import sys

import pytest
import yaml

from laserkit.cli.main import main
from tests.sim.test_scene import SCENE


def run(capsys, *argv):
    code = main(list(argv))
    out, err = capsys.readouterr()
    return code, out, err


def test_help_for_every_command(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    commands = [c for c in ("demo", "render") if c in out]
    assert commands == ["demo", "render"]
    for c in commands:
        with pytest.raises(SystemExit) as exc:
            main([c, "--help"])
        assert exc.value.code == 0


def test_render_writes_images_and_truth(tmp_path, capsys):
    p = tmp_path / "scene.yaml"
    p.write_text(yaml.safe_dump(SCENE))
    code, out, err = run(capsys, "render", str(p), "-o", str(tmp_path / "out"), "--json")
    assert code == 0
    res = json.loads(out)
    assert (tmp_path / "out" / "cam1.png").is_file()
    truth = json.loads((tmp_path / "out" / "truth.json").read_text())
    beam = truth["cameras"]["cam1"]["beams"][0]
    assert beam["beam"] == "g1" and beam["visible"]
    assert beam["point_world_mm"][2] == pytest.approx(1000.0)
    assert res["truth"].endswith("truth.json")


def test_bad_input_is_one_line_and_exit_2(tmp_path, capsys):
    p = tmp_path / "scene.yaml"
    p.write_text("cameras: []\n")
    code, out, err = run(capsys, "render", str(p), "-o", str(tmp_path))
    assert code == 2
    assert out == ""
    assert len(err.strip().splitlines()) == 1 and "cameras" in err
    code, out, err = run(capsys, "render", str(tmp_path / "missing.yaml"), "-o", str(tmp_path))
    assert code == 2 and "not found" in err


def test_usage_error_exit_2(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["render"])
    assert exc.value.code == 2
    assert len(capsys.readouterr().err.strip().splitlines()) == 1


def test_console_script_runs():
    res = subprocess.run([sys.executable, "-m", "laserkit", "--version"], capture_output=True, text=True)
    assert res.returncode == 0 and "laserkit" in res.stdout
