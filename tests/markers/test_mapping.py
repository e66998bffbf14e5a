import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from laserkit.camera import CameraModel
from laserkit.errors import EstimationError, InputError
from laserkit.geometry import Plane, Pose
from laserkit.markers.mapping import coverage_map, footprint, pixel_distance_mm, plot_coverage, wall_frame

CAM2 = CameraModel(800, 600, 1000.0, 1000.0, 399.5, 299.5)
WALL = Plane([0.0, 0.0, 1.0], 2000.0)


def area(p):
    x, y = p[:, 0], p[:, 1]
    return 0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def test_footprint_of_a_fronto_parallel_camera():
    pose = Pose.from_rt(np.eye(3), [100.0, 50.0, 500.0], "cam1", "cam2")
    poly = footprint(CAM2, pose, WALL)
    z = 1500.0
    assert area(poly) == pytest.approx((800 * z / 1000) * (600 * z / 1000), rel=1e-3)
    # Centred on camera 2's axis, in wall coordinates (origin on camera 1's axis).
    np.testing.assert_allclose(poly.mean(axis=0), [100.0, 50.0], atol=2.0)


def test_pixel_distance_on_a_tilted_wall():
    pose = Pose.from_rt(Rotation.from_euler("y", 20, degrees=True).as_matrix(), [0.0, 0.0, 0.0], "cam1", "cam2")
    d = pixel_distance_mm(CAM2, pose, WALL, [399.5, 100.0], [399.5, 500.0])
    # The two rays lie in the y-z plane of camera 2 and meet the wall 2000 / cos(20) mm away along x...
    pts = []
    for v in (100.0, 500.0):
        r = pose.rotate(CAM2.unproject([[399.5, v]]))[0]
        pts.append(r * 2000.0 / r[2])
    assert d == pytest.approx(np.linalg.norm(pts[0] - pts[1]), rel=1e-9)


def test_coverage_and_figure(tmp_path):
    polys = [footprint(CAM2, Pose.from_rt(np.eye(3), [x, 0.0, 500.0], "cam1", "cam2"), WALL) for x in (0, 800, 1600)]
    cov = coverage_map(polys, cell_mm=10.0)
    assert cov.counts.max() == 2  # neighbouring photos overlap
    assert cov.covered_area_mm2 == pytest.approx((1600 + 1200) * 900, rel=0.03)  # 3 x 1200 wide, 800 apart
    assert (tmp_path / "c.png").name in plot_coverage(cov, str(tmp_path / "c.png"))
    with pytest.raises(InputError):
        coverage_map([])


def test_looking_away_from_the_wall_is_an_error():
    pose = Pose.from_rt(Rotation.from_euler("y", 100, degrees=True).as_matrix(), [0.0, 0.0, 0.0], "cam1", "cam2")
    with pytest.raises(EstimationError, match="does not meet the wall"):
        footprint(CAM2, pose, WALL)
    assert wall_frame(WALL).origin_mm[2] == pytest.approx(2000.0)
