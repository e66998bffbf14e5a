"""``laserkit pose subject|objective``: the wall and camera 2's pose from laser projection markers."""

from __future__ import annotations

import argparse

from laserkit.cli._common import add_json_flag, emit


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("pose", help="wall plane and camera pose from laser projection markers (inspect)",
                       description="Measure the wall (subject view) or camera 2's 6-DoF pose (objective view) "
                                   "from the laser spots in camera 1's image.")
    s = p.add_subparsers(dest="pose_command", metavar="VIEW")
    s.required = True
    a = s.add_parser("subject", help="the wall's distance and tilt from the camera's own spots")
    a.add_argument("image", help="camera 1's image (colour)")
    a.add_argument("--camera", required=True, help="camera YAML (ROS camera_info) or a preset name")
    a.add_argument("--rig", required=True, help="beam rig YAML of this camera, or a preset (subject)")
    a.add_argument("--method", choices=("ml", "paper"), default="ml", help="estimator (default: %(default)s)")
    add_json_flag(a)
    a.set_defaults(func=run_subject)
    b = s.add_parser("objective", help="camera 2's pose from its spots in camera 1's image")
    b.add_argument("image", help="camera 1's image (colour) with its own and camera 2's spots")
    b.add_argument("--camera", required=True, help="camera 1's YAML or preset")
    b.add_argument("--rig1", required=True, help="camera 1's beam rig YAML or preset (subject)")
    b.add_argument("--rig2", required=True, help="camera 2's beam rig YAML or preset (objective)")
    b.add_argument("--image2", help="camera 2's own image of the wall (fusion)")
    b.add_argument("--camera2", help="camera 2's YAML or preset (with --image2)")
    b.add_argument("--method", choices=("ml", "paper"), default="ml", help="estimator (default: %(default)s)")
    add_json_flag(b)
    b.set_defaults(func=run_objective)


def _human_subject(r: dict) -> str:
    return (f"wall at {r['distance_mm']:.2f} mm (+/- {r['std']['distance_mm']:.2f}) along the optical axis, "
            f"theta_x {r['theta_x_deg']:.3f} deg, theta_y {r['theta_y_deg']:.3f} deg ({r['method']}, "
            f"{len(r['spots'])} spots)")


def run_subject(args: argparse.Namespace) -> int:
    from laserkit.apps.inspect import measure_subject
    from laserkit.cli._inputs import camera_arg, rig_arg
    from laserkit.images import read_image

    cam = camera_arg(args.camera, "cam1")
    rig = rig_arg(args.rig, "cam1")
    img = read_image(args.image)
    sv, spots = measure_subject(img, cam, rig, args.method)
    out = sv.to_dict()
    out["rejected"] = [r.to_dict() for r in spots.rejected[:50]]
    emit(args, out, _human_subject)
    return 0


def run_objective(args: argparse.Namespace) -> int:
    from laserkit.apps.inspect import measure_objective
    from laserkit.cli._inputs import camera_arg, rig_arg
    from laserkit.errors import InputError
    from laserkit.images import read_image

    if (args.image2 is None) != (args.camera2 is None):
        raise InputError("--image2 and --camera2 go together (fusion)")
    cam1 = camera_arg(args.camera, "cam1")
    rig1, rig2 = rig_arg(args.rig1, "cam1"), rig_arg(args.rig2, "cam2")
    img1 = read_image(args.image)
    img2 = read_image(args.image2) if args.image2 else None
    cam2 = camera_arg(args.camera2, "cam2") if args.camera2 else None
    ov, _ = measure_objective(img1, cam1, rig1, rig2, method=args.method, image2=img2, cam2=cam2)
    out = ov.to_dict()

    def human(r: dict) -> str:
        p = r["position_mm"]
        sd = r["std"]["position_mm"]
        return (f"camera 2 at ({p[0]:.1f}, {p[1]:.1f}, {p[2]:.1f}) mm +/- ({sd[0]:.1f}, {sd[1]:.1f}, {sd[2]:.1f}), "
                f"rotation xyz {[round(a, 3) for a in r['rotation_xyz_deg']]} deg ({r['method']}"
                f"{', fused' if r['fused'] else ''})")

    emit(args, out, human)
    return 0
