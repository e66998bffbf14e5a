"""``laserkit rig design|calibrate``: predicted accuracy of a beam rig, and beam calibration."""

from __future__ import annotations

import argparse
from typing import Any

from laserkit.cli._common import add_json_flag, emit


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("rig", help="laser beam rigs: predicted accuracy (design) and calibration",
                       description="Design and calibrate the laser pointer rigs of the inspect system.")
    s = p.add_subparsers(dest="rig_command", metavar="ACTION")
    s.required = True
    d = s.add_parser("design", help="Cramer-Rao standard deviations of a rig at given distances",
                     description="Print the smallest standard deviations any estimator can reach (the Cramer-Rao "
                                 "bound) for the wall (subject view) and, with --rig2, camera 2's pose (objective "
                                 "view, alone and fused with camera 2's image), so that beam spacing and tilt can "
                                 "be chosen before building the rig.")
    d.add_argument("--rig", required=True, help="camera 1's rig YAML or preset (subject)")
    d.add_argument("--camera", default="inspect-2592", help="camera 1's YAML or preset (default: %(default)s)")
    d.add_argument("--rig2", help="camera 2's rig YAML or preset (objective)")
    d.add_argument("--camera2", default=None, help="camera 2's YAML or preset (default: camera 1's)")
    d.add_argument("--distance-mm", type=float, nargs="+", default=[1000.0, 2000.0, 4000.0, 7000.0],
                   help="wall distances along camera 1's axis (default: %(default)s)")
    d.add_argument("--theta-x-deg", type=float, default=0.0, help="wall tilt about camera 1's x")
    d.add_argument("--theta-y-deg", type=float, default=0.0, help="wall tilt about camera 1's y")
    d.add_argument("--position-mm", type=float, nargs=3, default=[200.0, -35.0, 600.0],
                   help="camera 2's centre in camera 1's frame (default: %(default)s)")
    d.add_argument("--rotation-deg", type=float, nargs=3, default=[5.0, 5.0, 0.0],
                   help="camera 2's rotation, xyz Euler angles in camera 1's frame (default: %(default)s)")
    d.add_argument("--sigma-px", type=float, default=0.05, help="spot centre noise, px (default: %(default)s)")
    add_json_flag(d)
    d.set_defaults(func=run_design)
    c = s.add_parser("calibrate", help="each beam's origin and direction from images of a flat board",
                     description="Calibrate a rig: images of a chessboard (on a flat surface that the beams hit) at "
                                 "several distances; the board gives the surface's pose, each spot's ray meets it "
                                 "on the beam, and a line through each beam's points is the beam.")
    c.add_argument("images", nargs="+", help="images (quoted globs allowed)")
    c.add_argument("--camera", required=True, help="the calibrated camera's YAML")
    c.add_argument("--rig", required=True, help="the nominal rig (YAML or preset): names, colours, rough geometry")
    c.add_argument("-o", "--output", required=True, help="calibrated rig YAML to write")
    c.add_argument("--gate-px", type=float, default=60.0,
                   help="how far a spot may be from the nominal beam's prediction (default: %(default)s)")
    from laserkit.cli.cmd_calibrate import add_board_arguments

    add_board_arguments(c)
    add_json_flag(c)
    c.set_defaults(func=run_calibrate)


def _fin(v: float) -> float | None:
    import math

    return float(v) if math.isfinite(v) else None


