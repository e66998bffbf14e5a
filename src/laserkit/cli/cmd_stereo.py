"""``laserkit stereo locate|live``: the laser dot's 3D position from a stereo pair (left camera frame, mm)."""

from __future__ import annotations

import argparse
import sys
from typing import TYPE_CHECKING, Any

from laserkit.cli._common import add_json_flag, emit

if TYPE_CHECKING:
    from laserkit.apps.track import DetectOptions


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("stereo", help="locate a laser dot in 3D with a calibrated stereo pair",
                       description="Find a laser dot in a stereo pair, check that the two detections agree with the "
                                   "epipolar geometry and triangulate it (left camera frame, mm).")
    ssub = p.add_subparsers(dest="stereo_command", metavar="SUBCOMMAND", parser_class=type(p))
    ssub.required = True

    loc = ssub.add_parser("locate", help="the dot's 3D position from one pair of images",
                          description="Triangulate the laser dot seen in LEFT and RIGHT. Output: point_mm (left "
                                      "camera frame), left_px / right_px, reprojection_error_px (RMS of both images), "
                                      "epipolar_distance_px, std_mm and covariance_mm2 (predicted from the pixel "
                                      "noise), range_mm. Exit 2 on unreadable input, 3 when there is no dot in an "
                                      "image or the two detections are not the same dot.")
    loc.add_argument("left", metavar="LEFT", help="left image")
    loc.add_argument("right", metavar="RIGHT", help="right image")
    _common(loc)
    add_json_flag(loc)
    loc.set_defaults(func=run_locate)

    live = ssub.add_parser("live", help="the dot's 3D position at frame rate from two cameras or video files",
                           description="Read two cv2.VideoCapture sources (camera indices or video files) and "
                                       "print the dot's 3D position for every pair: one JSON line per frame with "
                                       "--json (frames without a dot give ok=false and the reason). Stops at the end "
                                       "of a file, after --frames pairs, or on Ctrl-C; a summary goes to stderr.")
    live.add_argument("--left", required=True, metavar="SRC", help="left camera index or video file")
    live.add_argument("--right", required=True, metavar="SRC", help="right camera index or video file")
    live.add_argument("--frames", type=int, default=None, metavar="N", help="stop after N pairs")
    _common(live)
    add_json_flag(live)
    live.set_defaults(func=run_live)


def _common(p: argparse.ArgumentParser) -> None:
    p.add_argument("--stereo", required=True, metavar="STEREO.yaml", help="stereo calibration file")
    p.add_argument("--method", choices=("template", "hsv", "excess"), default="template",
                   help="dot detector (default: %(default)s)")
    p.add_argument("--color", choices=("green", "red"), default="green", help="laser colour (default: %(default)s)")
    p.add_argument("--template-radius-px", type=float, default=1.2, metavar="R",
                   help="sigma of the synthesised Gaussian template, px (default: %(default)s)")
    p.add_argument("--min-score", type=float, default=0.6, metavar="S",
                   help="minimum TM_CCOEFF_NORMED score (default: %(default)s)")
    p.add_argument("--max-epipolar-px", type=float, default=2.0, metavar="D",
                   help="largest distance from the epipolar line for the two detections to be the same dot, px "
                        "(default: %(default)s)")
    p.add_argument("--electrons-per-dn", default="auto", metavar="G",
                   help="sensor gain for the predicted noise: a number, 'auto' (from the background) or 'none' "
                        "(background noise only) (default: %(default)s)")


def _options(args: argparse.Namespace) -> DetectOptions:
    from laserkit.apps.track import DetectOptions
    from laserkit.errors import InputError

    g: Any = args.electrons_per_dn
    if isinstance(g, str):
        if g.lower() == "none":
            g = None
        elif g.lower() != "auto":
            try:
                g = float(g)
            except ValueError:
                raise InputError(f"--electrons-per-dn: expected a number, 'auto' or 'none', got {g!r}") from None
    return DetectOptions(color=args.color, method=args.method, template_radius_px=args.template_radius_px,
                         min_score=args.min_score, electrons_per_dn=g, max_epipolar_px=args.max_epipolar_px)


def _human(r: dict[str, Any]) -> str:
    p, s = r["point_mm"], r["std_mm"]
    return (f"point (left camera): {p[0]:.1f} {p[1]:.1f} {p[2]:.1f} mm  (std {s[0]:.2f} {s[1]:.2f} {s[2]:.2f} mm, "
            f"range {r['range_mm']:.1f} mm)\nleft {r['left_px'][0]:.2f} {r['left_px'][1]:.2f} px, right "
            f"{r['right_px'][0]:.2f} {r['right_px'][1]:.2f} px; reprojection {r['reprojection_error_px']:.3f} px, "
            f"epipolar {r['epipolar_distance_px']:.3f} px")


def run_locate(args: argparse.Namespace) -> int:
    from laserkit.apps.track import locate_dot
    from laserkit.camera.stereo import load_stereo
    from laserkit.images import read_image

    rig = load_stereo(args.stereo)
    opts = _options(args)
    left, right = read_image(args.left), read_image(args.right)
    loc = locate_dot(rig, _rgb(left, args.left), _rgb(right, args.right), opts)
    emit(args, loc.to_dict(), _human)
    return 0


def _rgb(img: Any, path: str) -> Any:
    from laserkit.errors import InputError

    if img.ndim == 2:
        raise InputError(f"{path}: a grey image has no colour; the dot detectors need RGB")
    return img


def run_live(args: argparse.Namespace) -> int:
    import json
    import time

    from laserkit.apps.track import StereoCapture, locate_dot
    from laserkit.camera.stereo import load_stereo
    from laserkit.cli._common import to_jsonable
    from laserkit.errors import EstimationError, InputError

    if args.frames is not None and args.frames < 1:
        raise InputError(f"--frames must be >= 1, got {args.frames}")
    rig = load_stereo(args.stereo)
    opts = _options(args)
    n = found = 0
    t0 = time.perf_counter()
    with StereoCapture(args.left, args.right) as cap:
        try:
            while args.frames is None or n < args.frames:
                pair = cap.read()
                if pair is None:
                    break
                t = time.perf_counter() - t0
                rec: dict[str, Any] = {"frame": n, "time_s": t}
                try:
                    loc = locate_dot(rig, pair[0], pair[1], opts)
                    rec.update({"ok": True, **loc.to_dict()})
                    found += 1
                except EstimationError as exc:
                    rec.update({"ok": False, "reason": str(exc)})
                n += 1
                if args.json:
                    sys.stdout.write(json.dumps(to_jsonable(rec)) + "\n")
                elif rec["ok"]:
                    p = rec["point_mm"]
                    sys.stdout.write(f"{n - 1:6d} {t:8.3f} s  {p[0]:8.1f} {p[1]:8.1f} {p[2]:8.1f} mm  "
                                     f"(std z {rec['std_mm'][2]:.1f} mm)\n")
                else:
                    sys.stdout.write(f"{n - 1:6d} {t:8.3f} s  no dot: {rec['reason']}\n")
                sys.stdout.flush()
        except KeyboardInterrupt:
            pass
    dt = time.perf_counter() - t0
    rate = n / dt if dt > 0 else 0.0
    sys.stderr.write(f"laserkit stereo live: {n} pair(s), dot in {found}, {rate:.1f} pairs/s\n")
    return 0
