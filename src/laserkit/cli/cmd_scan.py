"""``laserkit scan DIR``: pieces on the belt from a scan folder (``scan.yaml`` + frames).

JSON (``--json``): ``{"pieces": [{"center_mm", "orientation_deg", "length_mm", "width_mm",
"height_mm", "area_mm2", "volume_mm3", "corners_mm", "occluded_fraction", "label", "at_border"}],
"frames": n,
"points": m, "skipped_frames": [{"frame", "reason"}], "method", "heightmap": {...}, "timings_s",
"ply", "figure", "cloud_figure"}``. Exit codes: 2 bad input (manifest key, frame size, sheet
outside the view), 3 no laser line / no frame readable.
"""

from __future__ import annotations

import argparse
from typing import Any

from laserkit.cli._common import add_json_flag, emit

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "scan", help="measure the pieces of a laser-profiler scan folder",
        description="Read scan.yaml and its frames, triangulate the laser line of every frame, build the height "
                    "map and measure each piece: centre (belt frame at the first frame, z = half the height), "
                    "orientation of the long axis from belt x (CCW, degrees), length >= width, height. Corrupt "
                    "or missing frames are skipped and reported.")
    p.add_argument("dir", metavar="DIR", help="scan folder (or its scan.yaml)")
    p.add_argument("--ply", metavar="PLY", help="write the point cloud (belt frame at frame 0, mm)")
    p.add_argument("--ascii", action="store_true", help="write the PLY as text instead of binary")
    p.add_argument("--method", choices=("better", "paper"), default="better",
                   help="piece measurement chain (default: %(default)s; paper = the published Hough chain)")
    p.add_argument("--figure", metavar="PNG", help="height map with each piece's outline, centre and axes")
    p.add_argument("--cloud-figure", metavar="PNG", help="3D view of the point cloud")
    p.add_argument("--cell-mm", type=float, help="height-map cell (default: from the pixel footprint and the step)")
    p.add_argument("--min-height-mm", type=float, default=2.0,
                   help="a piece stands at least this high above the belt (default: %(default)s)")
    p.add_argument("--fill-holes-mm2", type=float, metavar="AREA",
                   help="inpaint height-map holes up to this area before segmenting (default: none)")
    add_json_flag(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from laserkit.errors import InputError
    from laserkit.scan.pipeline import scan_folder

    for opt, val in (("--ply", args.ply), ("--figure", args.figure), ("--cloud-figure", args.cloud_figure)):
        if val is not None and not val.lower().endswith(".ply" if opt == "--ply" else ".png"):
            raise InputError(f"{opt} {val}: expected a {'.ply' if opt == '--ply' else '.png'} file")
    res = scan_folder(args.dir, method=args.method, cell_mm=args.cell_mm, min_height_mm=args.min_height_mm,
                      fill_holes_mm2=args.fill_holes_mm2)
    out: dict[str, Any] = res.to_dict()
    figs = []
    if args.figure:
        from laserkit.scan.figures import heightmap_figure_png

        figs.append((args.figure, heightmap_figure_png(res)))
    if args.cloud_figure:
        from laserkit.scan.figures import cloud_figure_png

        figs.append((args.cloud_figure, cloud_figure_png(res)))
    if args.ply:
        from laserkit.scan.cloud import write_ply

        write_ply(args.ply, res.cloud, binary=not args.ascii)
    for path, png in figs:
        from laserkit.scan.figures import save_figure

        save_figure(png, path)
    out["ply"] = args.ply
    out["figure"] = args.figure
    out["cloud_figure"] = args.cloud_figure
    emit(args, out, _human)
    return 0


def _human(r: dict[str, Any]) -> str:
    lines = [f"{len(r['pieces'])} piece(s) in {r['frames']} frame(s), {r['points']} points "
             f"({r['method']} method, cell {r['heightmap']['cell_mm']:.3f} mm)"]
    lines.append(f"  {'#':>2} {'x_mm':>8} {'y_mm':>8} {'z_mm':>6} {'angle_deg':>9} {'L_mm':>7} {'W_mm':>7} "
                 f"{'H_mm':>6}")
    for i, p in enumerate(r["pieces"]):
        c = p["center_mm"]
        lines.append(f"  {i:>2} {c[0]:8.2f} {c[1]:8.2f} {c[2]:6.2f} {p['orientation_deg']:9.2f} "
                     f"{p['length_mm']:7.2f} {p['width_mm']:7.2f} {p['height_mm']:6.2f}")
    for i, p in enumerate(r["pieces"]):
        if p.get("at_border"):
            lines.append(f"  piece {i} reaches the edge of the scanned area: not seen whole")
    for s in r["skipped_frames"]:
        lines.append(f"  skipped {s['frame']}: {s['reason']}")
    for key in ("ply", "figure", "cloud_figure"):
        if r.get(key):
            lines.append(f"wrote {r[key]}")
    return "\n".join(lines)