def run_design(args: argparse.Namespace) -> int:
    import numpy as np
    from scipy.spatial.transform import Rotation

    from laserkit.cli._inputs import camera_arg, rig_arg
    from laserkit.errors import EstimationError, InputError
    from laserkit.geometry import Plane, Pose
    from laserkit.markers.bounds import objective_crb, subject_crb
    from laserkit.markers.wall import normal_from_angles

    if args.sigma_px <= 0 or any(d <= 0 for d in args.distance_mm):
        raise InputError("--sigma-px and --distance-mm must be > 0")
    cam1 = camera_arg(args.camera, "cam1")
    rig1 = rig_arg(args.rig, "cam1")
    rig2 = rig_arg(args.rig2, "cam2") if args.rig2 else None
    cam2 = camera_arg(args.camera2, "cam2") if args.camera2 else cam1.with_(name="cam2")
    n = normal_from_angles(np.radians(args.theta_x_deg), np.radians(args.theta_y_deg))
    rows: list[dict[str, Any]] = []
    for dist in args.distance_mm:
        plane = Plane(n, dist * n[2])
        row: dict[str, Any] = {"distance_mm": dist}
        try:
            row["subject"] = subject_crb(cam1, rig1, plane, args.sigma_px).to_dict()
        except EstimationError as exc:
            row["subject"] = {"error": str(exc)}
        if rig2 is not None:
            pose = Pose.from_rt(Rotation.from_euler("xyz", args.rotation_deg, degrees=True).as_matrix(),
                                args.position_mm, "cam1", "cam2")
            for key, c2 in (("objective", None), ("objective_fused", cam2)):
                try:
                    row[key] = objective_crb(cam1, rig1, rig2, plane, pose, args.sigma_px, c2).to_dict()
                except EstimationError as exc:
                    row[key] = {"error": str(exc)}
        rows.append(row)
    out = {"sigma_px": args.sigma_px, "rows": rows}

    def fmt(v: Any) -> str:
        return "inf" if v is None else f"{v:.3g}"

    def human(r: dict[str, Any]) -> str:
        lines = [f"Cramer-Rao standard deviations for spot noise {r['sigma_px']} px"]
        for row in r["rows"]:
            s = row["subject"]
            if "error" in s:
                lines.append(f"{row['distance_mm']:7.0f} mm  subject: {s['error']}")
            else:
                lines.append(f"{row['distance_mm']:7.0f} mm  subject: distance {fmt(s['distance_std_mm'])} mm, "
                             f"theta_x {fmt(s['theta_x_std_deg'])} deg, theta_y {fmt(s['theta_y_std_deg'])} deg")
            for key in ("objective", "objective_fused"):
                if key in row:
                    o = row[key]
                    if "error" in o:
                        lines.append(f"{'':10} {key}: {o['error']}")
                    else:
                        lines.append(f"{'':10} {key}: position {[fmt(v) for v in o['position_std_mm']]} mm, "
                                     f"rotation {[fmt(v) for v in o['rotation_std_deg']]} deg")
        return "\n".join(lines)

    emit(args, out, human)
    return 0


def run_calibrate(args: argparse.Namespace) -> int:
    import numpy as np

    from laserkit.camera import load_camera
    from laserkit.camera.boards import board_pose, detect_board
    from laserkit.cli._inputs import rig_arg
    from laserkit.cli.cmd_calibrate import board_from_args, expand_images
    from laserkit.errors import CalibrationError, InputError
    from laserkit.geometry import Plane
    from laserkit.images import read_image
    from laserkit.laser.spots import detect_spots
    from laserkit.markers.calibrate import calibrate_beams
    from laserkit.markers.rig import save_rig

    if not str(args.output).endswith((".yaml", ".yml")):
        raise InputError(f"--output {args.output}: expected a .yaml file")
    camera = load_camera(args.camera)
    nominal = rig_arg(args.rig, "cam")
    board = board_from_args(args)
    images = expand_images(args.images)
    views, rejected = [], []
    for path in images:
        img = read_image(path)
        try:
            det = detect_board(img, board, label=path)
        except InputError as exc:
            rejected.append({"image": path, "reason": str(exc)})
            continue
        cam_from_board = board_pose(det, camera)
        n = cam_from_board.R[:, 2]
        plane = Plane(n, float(n @ cam_from_board.t_mm))
        spots = detect_spots(img, tuple(sorted(set(nominal.colors)))).spots
        views.append((path, plane, spots))
    if len(views) < 3:
        raise CalibrationError(f"only {len(views)} image(s) with a board, need 3; rejected: "
                               + "; ".join(f"{r['image']}: {r['reason']}" for r in rejected))
    cal = calibrate_beams(camera, nominal, views, gate_px=args.gate_px)
    stats = cal.to_dict()
    save_rig(cal.rig, args.output, {"calibration": stats})
    out = {"output": str(args.output), "images_used": cal.images_used, "images_rejected": rejected,
           "beams": [dict(f.to_dict(), origin_mm=[float(v) for v in f.beam.origin_mm],
                          direction=[float(v) for v in f.beam.direction]) for f in cal.fits],
           "skipped": stats["skipped"]}

    def human(r: dict[str, Any]) -> str:
        lines = [f"{r['images_used']} image(s) used; rig written to {r['output']}"]
        for b in r["beams"]:
            lines.append(f"  {b['beam']}: rms {b['rms_mm']:.3f} mm over {b['points']} views, direction "
                         f"+/- {b['direction_std_deg']:.4f} deg, origin +/- {b['origin_std_mm']:.3f} mm")
        return "\n".join(lines)

    del np
    emit(args, out, human)
    return 0
