"""The pickcell scan in ``laserkit demo``: a rendered conveyor scan of cork slabs (two of them
touching), measured with both chains and compared with the truth.

For speed the demo renders the profiler camera at half resolution (320x240, the same field of
view: 0.51-0.6 mm per pixel on the belt) with a 0.6 mm step; ``benchmarks/bench_scan.py`` runs
the full 640x480 camera (docs/scan.md).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np

from laserkit.apps.demo import DemoResult

__all__ = ["run_demo", "compare_pieces"]


def compare_pieces(pieces: Any, truth: list[dict[str, Any]]) -> dict[str, Any]:
    """Match measured pieces to the truth (a measured centre inside a true footprint) and collect
    the errors of one-to-one matches: centre (xy, mm), size (max of length and width, mm),
    orientation (deg, modulo 180), height (mm); ``missed``, ``split`` (one truth, several
    measured), ``merged`` (one measured piece over several truths), ``spurious``."""
    from laserkit.sim.conveyor import PieceSpec

    specs = [PieceSpec(tuple(t["center_mm"][:2]), np.radians(t["orientation_deg"]), t["length_mm"], t["width_mm"],
                       t["height_mm"]) for t in truth]
    inside = np.zeros((len(truth), len(pieces)), bool)
    for i, s in enumerate(specs):
        c, sn = np.cos(s.angle_rad), np.sin(s.angle_rad)
        for j, p in enumerate(pieces):
            d = np.asarray(p.center_mm[:2]) - np.asarray(s.center_xy_mm)
            inside[i, j] = abs(d @ [c, sn]) <= s.length_mm / 2 and abs(d @ [-sn, c]) <= s.width_mm / 2
    per_truth, per_meas = inside.sum(axis=1), inside.sum(axis=0)
    out: dict[str, Any] = {"truth": len(truth), "measured": len(pieces), "missed": int((per_truth == 0).sum()),
                           "split": int((per_truth > 1).sum()), "merged": int((per_meas > 1).sum()),
                           "spurious": int((per_meas == 0).sum()), "errors": []}
    for i, t in enumerate(truth):
        js = np.flatnonzero(inside[i])
        if js.size != 1 or per_meas[js[0]] != 1:
            continue
        p = pieces[int(js[0])]
        out["errors"].append({
            "name": t.get("name", str(i)),
            "center_mm": float(np.linalg.norm(np.asarray(p.center_mm[:2]) - np.asarray(t["center_mm"][:2]))),
            "size_mm": float(max(abs(p.length_mm - t["length_mm"]), abs(p.width_mm - t["width_mm"]))),
            "orientation_deg": float(abs((p.orientation_deg - t["orientation_deg"] + 90.0) % 180.0 - 90.0)),
            "height_mm": float(abs(p.height_mm - t["height_mm"])),
        })
    for key in ("center_mm", "size_mm", "orientation_deg", "height_mm"):
        vals = [e[key] for e in out["errors"]]
        out[f"max_{key}"] = max(vals) if vals else float("nan")
    return out


def run_demo(out_dir: Path, seed: int = 0) -> DemoResult:
    from laserkit.camera import mono_camera
    from laserkit.scan.figures import heightmap_figure_png, save_figure
    from laserkit.scan.pipeline import scan_folder
    from laserkit.scan.simulate import simulate_scan
    from laserkit.sim.conveyor import ConveyorRig, random_pieces

    out = Path(out_dir)
    rig = ConveyorRig.design(120.0, camera=mono_camera("profiler").scaled(0.5))
    pieces = random_pieces(seed, 4, touching=1, x_range_mm=(-75.0, 75.0), y_range_mm=(-125.0, -15.0))
    truth = simulate_scan(out / "scan", pieces, rig=rig, step_mm=0.6, seed=seed)["pieces"]
    summary: dict[str, Any] = {"frames": 0}
    files = []
    for method in ("better", "paper"):
        res = scan_folder(out / "scan", method=method)
        cmp = compare_pieces(res.pieces, truth)
        summary["frames"] = res.frames
        summary[method] = {k: v for k, v in cmp.items() if k != "errors"}
        f = save_figure(heightmap_figure_png(res, truth=truth), out / f"scan_{method}.png")
        files.append(str(f))
    b = summary["better"]
    ok = (b["missed"] == b["split"] == b["merged"] == 0 and b["max_center_mm"] < 1.0 and b["max_size_mm"] < 1.5
          and b["max_orientation_deg"] < 1.0)
    p = summary["paper"]
    headline = (f"{b['truth']} slabs, {summary['frames']} frames (320x240): better max errors centre "
                f"{b['max_center_mm']:.2f} mm, size {b['max_size_mm']:.2f} mm, angle {b['max_orientation_deg']:.2f} "
                f"deg; paper: {p['measured']} found, {p['missed']} missed, size {p['max_size_mm']:.2f} mm")
    return DemoResult("pickcell-scan", ok, summary, headline, files)
