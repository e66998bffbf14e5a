import numpy as np
import pytest

from laserkit.camera import inspect_camera
from laserkit.errors import EstimationError, InputError
from laserkit.geometry import Plane
from laserkit.laser.spots import Spot
from laserkit.markers.bounds import subject_crb
from laserkit.markers.model import predict_pixels
from laserkit.markers.rig import Beam, BeamRig, subject_rig
from laserkit.markers.simulate import perturb_rig, synthetic_spots
from laserkit.markers.subject import estimate_subject, solve_subject_ml, solve_subject_paper
from laserkit.markers.wall import normal_from_angles, plane_from_params, wall_angles

CAM = inspect_camera()


def wall(tx_deg, ty_deg, axis_mm):
    n = normal_from_angles(np.radians(tx_deg), np.radians(ty_deg))
    return Plane(n, axis_mm * n[2])


def test_wall_angle_convention_round_trip():
    n = normal_from_angles(0.2, -0.3)
    assert np.allclose(wall_angles(n), (0.2, -0.3))
    assert n[2] > 0


@pytest.mark.parametrize("tx, ty, dist", [(0, 0, 300), (15, 0, 300), (0, -20, 300), (20, 20, 300), (5, -5, 2000)])
def test_ml_is_unbiased_and_reaches_the_bound(tx, ty, dist, rng):
    rig = subject_rig()
    plane = wall(tx, ty, dist)
    truth = np.array([np.radians(tx), np.radians(ty), plane.distance_mm])
    errs = []
    for _ in range(150):
        spots, _ = synthetic_spots(CAM, rig, plane, 0.05, rng)
        sv = estimate_subject(CAM, rig, spots, sigma_floor_px=0.0)
        errs.append(sv.params - truth)
        assert abs(sv.distance_mm - dist) < 10 * sv.distance_std_mm()
    errs = np.array(errs)
    crb = subject_crb(CAM, rig, plane, 0.05)
    rms = np.sqrt(np.mean(errs**2, axis=0))
    sd = np.sqrt(np.diag(crb.covariance))
    assert np.all(rms < 1.3 * sd)
    assert np.all(np.abs(errs.mean(axis=0)) < 4 * sd / np.sqrt(len(errs)) + 1e-9)


def test_ml_models_non_parallel_beams_and_paper_does_not(rng):
    true_rig = perturb_rig(subject_rig(), np.radians(0.5), 0.5, rng)
    plane = wall(10, -5, 1500)
    uv = predict_pixels(CAM, true_rig, plane)
    p_ml, _, resid, _ = solve_subject_ml(CAM, true_rig, uv, 0.05)
    np.testing.assert_allclose(p_ml[:2], [np.radians(10), np.radians(-5)], atol=1e-9)
    assert np.abs(resid).max() < 1e-6
    p_paper = solve_subject_paper(CAM, true_rig, uv)
    assert np.degrees(np.abs(p_paper[:2] - p_ml[:2]).max()) > 0.1  # installation error biases the closed form


def test_extra_spots_of_other_rigs_are_ignored(rng):
    rig = subject_rig()
    plane = wall(5, 5, 1000)
    spots, _ = synthetic_spots(CAM, rig, plane, 0.05, rng)
    spots.append(Spot(900.0, 1400.0, "red", 0.05, 100, 12, 1.5, 50, False, 1.0))
    spots.append(Spot(1300.0, 600.0, "green", 0.05, 100, 12, 1.5, 50, False, 1.0))
    sv = estimate_subject(CAM, rig, spots)
    assert sorted(s.beam for s in sv.spots) == ["s1", "s2", "s4"]
    assert sv.distance_mm == pytest.approx(1000, abs=5)


def test_too_few_spots_and_missing_wall(rng):
    rig = subject_rig()
    spots, _ = synthetic_spots(CAM, rig, wall(0, 0, 1000), 0.05, rng)
    with pytest.raises(EstimationError, match="too few spots"):
        estimate_subject(CAM, rig, spots[:2])
    parallel = BeamRig((Beam("a", "red", [50, 0, 0], [1, 0, 0]), Beam("b", "red", [0, 50, 0], [0, 0, 1]),
                        Beam("c", "red", [0, -50, 0], [0, 0, 1])))
    with pytest.raises(EstimationError, match="parallel to the wall"):
        predict_pixels(CAM, parallel, Plane([0, 0, 1.0], 1000.0))
    with pytest.raises(InputError, match=r"shape \(3, 2\)"):
        solve_subject_ml(CAM, rig, np.zeros((2, 2)))


def test_ambiguous_correspondence_is_reported():
    # Two beams whose images coincide: their spots can be swapped.
    rig = BeamRig((Beam("a", "red", [50, -50, 0], [0, 0, 1]), Beam("b", "red", [50.0, -50.0, -10.0], [0, 0, 1]),
                   Beam("c", "red", [-50, 50, 0], [0, 0, 1]), Beam("d", "red", [50, 50, 0], [0, 0, 1])))
    plane = Plane([0, 0, 1.0], 1000.0)
    uv = predict_pixels(CAM, rig, plane)
    spots = [Spot(float(u), float(v), "red", 0.05, 100, 12, 1.5, 50, False, 1.0) for u, v in uv]
    with pytest.raises(EstimationError, match="ambiguous"):
        estimate_subject(CAM, rig, spots)


def test_result_json_keys(rng):
    rig = subject_rig()
    spots, _ = synthetic_spots(CAM, rig, wall(3, 4, 800), 0.05, rng)
    d = estimate_subject(CAM, rig, spots, method="paper").to_dict()
    assert {"plane", "distance_mm", "theta_x_deg", "theta_y_deg", "spots", "method"} <= set(d)
    assert d["method"] == "paper" and len(d["spots"]) == 3
    assert plane_from_params(np.array([0.1, 0.2, 500.0])).distance_mm == pytest.approx(500)
