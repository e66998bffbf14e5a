"""Segmentation and measurement of pieces on synthetic height maps with exact truth."""

import numpy as np
import pytest

from laserkit.errors import InputError
from laserkit.scan.heightmap import HeightMap
from laserkit.scan.pieces import Piece, find_pieces, measure_pieces, segment_pieces, wrap_orientation
from laserkit.sim.conveyor import PieceSpec


def raster(pieces, cell=0.3, size=(160, 200), sub=5, shadow=None):
    """Height map of boxes: each cell the mean height over sub x sub samples (mixed edge cells)."""
    ny, nx = int(size[1] / cell), int(size[0] / cell)
    x0, y0 = -size[0] / 2, -size[1] / 2
    off = (np.arange(sub) + 0.5) / sub - 0.5
    xs = x0 + (np.arange(nx)[:, None] + off[None, :]).ravel() * cell
    ys = y0 + (np.arange(ny)[:, None] + off[None, :]).ravel() * cell
    X, Y = np.meshgrid(xs, ys)
    Z = np.zeros_like(X)
    for p in pieces:
        c, s = np.cos(p.angle_rad), np.sin(p.angle_rad)
        dx, dy = X - p.center_xy_mm[0], Y - p.center_xy_mm[1]
        a, b = dx * c + dy * s, -dx * s + dy * c
        inside = (np.abs(a) <= p.length_mm / 2) & (np.abs(b) <= p.width_mm / 2)
        Z = np.where(inside, np.maximum(Z, p.height_mm), Z)
    z = Z.reshape(ny, sub, nx, sub).mean(axis=(1, 3))
    valid = np.ones(z.shape, bool)
    if shadow is not None:
        valid &= ~shadow(*np.meshgrid(x0 + np.arange(nx) * cell, y0 + np.arange(ny) * cell))
    z = np.where(valid, z, np.nan)
    return HeightMap(z, valid, valid.astype(np.int32), np.zeros(z.shape, bool), x0, y0, cell)


def match(found, truth):
    out = []
    for t in truth:
        d = [np.linalg.norm(p.center_mm[:2] - np.asarray(t.center_xy_mm)) for p in found]
        out.append((found[int(np.argmin(d))], t.truth()))
    return out


def touching(fixed, new, direction_rad):
    """``new`` moved from ``fixed``'s centre along a direction until it just touches it."""
    from laserkit.sim.conveyor import rectangles_overlap

    d = np.array([np.cos(direction_rad), np.sin(direction_rad)])
    lo, hi = 0.0, 200.0
    for _ in range(50):
        mid = (lo + hi) / 2
        moved = PieceSpec(tuple(np.asarray(fixed.center_xy_mm) + mid * d), new.angle_rad, new.length_mm,
                          new.width_mm, new.height_mm, 0, new.name)
        lo, hi = (mid, hi) if rectangles_overlap(fixed.corners_xy(), moved.corners_xy()) else (lo, mid)
    return PieceSpec(tuple(np.asarray(fixed.center_xy_mm) + hi * d), new.angle_rad, new.length_mm, new.width_mm,
                     new.height_mm, 0, new.name)


def errors(p, t):
    da = (p.orientation_deg - t["orientation_deg"] + 90) % 180 - 90
    return (np.linalg.norm(p.center_mm[:2] - np.asarray(t["center_mm"][:2])),
            max(abs(p.length_mm - t["length_mm"]), abs(p.width_mm - t["width_mm"])), abs(da),
            abs(p.height_mm - t["height_mm"]))


SEPARATE = [PieceSpec((-40, -50), 0.3, 60, 30, 20, 0, "a"), PieceSpec((30, -40), -1.2, 40, 25, 8, 0, "b"),
            PieceSpec((0, 40), np.radians(0.4), 90, 35, 35, 0, "c")]


def test_better_chain_measures_separate_pieces():
    hm = raster(SEPARATE)
    found, labels = find_pieces(hm)
    assert len(found) == 3 and labels.max() == 3
    for p, t in match(found, SEPARATE):
        dc, ds, da, dh = errors(p, t)
        assert dc < 0.1 and ds < 0.2 and da < 0.2 and dh < 0.01
        assert p.length_mm >= p.width_mm and -90 < p.orientation_deg <= 90
        assert p.area_mm2 == pytest.approx(t["area_mm2"], rel=0.03)
        assert p.volume_mm3 == pytest.approx(t["volume_mm3"], rel=0.03)


