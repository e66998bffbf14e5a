"""``laserkit calibrate camera|stereo ...``: camera and stereo calibration from board images.

The ``calibrate`` group is built from :data:`CALIBRATE_SUBCOMMANDS` (the subcommands defined
here) and :data:`CALIBRATE_MODULES`: further modules, each with ``register(calibrate_sub)``
that adds one subcommand to the group -- e.g. ``laserkit.cli.cmd_calibrate_sheet`` for
``laserkit calibrate sheet``, which can reuse :func:`add_board_arguments` and
:func:`board_from_args` for the same ``--board/--square/--charuco`` options.
"""

from __future__ import annotations

import argparse
import glob
import importlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

from laserkit.cli._common import add_json_flag, emit, progress_callback
from laserkit.errors import InputError

__all__ = ["register", "add_board_arguments", "board_from_args", "expand_images", "CALIBRATE_MODULES",
           "CALIBRATE_SUBCOMMANDS"]

#: Modules that add a subcommand to ``laserkit calibrate`` (each has ``register(calibrate_sub)``).
CALIBRATE_MODULES: tuple[str, ...] = ("laserkit.cli.cmd_calibrate_sheet",)


# ---------------------------------------------------------------------------------- shared options
def add_board_arguments(p: argparse.ArgumentParser, *, required: bool = True) -> None:
    """``--board COLSxROWS`` (inner corners) or ``--charuco SQxSQ`` (squares), ``--square MM``
    (or ``MMxMM`` for squares that are not square), ``--marker``, ``--dictionary``, ``--legacy``."""
    g = p.add_mutually_exclusive_group(required=required)
    g.add_argument("--board", metavar="COLSxROWS",
                   help="chessboard: inner corners per row x per column, e.g. 9x6 (not the squares)")
    g.add_argument("--charuco", metavar="SQxSQ", help="ChArUco board: squares along x and y, e.g. 7x5")
    p.add_argument("--square", metavar="MM", required=required,
                   help="square size in mm, e.g. 25; XxY for squares printed unequal, e.g. 21.167x21.125")
    p.add_argument("--marker", metavar="MM", type=float, help="ChArUco marker size in mm")
    p.add_argument("--dictionary", default="DICT_5X5_100", help="ChArUco ArUco dictionary (default: %(default)s)")
    p.add_argument("--legacy", action="store_true",
                   help="ChArUco board printed with OpenCV < 4.6 or calib.io (their pattern for an even row count)")


def board_from_args(args: argparse.Namespace) -> Any:
    """The :class:`~laserkit.camera.boards.Chessboard` or ``CharucoBoard`` of the parsed options."""
    from laserkit.camera.boards import CharucoBoard, Chessboard, parse_board_size, parse_square_size

    sx, sy = parse_square_size(args.square)
    if args.charuco:
        nx, ny = parse_board_size(args.charuco, "--charuco")
        if args.marker is None:
            raise InputError("--charuco needs --marker MM (the side of a marker)")
        if sy is not None and sy != sx:
            raise InputError("--charuco: the squares of a ChArUco board are square; give one --square")
        return CharucoBoard(nx, ny, sx, args.marker, args.dictionary, args.legacy)
    if args.marker is not None or args.legacy:
        raise InputError("--marker and --legacy apply to --charuco boards only")
    cols, rows = parse_board_size(args.board)
    return Chessboard(cols, rows, sx, sy)


def expand_images(patterns: list[str], what: str = "IMAGES") -> list[str]:
    """File names as given; a name that does not exist but holds ``* ? [`` is expanded as a
    glob (sorted), for shells that do not expand it. An empty glob is an error."""
    out: list[str] = []
    for pat in patterns:
        if not Path(pat).exists() and any(ch in pat for ch in "*?["):
            found = sorted(glob.glob(pat))
            if not found:
                raise InputError(f"{what}: no file matches {pat!r}")
            out.extend(found)
        else:
            out.append(pat)
    if not out:
        raise InputError(f"{what}: no images given")
    return out


def _check_output(path: str, images: list[str]) -> None:
    out = Path(path).resolve()
    for im in images:
        if Path(im).resolve() == out:
            raise InputError(f"-o {path}: the output would overwrite an input image")
    if out.suffix.lower() not in (".yaml", ".yml"):
        raise InputError(f"-o {path}: expected a .yaml file")


