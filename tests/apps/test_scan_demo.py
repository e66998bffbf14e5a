"""Matching measured pieces to the truth (used by the demo and bench_scan)."""

import numpy as np

from laserkit.apps.scan_demo import compare_pieces
from laserkit.scan.pieces import Piece


def piece(x, y, deg, L, W, H):
    return Piece(np.array([x, y, H / 2]), np.radians(deg), L, W, H, L * W, L * W * H)


TRUTH = [{"name": "a", "center_mm": [0, 0, 5], "orientation_deg": 10, "length_mm": 40, "width_mm": 20, "height_mm": 10},
         {"name": "b", "center_mm": [60, 0, 5], "orientation_deg": -80, "length_mm": 30, "width_mm": 20,
          "height_mm": 10},
         {"name": "c", "center_mm": [0, 60, 5], "orientation_deg": 0, "length_mm": 30, "width_mm": 20,
          "height_mm": 10}]


def test_compare_pieces_counts_and_errors():
    measured = [piece(0.1, 0.0, 10.2, 40.3, 20.0, 10.0), piece(60, 0, -79.6, 30, 20, 10.1),
                piece(-5, 60, 0, 10, 10, 10), piece(5, 60, 0, 10, 10, 10),                    # c split in two
                piece(0, -200, 0, 10, 5, 3)]                                                   # spurious
    c = compare_pieces(measured, TRUTH)
    assert (c["truth"], c["measured"], c["missed"], c["split"], c["merged"], c["spurious"]) == (3, 5, 0, 1, 0, 1)
    assert len(c["errors"]) == 2
    e = {x["name"]: x for x in c["errors"]}
    assert abs(e["a"]["center_mm"] - 0.1) < 1e-9 and abs(e["a"]["size_mm"] - 0.3) < 1e-9
    assert abs(e["a"]["orientation_deg"] - 0.2) < 1e-6 and abs(e["b"]["orientation_deg"] - 0.4) < 1e-6
    assert abs(c["max_height_mm"] - 0.1) < 1e-9


def test_compare_pieces_merged_and_missed():
    # A measured piece whose centre lies in two (overlapping) true footprints: merged.
    truth = [dict(TRUTH[0]), dict(TRUTH[0], name="a2", center_mm=[5, 0, 5])]
    c = compare_pieces([piece(2.5, 0, 10, 45, 20, 10)], truth)
    assert c["merged"] == 1 and c["errors"] == []
    c = compare_pieces([], TRUTH)
    assert c["missed"] == 3 and np.isnan(c["max_center_mm"])
