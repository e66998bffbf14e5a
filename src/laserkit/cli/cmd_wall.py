"""``laserkit wall map``: where camera 2's photo lies on the wall, coverage, lengths on the wall."""

from __future__ import annotations

import argparse
import json
from pathlib import Path
from typing import Any

from laserkit.cli._common import add_json_flag, emit


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("wall", help="map camera 2's photos onto the wall (inspect)",
                       description="Map camera 2's photos onto the wall from objective-view results.")
    s = p.add_subparsers(dest="wall_command", metavar="ACTION")
    s.required = True
    m = s.add_parser("map", help="footprints of camera 2's photos on the wall, coverage, pixel distances",
                     description="Read one or more objective-view results (the JSON of 'laserkit pose objective "
                                 "--json', one object per file or per line) and map camera 2's image onto the wall.")
    m.add_argument("poses", nargs="+", help="JSON files of 'laserkit pose objective --json' results")
    m.add_argument("--camera2", required=True, help="camera 2's YAML or preset")
    m.add_argument("--pixels", type=float, nargs=4, metavar=("U1", "V1", "U2", "V2"),
                   help="two pixels of camera 2's image: their distance on the wall (a crack's length), "
                        "for the first pose")
    m.add_argument("--cell-mm", type=float, default=5.0, help="coverage grid cell, mm (default: %(default)s)")
    m.add_argument("--figure", help="coverage figure (PNG)")
    add_json_flag(m)
    m.set_defaults(func=run_map)


def _load_poses(paths: list[str]) -> list[tuple[str, Any, Any]]:
    import numpy as np

    from laserkit.errors import InputError
    from laserkit.geometry import Plane, Pose

    out = []
    for path in paths:
        p = Path(path)
        try:
            text = p.read_text(encoding="utf-8")
        except OSError as exc:
            raise InputError(f"{p}: cannot read: {exc}") from None
        docs = []
        try:
            docs = [json.loads(text)]
        except json.JSONDecodeError:
            for k, line in enumerate(text.splitlines()):
                if line.strip():
                    try:
                        docs.append(json.loads(line))
                    except json.JSONDecodeError as exc:
                        raise InputError(f"{p}: line {k + 1}: not JSON: {exc.msg}") from None
        for k, d in enumerate(docs):
            where = f"{p}" + (f" [{k}]" if len(docs) > 1 else "")
            if not isinstance(d, dict):
                raise InputError(f"{where}: expected a JSON object")
            for key in ("cam1_from_cam2", "plane"):
                if key not in d:
                    raise InputError(f"{where}: missing key '{key}'")
            pose = Pose.from_list(d["cam1_from_cam2"], "cam1", "cam2", name=f"{where}: cam1_from_cam2")
            pl = d["plane"]
            if not isinstance(pl, dict) or "normal" not in pl or "distance_mm" not in pl:
                raise InputError(f"{where}: key 'plane' must hold 'normal' and 'distance_mm'")
            out.append((where, pose, Plane(np.asarray(pl["normal"], float), float(pl["distance_mm"]), "cam1")))
    return out


def run_map(args: argparse.Namespace) -> int:
    from laserkit.cli._inputs import camera_arg
    from laserkit.markers.mapping import coverage_map, footprint, pixel_distance_mm, plot_coverage

    cam2 = camera_arg(args.camera2, "cam2")
    poses = _load_poses(args.poses)
    polys = [footprint(cam2, pose, plane) for _, pose, plane in poses]
    cov = coverage_map(polys, args.cell_mm)
    out: dict[str, Any] = {
        "footprints": [{"pose": w, "polygon_mm": p.tolist(), "area_mm2": float(_area(p))}
                       for (w, _, _), p in zip(poses, polys, strict=True)],
        "covered_area_mm2": cov.covered_area_mm2,
    }
    if args.pixels:
        _, pose, plane = poses[0]
        out["pixel_distance_mm"] = pixel_distance_mm(cam2, pose, plane, args.pixels[:2], args.pixels[2:])
    if args.figure:
        out["figure"] = plot_coverage(cov, args.figure)

    def human(r: dict[str, Any]) -> str:
        lines = [f"{len(r['footprints'])} photo(s), covered {r['covered_area_mm2'] / 1e6:.4f} m^2"]
        for f in r["footprints"]:
            lines.append(f"  {f['pose']}: footprint {f['area_mm2'] / 1e6:.4f} m^2")
        if "pixel_distance_mm" in r:
            lines.append(f"distance on the wall between the two pixels: {r['pixel_distance_mm']:.2f} mm")
        return "\n".join(lines)

    emit(args, out, human)
    return 0


def _area(poly: Any) -> float:
    x, y = poly[:, 0], poly[:, 1]
    return 0.5 * abs(float((x * (y[1:].tolist() + [y[0]])).sum() - (y * (x[1:].tolist() + [x[0]])).sum()))