# ---------------------------------------------------------------------------------- camera
def _register_camera(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "camera", help="calibrate a camera from images of a board",
        description="Find the board in every image, calibrate the camera (OpenCV, plumb_bob distortion), "
                    "reject images without a board or with a reprojection error far above the others, and "
                    "write a ROS camera_info YAML with the calibration statistics.")
    p.add_argument("images", nargs="+", metavar="IMAGES", help="board images (a quoted glob is expanded)")
    add_board_arguments(p)
    p.add_argument("-o", "--output", required=True, help="camera YAML to write")
    p.add_argument("--figure", metavar="PNG", help="write the residual figure (per-image bars, residual field)")
    p.add_argument("--name", default="camera", help="camera_name in the file (default: %(default)s)")
    p.add_argument("--k3", action="store_true", help="also estimate the radial term k3 (default: k3 = 0)")
    p.add_argument("--subpix-window", type=int, metavar="PX",
                   help="half-width of the cornerSubPix window (default: from the corner spacing)")
    p.add_argument("--outlier-factor", type=float, default=3.0,
                   help="reject an image whose error exceeds this many times the others' median (default: 3)")
    add_json_flag(p)
    p.set_defaults(func=run_camera)


def run_camera(args: argparse.Namespace) -> int:
    from laserkit.camera.calibration import calibrate_camera_images, residual_figure_png, save_calibration

    images = expand_images(args.images)
    _check_output(args.output, images)
    board = board_from_args(args)
    res = calibrate_camera_images(images, board, subpix_window=args.subpix_window, fix_k3=not args.k3,
                                  camera_name=args.name, outlier_factor=args.outlier_factor,
                                  on_image=progress_callback("finding the board", not args.json))
    # Everything is computed before anything is written; each file is written atomically.
    figure = residual_figure_png(res) if args.figure else None
    out = save_calibration(res, args.output)
    if figure is not None:
        from laserkit._fileio import atomic_write_bytes

        atomic_write_bytes(args.figure, figure)
    summary = res.to_dict()
    result = {
        "rms_px": summary["rms_px"],
        "images_used": summary["images_used"],
        "images_rejected": summary["images_rejected"],
        "output": str(out),
        "figure": str(args.figure) if args.figure else None,
        "rms_xy_px": summary["rms_xy_px"],
        "camera": summary["camera"],
        "std": summary["std"],
        "per_image": summary["per_image"],
        "board": board.to_dict(),
    }
    emit(args, result, _human_camera)
    return 0


def _human_camera(r: dict[str, Any]) -> str:
    c, s = r["camera"], r["std"]
    lines = [
        f"calibrated from {r['images_used']} image(s): RMS reprojection error {r['rms_px']:.3f} px",
        f"  fx {c['fx_px']:.2f} +- {s['fx_px']:.2f}  fy {c['fy_px']:.2f} +- {s['fy_px']:.2f} px",
        f"  cx {c['cx_px']:.2f} +- {s['cx_px']:.2f}  cy {c['cy_px']:.2f} +- {s['cy_px']:.2f} px",
        "  dist [k1 k2 p1 p2 k3] " + " ".join(f"{v:.5f}" for v in c["dist"]),
    ]
    worst = sorted(r["per_image"], key=lambda e: -e["rms_px"])[:3]
    lines.append("  worst images: " + ", ".join(f"{Path(e['image']).name} {e['rms_px']:.3f} px" for e in worst))
    for rej in r["images_rejected"]:
        lines.append(f"  rejected {rej['image']}: {rej['reason']}")
    lines.append(f"wrote {r['output']}" + (f" and {r['figure']}" if r["figure"] else ""))
    return "\n".join(lines)


