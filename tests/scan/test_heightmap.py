"""Height maps from points: binning, holes, gap closing, hole filling."""

import numpy as np
import pytest

from laserkit.errors import EstimationError, InputError
from laserkit.scan.heightmap import HeightMap, build_heightmap, choose_cell_mm, fill_holes


def grid_points(step=0.25, jitter=0.05, seed=0):
    """A belt (z = 0) 60 x 60 mm with a 20 x 10 mm box of 15 mm at the centre, and a shadow
    (no points) beside the box."""
    g = np.random.default_rng(seed)
    x, y = np.meshgrid(np.arange(-30, 30, step), np.arange(-30, 30, step))
    x = x + g.uniform(-jitter, jitter, x.shape)
    y = y + g.uniform(-jitter, jitter, y.shape)
    z = np.where((np.abs(x) < 10) & (np.abs(y) < 5), 15.0, 0.0)
    keep = ~((y > 5) & (y < 10) & (np.abs(x) < 10))   # the occlusion shadow
    return np.column_stack([x[keep], y[keep], z[keep]])


def test_heightmap_matches_truth_and_marks_holes():
    hm = build_heightmap(grid_points(), 0.3)
    assert hm.cell_mm == 0.3
    xy = np.meshgrid(hm.x_mm, hm.y_mm)
    box = (np.abs(xy[0]) < 9.5) & (np.abs(xy[1]) < 4.5)
    assert np.allclose(hm.z_mm[box], 15.0)
    belt = (np.abs(xy[0]) > 11) & (np.abs(xy[1]) < 25)
    assert np.allclose(hm.z_mm[belt & hm.valid], 0.0)
    shadow = (xy[1] > 5.5) & (xy[1] < 9.5) & (np.abs(xy[0]) < 9.5)
    assert not hm.valid[shadow].any() and np.isnan(hm.z_mm[shadow]).all()
    assert hm.holes()[shadow].all()
    # Cells are aligned to multiples of the cell size.
    assert abs(hm.x0_mm / 0.3 - round(hm.x0_mm / 0.3)) < 1e-9


def test_gridding_gaps_are_closed_but_marked():
    pts = grid_points(step=0.3, jitter=0.2)
    hm = build_heightmap(pts, 0.3)
    raw = build_heightmap(pts, 0.3, close_gaps=False)
    assert raw.holes().sum() > hm.holes().sum()
    assert hm.filled.any() and not hm.count[hm.filled].any()
    assert np.isfinite(hm.z_mm[hm.filled]).all()


def test_fill_holes_only_when_asked():
    hm = build_heightmap(grid_points(), 0.3)
    assert not fill_holes(hm, max_area_mm2=1.0).filled[hm.holes()].all()
    f = fill_holes(hm)
    assert f.valid[hm.holes()].all() and f.filled[hm.holes()].all()
    assert np.isfinite(f.z_mm[f.valid]).all()


def test_choose_cell_and_errors():
    assert choose_cell_mm([0.25, 0.29, np.nan], np.arange(10) * 0.26) == pytest.approx(0.29)
    assert choose_cell_mm([0.2], [0.0, 0.5, 1.2]) == pytest.approx(0.7)
    with pytest.raises(EstimationError):
        choose_cell_mm([np.nan], [0.0])
    with pytest.raises(InputError, match=r"\(N, 3\)"):
        build_heightmap(np.zeros((4, 2)), 0.3)
    with pytest.raises(EstimationError, match="no points"):
        build_heightmap(np.zeros((0, 3)), 0.3)
    with pytest.raises(InputError, match="valid"):
        HeightMap(np.zeros((2, 2)), np.zeros((2, 2), bool), np.zeros((2, 2)), np.zeros((2, 2), bool), 0, 0, 1.0)
