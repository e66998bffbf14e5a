"""``laserkit calibrate sheet IMAGES... --camera cam.yaml --board 11x7 --square 21.167 -o sheet.yaml``.

The laser sheet's plane from images of a board crossed by the laser line
(:func:`laserkit.triangulation.sheet.calibrate_sheet`). JSON (``--json``): ``{"plane": {"normal",
"distance_mm"}, "rms_mm", "points", "images_used", "output", "images_rejected", "normal_std_deg",
"distance_std_mm", "offset_std_at_centroid_mm", "centroid_mm", "covariance", "threshold_mm",
"per_image"}``. Exit codes: 2 bad input, 3 the plane could not be estimated.
"""

from __future__ import annotations

import argparse
from typing import Any

from laserkit.cli._common import add_json_flag, emit, progress_callback
from laserkit.cli.cmd_calibrate import add_board_arguments, board_from_args, expand_images

__all__ = ["register", "run"]


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "sheet", help="calibrate a laser sheet from images of a board crossed by the laser line",
        description="Find the board in every image, take its pose from the calibrated camera, back-project the "
                    "laser line's pixels on the board onto the board's plane and fit the sheet's plane to all "
                    "images' points (RANSAC, SVD refit). Writes the sheet YAML (normal, distance_mm; camera "
                    "frame) with its RMS residual and uncertainty.")
    p.add_argument("images", nargs="+", metavar="IMAGES", help="board images with the laser line (a quoted glob "
                                                               "is expanded)")
    p.add_argument("--camera", required=True, metavar="YAML", help="camera file (laserkit calibrate camera)")
    add_board_arguments(p)
    p.add_argument("-o", "--output", required=True, help="sheet YAML to write")
    p.add_argument("--color", choices=("auto", "red", "green", "gray"), default="auto",
                   help="laser colour: red = red minus green of colour images (default: %(default)s)")
    p.add_argument("--threshold-mm", type=float, help="RANSAC inlier distance (default: 3 robust sigmas)")
    p.add_argument("--margin-squares", type=float, default=1.0,
                   help="board area used: the inner corners grown by this many squares (default: %(default)s)")
    add_json_flag(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from pathlib import Path

    from laserkit.camera import load_camera
    from laserkit.errors import InputError
    from laserkit.triangulation.sheet import calibrate_sheet, save_sheet

    images = expand_images(args.images)
    out = Path(args.output)
    if out.suffix.lower() not in (".yaml", ".yml"):
        raise InputError(f"-o {args.output}: expected a .yaml file")
    if any(Path(im).resolve() == out.resolve() for im in images):
        raise InputError(f"-o {args.output}: the output would overwrite an input image")
    if args.threshold_mm is not None and not args.threshold_mm > 0:
        raise InputError(f"--threshold-mm: expected a positive distance, got {args.threshold_mm}")
    camera = load_camera(args.camera)
    board = board_from_args(args)
    res = calibrate_sheet(images, camera, board, color=args.color, threshold_mm=args.threshold_mm,
                          margin_squares=args.margin_squares,
                          on_image=progress_callback("finding board and line", not args.json))
    path = save_sheet(res, out)
    d = res.to_dict()
    result = {"plane": d["plane"], "rms_mm": d["rms_mm"], "points": d["points"], "images_used": d["images_used"],
              "output": str(path), "images_rejected": d["images_rejected"], "normal_std_deg": d["normal_std_deg"],
              "distance_std_mm": d["distance_std_mm"], "offset_std_at_centroid_mm": d["offset_std_at_centroid_mm"],
              "centroid_mm": d["centroid_mm"], "covariance": d["covariance"], "covariance_noise": d["covariance_noise"],
              "threshold_mm": d["threshold_mm"],
              "per_image": d["per_image"]}
    emit(args, result, _human)
    return 0


def _human(r: dict[str, Any]) -> str:
    n = r["plane"]["normal"]
    lines = [f"sheet from {r['images_used']} image(s), {r['points']} points: RMS residual {r['rms_mm']:.3f} mm",
             f"  normal [{n[0]:.5f} {n[1]:.5f} {n[2]:.5f}] +- {r['normal_std_deg']:.3f} deg, "
             f"distance {r['plane']['distance_mm']:.3f} +- {r['distance_std_mm']:.3f} mm "
             f"(+- {r['offset_std_at_centroid_mm']:.3f} mm where the boards were)"]
    for rej in r["images_rejected"]:
        lines.append(f"  rejected {rej['image']}: {rej['reason']}")
    lines.append(f"wrote {r['output']}")
    return "\n".join(lines)