# ---------------------------------------------------------------------------------- stereo
def _register_stereo(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "stereo", help="calibrate a stereo pair from simultaneous images of a board",
        description="Calibrate each camera on its own, then the pair (cv2.stereoCalibrate, refining the "
                    "intrinsics jointly unless --fix-intrinsics), and write the stereo YAML "
                    "(left, right, R, T_mm with p_right = R p_left + T_mm).")
    p.add_argument("--left", nargs="+", required=True, metavar="L", help="left images")
    p.add_argument("--right", nargs="+", required=True, metavar="R", help="right images, in the same order")
    add_board_arguments(p)
    p.add_argument("-o", "--output", required=True, help="stereo YAML to write")
    p.add_argument("--fix-intrinsics", action="store_true",
                   help="keep the monocular intrinsics in the stereo estimate (default: refine them jointly)")
    p.add_argument("--k3", action="store_true", help="also estimate the radial term k3 (default: k3 = 0)")
    p.add_argument("--rectified", metavar="PNG",
                   help="write the first usable pair rectified side by side with epipolar lines")
    p.add_argument("--subpix-window", type=int, metavar="PX",
                   help="half-width of the cornerSubPix window (default: from the corner spacing)")
    add_json_flag(p)
    p.set_defaults(func=run_stereo)


def run_stereo(args: argparse.Namespace) -> int:
    from laserkit.camera.stereo import calibrate_stereo_images, rectified_side_by_side, save_stereo_calibration

    lefts, rights = expand_images(args.left, "--left"), expand_images(args.right, "--right")
    if len(lefts) != len(rights):
        raise InputError(f"--left has {len(lefts)} images, --right {len(rights)}: give them in pairs")
    _check_output(args.output, lefts + rights)
    board = board_from_args(args)
    res = calibrate_stereo_images(lefts, rights, board, subpix_window=args.subpix_window,
                                  refine_intrinsics=not args.fix_intrinsics, fix_k3=not args.k3,
                                  on_image=progress_callback("finding the board", not args.json))
    view = None
    if args.rectified:
        from laserkit.images import read_image

        a, b = res.pairs_used[0]
        view = rectified_side_by_side(res.rig, read_image(a), read_image(b))
    out = save_stereo_calibration(res, args.output)
    if view is not None:
        from laserkit.images import write_image

        write_image(args.rectified, view)
    d = res.to_dict()
    result = {
        "rms_px": d["rms_px"],
        "baseline_mm": d["baseline_mm"],
        "pairs_used": d["pairs_used"],
        "output": str(out),
        "pairs_rejected": d["pairs_rejected"],
        "epipolar_error_px": d["epipolar_error_px"],
        "T_mm": d["T_mm"],
        "rotation_deg": d["rotation_deg"],
        "left_rms_px": d["left_rms_px"],
        "right_rms_px": d["right_rms_px"],
        "refine_intrinsics": d["refine_intrinsics"],
        "rectified": str(args.rectified) if args.rectified else None,
        "per_pair": d["per_pair"],
    }
    emit(args, result, _human_stereo)
    return 0


def _human_stereo(r: dict[str, Any]) -> str:
    t = r["T_mm"]
    lines = [
        f"calibrated from {r['pairs_used']} pair(s): RMS reprojection error {r['rms_px']:.3f} px, "
        f"epipolar error {r['epipolar_error_px']:.3f} px",
        f"  baseline {r['baseline_mm']:.2f} mm, T_mm [{t[0]:.2f} {t[1]:.2f} {t[2]:.2f}], "
        f"rotation {r['rotation_deg']:.3f} deg",
        f"  monocular RMS: left {r['left_rms_px']:.3f} px, right {r['right_rms_px']:.3f} px",
    ]
    for rej in r["pairs_rejected"]:
        lines.append(f"  rejected {rej['image']}: {rej['reason']}")
    lines.append(f"wrote {r['output']}" + (f" and {r['rectified']}" if r["rectified"] else ""))
    return "\n".join(lines)


#: The subcommands defined in this module, registered in this order before :data:`CALIBRATE_MODULES`.
CALIBRATE_SUBCOMMANDS: tuple[Callable[[argparse._SubParsersAction], None], ...] = (_register_camera, _register_stereo)


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("calibrate", help="calibrate cameras, stereo pairs (and laser sheets)",
                       description="Calibration from images of a chessboard or ChArUco board.")
    csub = p.add_subparsers(dest="calibrate_command", metavar="WHAT", parser_class=type(p))
    csub.required = True
    for reg in CALIBRATE_SUBCOMMANDS:
        reg(csub)
    for name in CALIBRATE_MODULES:
        importlib.import_module(name).register(csub)

