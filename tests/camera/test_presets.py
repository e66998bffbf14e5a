import pytest

from laserkit.camera import (
    camera_preset,
    focal_px,
    inspect_camera,
    mono_camera,
    pixel_footprint_mm,
    webcam_camera,
    working_distance_mm,
)
from laserkit.errors import InputError


def test_inspect_camera_matches_published_field_of_view():
    cam = inspect_camera()
    assert (cam.width, cam.height) == (2592, 1944)
    h, v = cam.fov_deg
    assert h == pytest.approx(40.8, abs=0.05)
    assert v == pytest.approx(31.2, abs=0.05)
    # f = 12 mm over ~3.45 um pixels.
    assert cam.fx * 3.45e-3 == pytest.approx(12.0, rel=0.01)


def test_webcam_and_mono():
    w = webcam_camera()
    assert (w.width, w.height) == (640, 480)
    m = mono_camera()
    assert m.fx == pytest.approx(4.0 / 5.6e-3)
    assert focal_px(4.0, 5.6) == pytest.approx(714.2857, rel=1e-6)


def test_working_distance_formula():
    # FL 4 mm, sensor 3.584 x 2.688 mm (640x480 at 5.6 um), object 150 x 100 mm.
    wd = working_distance_mm(4.0, (150.0, 100.0), (3.584, 2.688))
    assert wd == pytest.approx(4.0 * max(153.584 / 3.584, 102.688 / 2.688))
    with pytest.raises(InputError):
        working_distance_mm(0.0, (1, 1), (1, 1))


def test_pixel_footprint():
    cam = mono_camera()
    fx, fy = pixel_footprint_mm(cam, 400.0)
    assert fx == pytest.approx(400 * 5.6e-3 / 4.0)
    with pytest.raises(InputError):
        pixel_footprint_mm(cam, -1)


def test_unknown_preset():
    with pytest.raises(InputError, match="unknown camera preset"):
        camera_preset("nikon")
    assert camera_preset("mono-640").width == 640
