import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from laserkit.camera import inspect_camera
from laserkit.errors import EstimationError
from laserkit.geometry import Plane, Pose
from laserkit.markers.bounds import objective_crb
from laserkit.markers.objective import estimate_objective
from laserkit.markers.rig import Beam, BeamRig, objective_rig, subject_rig
from laserkit.markers.simulate import synthetic_spots

CAM = inspect_camera()
RIG1, RIG2 = subject_rig(), objective_rig()
WALL = Plane([0.0, 0.0, 1.0], 1800.0)


def pose(pos, rot_deg):
    return Pose.from_rt(Rotation.from_euler("xyz", rot_deg, degrees=True).as_matrix(), pos, "cam1", "cam2")


def errors(est, truth):
    dpos = est.position_mm - truth.t_mm
    drot = (Rotation.from_matrix(est.cam1_from_cam2.R) * Rotation.from_matrix(truth.R).inv()).as_rotvec()
    return np.concatenate([dpos, drot])


@pytest.mark.parametrize("fused", [False, True])
def test_ml_reaches_the_bound(rng, fused):
    truth = pose([200, -35, 600], [10, 0, 0])
    bound = objective_crb(CAM, RIG1, RIG2, WALL, truth, 0.05, CAM if fused else None)
    errs = []
    for _ in range(12):
        s1, s2 = synthetic_spots(CAM, RIG1, WALL, 0.05, rng, RIG2, truth, CAM if fused else None)
        est = estimate_objective(CAM, RIG1, RIG2, s1, cam2=CAM if fused else None, spots2=s2, sigma_floor_px=0.0)
        assert est.fused == fused
        errs.append(errors(est, truth))
    rms = np.sqrt(np.mean(np.square(errs), axis=0))
    sd = np.sqrt(np.diag(bound.covariance))[[6, 7, 8, 3, 4, 5]]
    # 12 trials: the RMS of a Gaussian estimate at the bound is within ~1.6x of it.
    assert np.all(rms < 1.8 * sd)


def test_fusion_pins_the_tilt_that_camera_1_alone_barely_sees(rng):
    truth = pose([-300, -35, 300], [2, 0, 0])
    alone = objective_crb(CAM, RIG1, RIG2, WALL, truth, 0.05)
    fused = objective_crb(CAM, RIG1, RIG2, WALL, truth, 0.05, CAM)
    assert alone.position_std_mm[0] > 10 * fused.position_std_mm[0]
    assert fused.position_std_mm.max() < 3.0


def test_paper_method_runs_and_is_worse(rng):
    truth = pose([-200, -35, 300], [10, 0, 5])
    s1, _ = synthetic_spots(CAM, RIG1, WALL, 0.05, rng, RIG2, truth)
    ml = estimate_objective(CAM, RIG1, RIG2, s1)
    paper = estimate_objective(CAM, RIG1, RIG2, s1, method="paper")
    assert paper.method == "paper"
    assert np.linalg.norm(errors(ml, truth)[:3]) < np.linalg.norm(errors(paper, truth)[:3]) + 1.0


def test_degenerate_rig_and_too_few_spots(rng):
    z = [0, 0, 1]
    parallel = BeamRig(tuple(Beam(f"p{i}", "green", o, z) for i, o in
                             enumerate([[40, -40, 0], [-40, -40, 0], [40, 40, 0], [-40, 40, 0]])))
    truth = pose([0, -35, 300], [5, 0, 0])
    s1, _ = synthetic_spots(CAM, RIG1, WALL, 0.05, rng, parallel, truth)
    with pytest.raises(EstimationError, match="parallel"):
        estimate_objective(CAM, RIG1, parallel, s1)
    s1, _ = synthetic_spots(CAM, RIG1, WALL, 0.05, rng, RIG2, truth)
    own_and_two = [s for s in s1 if s.color == "red"] + [s for s in s1 if s.color == "green"][:1]
    with pytest.raises(EstimationError, match="too few spots"):
        estimate_objective(CAM, RIG1, RIG2, own_and_two)


def test_ambiguity_is_reported_not_guessed():
    # A symmetric rig of four identical parallel beams and one tilted beam along the axis:
    # rotating camera 2 by 180 degrees about its axis gives the same spots.
    sym = BeamRig((Beam("a", "green", [40, -40, 0], [0, 0, 1]), Beam("b", "green", [-40, -40, 0], [0, 0, 1]),
                   Beam("c", "green", [40, 40, 0], [0, 0, 1]), Beam("d", "green", [-40, 40, 0], [0, 0, 1]),
                   Beam("e", "red", [0, 0, 0], [0.0, 0.0, 1.0]), Beam("f", "red", [0, 0, 0], [0.2, 0.0, 1.0]),
                   Beam("g", "red", [0, 0, 0], [-0.2, 0.0, 1.0])))
    truth = pose([0, 0, 500], [0, 8, 0])
    s1, _ = synthetic_spots(CAM, RIG1, WALL, 0.01, np.random.default_rng(3), sym, truth)
    with pytest.raises(EstimationError, match="ambiguous"):
        estimate_objective(CAM, RIG1, sym, s1)


