"""Point clouds and PLY files."""

import numpy as np
import pytest

from laserkit.errors import InputError
from laserkit.scan.cloud import PointCloud, read_ply, write_ply


@pytest.mark.parametrize("binary", [True, False])
def test_ply_round_trip(tmp_path, binary, rng):
    pts = rng.uniform(-100, 100, (500, 3))
    c = PointCloud(pts, rng.integers(0, 1000, 500), rng.integers(0, 640, 500), rng.uniform(0, 255, 500))
    p = write_ply(tmp_path / "c.ply", c, binary=binary)
    got = read_ply(p)
    assert len(got) == 500
    np.testing.assert_allclose(got.points_mm, pts, atol=1e-4 if binary else 1e-5 * 100)
    np.testing.assert_array_equal(got.frame, c.frame)
    np.testing.assert_array_equal(got.column, c.column)
    np.testing.assert_allclose(got.intensity, c.intensity, atol=1e-3)


def test_ply_of_bare_points_and_empty(tmp_path):
    got = read_ply(write_ply(tmp_path / "a.ply", np.eye(3)))
    np.testing.assert_allclose(got.points_mm, np.eye(3))
    assert (got.frame == -1).all()
    assert len(read_ply(write_ply(tmp_path / "e.ply", np.zeros((0, 3))))) == 0


def test_ply_errors(tmp_path):
    with pytest.raises(InputError, match="not found"):
        read_ply(tmp_path / "none.ply")
    (tmp_path / "x.ply").write_bytes(b"hello")
    with pytest.raises(InputError, match="x.ply: not a PLY"):
        read_ply(tmp_path / "x.ply")
    p = write_ply(tmp_path / "t.ply", np.ones((10, 3)))
    data = p.read_bytes()
    (tmp_path / "t2.ply").write_bytes(data[:-20])
    with pytest.raises(InputError, match="truncated"):
        read_ply(tmp_path / "t2.ply")
    (tmp_path / "n.ply").write_bytes(b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nend_header\n1\n")
    with pytest.raises(InputError, match="x, y, z"):
        read_ply(tmp_path / "n.ply")
    with pytest.raises(InputError, match=r"\(N, 3\)"):
        PointCloud(np.zeros((3, 2)), np.zeros(3), np.zeros(3), np.zeros(3))
    with pytest.raises(InputError, match="NaN"):
        PointCloud.from_points([[np.nan, 0, 0]])