def test_touching_pieces_are_separated():
    # Different heights along an edge; equal heights touching corner to edge.
    a = PieceSpec((-30, 0), 0.0, 50, 30, 20, 0, "a")
    b = PieceSpec((-30, 15 + 10), 0.0, 40, 20, 10, 0, "b")
    c = PieceSpec((45, 0), np.radians(30), 50, 26, 15, 0, "c")
    d = touching(c, PieceSpec((0, 0), np.radians(-20), 36, 20, 15, 0, "d"), np.radians(75))
    truth = [a, b, c, d]
    hm = raster(truth)
    found, _ = find_pieces(hm)
    assert len(found) == 4, [p.center_mm for p in found]
    for p, t in match(found, truth):
        dc, ds, da, dh = errors(p, t)
        assert dc < 0.4 and ds < 0.6 and da < 0.6 and dh < 0.05, (t["name"], dc, ds, da, dh)
    # The published chain merges touching pieces.
    paper, _ = find_pieces(hm, "paper")
    assert len(paper) < 4


def test_occluded_side_is_flagged_and_still_measured():
    p = PieceSpec((0, 0), np.radians(10), 60, 30, 30, 0, "p")
    # The camera does not see the belt just beyond the piece's +y side (cells whose centre is past
    # the edge line y = tan(10 deg) x + 15 / cos(10 deg), over 12 mm).
    edge = lambda x: np.tan(np.radians(10)) * x + 15 / np.cos(np.radians(10))  # noqa: E731
    hm = raster([p], shadow=lambda x, y: (y > edge(x)) & (y < edge(x) + 12) & (np.abs(x) < 35))
    found, _ = find_pieces(hm)
    assert len(found) == 1
    dc, ds, da, dh = errors(found[0], p.truth())
    assert dc < 0.3 and ds < 0.5 and da < 0.5
    assert found[0].occluded_fraction > 0.1


def test_piece_cut_by_the_scan_edge_is_flagged():
    # A piece half outside the scanned area (the map's bottom edge at y = -100).
    cut = PieceSpec((0, -100), 0.2, 50, 30, 10, 0, "cut")
    found, _ = find_pieces(raster([cut, SEPARATE[2]]))
    assert sorted(p.at_border for p in found) == [False, True]
    assert not any(p.at_border for p in find_pieces(raster(SEPARATE))[0])


def test_paper_chain_is_coarser_but_finds_separate_pieces():
    hm = raster(SEPARATE)
    found, _ = find_pieces(hm, "paper")
    assert len(found) == 3
    for p, t in match(found, SEPARATE):
        dc, ds, da, dh = errors(p, t)
        assert dc < 1.0 and ds < 4.0 and da < 2.0
    same = measure_pieces(hm, segment_pieces(hm)[0], "paper")
    assert len(same) == 3


def test_piece_validation_and_helpers():
    assert wrap_orientation(np.pi) == pytest.approx(0.0)
    assert wrap_orientation(-np.pi / 2) == pytest.approx(np.pi / 2)
    assert wrap_orientation(3 * np.pi / 4) == pytest.approx(-np.pi / 4)
    with pytest.raises(InputError, match="length_mm"):
        Piece(np.zeros(3), 0.0, 10, 20, 5, 200, 1000)
    with pytest.raises(InputError, match="orientation"):
        Piece(np.zeros(3), 2.0, 20, 10, 5, 200, 1000)
    with pytest.raises(InputError, match="not finite"):
        Piece(np.zeros(3), 0.0, np.nan, 10, 5, 200, 1000)
    d = Piece(np.zeros(3), 0.5, 20, 10, 5, 200, 1000).to_dict()
    assert {"center_mm", "orientation_deg", "length_mm", "width_mm", "height_mm", "area_mm2", "volume_mm3"} <= set(d)
    hm = raster([])
    assert find_pieces(hm)[0] == [] and find_pieces(hm, "paper")[0] == []
    with pytest.raises(InputError, match="method"):
        find_pieces(hm, "magic")