def test_json_keys(rng):
    truth = pose([200, -35, 600], [0, 10, 5])
    s1, _ = synthetic_spots(CAM, RIG1, WALL, 0.05, rng, RIG2, truth)
    d = estimate_objective(CAM, RIG1, RIG2, s1).to_dict()
    assert {"cam1_from_cam2", "position_mm", "plane", "spots", "method"} <= set(d)
    assert np.allclose(d["position_mm"], truth.t_mm, atol=30)


def test_rotation_std_is_of_small_rotations_about_camera_1_axes(rng):
    # Far from the identity the rotation vector's components are not rotations about camera 1's
    # axes; the reported std must be those of the rotation error (as pose errors are measured).
    from laserkit.markers.objective_model import small_rotation_std_rad

    rotvec = Rotation.from_euler("xyz", [60.0, 0.0, 30.0], degrees=True).as_rotvec()
    A = rng.normal(0.0, 1.0, (9, 9))
    cov = 1e-4 * (A @ A.T + np.eye(9))
    draws = rng.multivariate_normal(np.concatenate([np.zeros(3), rotvec, np.zeros(3)]), cov, 20000)[:, 3:6]
    err = (Rotation.from_rotvec(draws) * Rotation.from_rotvec(rotvec).inv()).as_rotvec()
    got = small_rotation_std_rad(cov, rotvec)
    np.testing.assert_allclose(got, err.std(axis=0), rtol=0.03)
    naive = np.sqrt(np.diag(cov)[3:6])
    assert np.max(np.abs(naive / err.std(axis=0) - 1.0)) > 0.1  # the rotation vector's own std is off


def test_camera_2_spot_on_an_own_beams_image_is_decided_by_the_joint_model(rng):
    # Camera 2's beam t2 is aimed so that its spot lies on the image line of camera 1's own
    # beam s1 (at 1.8 times its offset): from the own spots alone either could be s1's.
    beams = [b if b.name != "t2" else Beam("t2", "red", b.origin_mm, [90.0, -55.0, 400.0]) for b in RIG2.beams]
    rig2 = BeamRig(tuple(beams), "cam2")
    wall = Plane([0.0, 0.0, 1.0], 1900.0)
    truth = pose([0.0, -35.0, 1500.0], [0, 0, 0])
    s1, s2 = synthetic_spots(CAM, RIG1, wall, 0.01, rng, rig2, truth, CAM)
    with pytest.raises(EstimationError, match="ambiguous spot-to-beam"):
        from laserkit.markers.subject import estimate_subject

        estimate_subject(CAM, RIG1, s1)
    for cam2, spots2 in ((None, None), (CAM, s2)):
        est = estimate_objective(CAM, RIG1, rig2, s1, cam2=cam2, spots2=spots2)
        own = {a.beam: (a.u, a.v) for a in est.spots if a.camera == "cam1" and a.beam in RIG1.names}
        want = CAM.project(np.array([[50.0, -50.0, 1900.0]]))[0]
        assert np.hypot(*(np.array(own["s1"]) - want)) < 0.1  # the real s1 spot, not t2's
        assert np.all(np.abs(est.position_mm - truth.t_mm) < 5 * est.position_std_mm() + 1.0)


def test_theta_z_excess_of_camera_1_alone_is_the_tilts_doing():
    """bench markers' tilt oracle: held at the true tilt, camera 1 alone's rotation about z
    comes within its bound (with the tilt fitted, the tilt's 1-2 deg errors leak into it at
    second order; docs/inspect.md)."""
    from laserkit.bench.markers import _rigs, markdown, tilt_oracle

    rows = tilt_oracle(_rigs(0), draws=8)
    assert [r["theta_z_deg"] for r in rows] == [0.0, 40.0]
    for r in rows:
        assert r["runs"] >= 5
        known, bound = np.array(r["tilt_known_rms_deg"]), np.array(r["bound_deg"])
        assert known[0] == 0.0 and known[1] == 0.0  # held
        assert 0.0 < known[2] < 1.5 * bound[2]
        assert np.all(np.isfinite(r["free_rms_deg"]))
    assert "tilt held at the truth" in markdown({"summary": [], "tilt_oracle": rows})
