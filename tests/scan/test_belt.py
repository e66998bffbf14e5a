"""Belt calibration from a board riding on the belt, against the rendered truth."""

import numpy as np
import pytest

from laserkit.camera.boards import Chessboard
from laserkit.errors import EstimationError, InputError
from laserkit.geometry import Pose
from laserkit.scan.belt import belt_frame_from_board, calibrate_belt
from laserkit.sim import Lighting, Scene, SceneCamera, Sensor, chessboard_surface, render
from laserkit.sim.conveyor import ConveyorRig

BOARD = Chessboard(7, 5, 12.0)
#: Board frame on the belt: x along belt x, z into the board (down), so y along -belt y.
R_BOARD = np.array([[1.0, 0, 0], [0, -1, 0], [0, 0, -1]])


def view(rig, travel_mm, seed):
    origin = np.array([-36.0, -20.0 + travel_mm + 24.0, 0.0])
    surf = chessboard_surface(Pose.from_rt(R_BOARD, origin, "world", "board"), BOARD.pattern_size, 12.0,
                              margin_mm=6.0, name="board")
    sc = Scene((SceneCamera("cam", rig.camera, rig.world_from_cam),), (surf,), (), Lighting(0.015),
               Sensor(mono=True, saturation_mw_mm2=0.02), seed)
    return render(sc).image, origin


@pytest.fixture(scope="module")
def views():
    rig = ConveyorRig.design(120.0)
    (a, o), (b, _) = view(rig, 0.0, 1), view(rig, 30.0, 2)
    return rig, a, b, o


def test_belt_frame_and_step_match_truth(views):
    rig, a, b, origin = views
    res = calibrate_belt(a, b, rig.camera, BOARD, counts=600)
    assert res.mm_per_count == pytest.approx(30.0 / 600, rel=2e-3)
    assert abs(res.out_of_plane_mm) < 0.1 and res.rotation_deg < 0.1
    # The true cam_from_belt, with the belt origin moved to the board's first corner.
    true = rig.camera_from_belt @ Pose.from_rt(np.eye(3), origin, "belt", "belt")
    dt, dr = res.camera_from_belt.distance_to(true.renamed(dst="cam", src="belt"))
    assert dt < 0.3 and np.degrees(dr) < 0.1
    assert set(res.to_dict()) >= {"camera_from_belt", "mm_per_count"}


def test_belt_calibration_errors(views):
    rig, a, b, _ = views
    with pytest.raises(InputError, match="counts"):
        calibrate_belt(a, b, rig.camera, BOARD, counts=0)
    with pytest.raises(EstimationError, match="moved by only"):
        calibrate_belt(a, a, rig.camera, BOARD, counts=10)
    with pytest.raises(EstimationError, match="along the belt normal"):
        belt_frame_from_board(Pose.identity("cam", "board"), [0, 0, 1])
