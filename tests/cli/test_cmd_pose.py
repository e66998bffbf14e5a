"""laserkit pose / rig / wall on rendered images."""

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from laserkit.apps.inspect import InspectSetup, inspect_scene
from laserkit.camera import inspect_camera, save_camera
from laserkit.cli.main import main
from laserkit.geometry import Plane, Pose
from laserkit.images import write_image
from laserkit.markers.rig import objective_rig, save_rig, subject_rig
from laserkit.markers.wall import normal_from_angles
from laserkit.sim import render

TRUTH = Pose.from_rt(Rotation.from_euler("xyz", [6.0, -4.0, 3.0], degrees=True).as_matrix(), [200.0, -35.0, 500.0],
                     "cam1", "cam2")
N = normal_from_angles(np.radians(5.0), np.radians(-8.0))


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("inspect")
    setup = InspectSetup(inspect_camera("cam1"), subject_rig(), Plane(N, 1800.0 * N[2]), inspect_camera("cam2"),
                         objective_rig(), TRUTH, seed=3)
    sc = inspect_scene(setup)
    out = {"img1": write_image(d / "cam1.png", render(sc, "cam1").image),
           "img2": write_image(d / "cam2.png", render(sc, "cam2").image),
           "cam": save_camera(inspect_camera("cam1"), d / "cam.yaml"),
           "rig1": save_rig(subject_rig(), d / "rig1.yaml"), "rig2": save_rig(objective_rig(), d / "rig2.yaml"),
           "dir": d}
    return {k: str(v) for k, v in out.items()}


def run(capsys, *argv):
    code = main([str(a) for a in argv])
    out, err = capsys.readouterr()
    return code, out, err


def test_pose_subject(files, capsys):
    code, out, err = run(capsys, "pose", "subject", files["img1"], "--camera", files["cam"], "--rig", files["rig1"],
                         "--json")
    assert code == 0, err
    r = json.loads(out)
    assert r["distance_mm"] == pytest.approx(1800.0, abs=2.0)
    assert r["theta_x_deg"] == pytest.approx(5.0, abs=1.0) and r["theta_y_deg"] == pytest.approx(-8.0, abs=1.0)
    assert {s["beam"] for s in r["spots"]} == {"s1", "s2", "s4"} and r["method"] == "ml"


def test_pose_objective_alone_and_fused(files, capsys):
    base = ["pose", "objective", files["img1"], "--camera", files["cam"], "--rig1", files["rig1"], "--rig2",
            files["rig2"], "--json"]
    code, out, err = run(capsys, *base)
    assert code == 0, err
    alone = json.loads(out)
    assert np.linalg.norm(np.array(alone["position_mm"]) - TRUTH.t_mm) < 30.0
    code, out, err = run(capsys, *base, "--image2", files["img2"], "--camera2", "inspect-2592")
    assert code == 0, err
    fused = json.loads(out)
    assert fused["fused"] and np.linalg.norm(np.array(fused["position_mm"]) - TRUTH.t_mm) < 2.0
    p = f"{files['dir']}/pose.json"
    with open(p, "w") as fh:
        fh.write(json.dumps(fused))
    code, out, err = run(capsys, "wall", "map", p, "--camera2", "inspect-2592", "--pixels", 100, 100, 2000, 100,
                         "--figure", f"{files['dir']}/cov.png", "--json")
    assert code == 0, err
    m = json.loads(out)
    assert m["covered_area_mm2"] > 0 and m["pixel_distance_mm"] > 100


def test_errors_are_one_line_with_exit_codes(files, capsys):
    code, out, err = run(capsys, "pose", "subject", files["img1"], "--camera", files["cam"], "--rig", "nope.yaml")
    assert code == 2 and "nope.yaml" in err and len(err.strip().splitlines()) == 1
    blank = f"{files['dir']}/blank.png"
    write_image(blank, np.full((100, 100, 3), 80, np.uint8))
    code, out, err = run(capsys, "pose", "subject", blank, "--camera", "webcam-640", "--rig", "subject")
    assert code == 3 and "too few spots" in err
    code, out, err = run(capsys, "pose", "objective", files["img1"], "--camera", files["cam"], "--rig1", "subject",
                         "--rig2", "objective", "--image2", files["img2"])
    assert code == 2 and "--camera2" in err


def test_rig_design(capsys):
    code, out, err = run(capsys, "rig", "design", "--rig", "subject", "--rig2", "objective", "--distance-mm", 1500,
                         "--json")
    assert code == 0
    r = json.loads(out)["rows"][0]
    assert r["subject"]["distance_std_mm"] > 0
    assert r["objective_fused"]["position_std_mm"][0] < r["objective"]["position_std_mm"][0]
