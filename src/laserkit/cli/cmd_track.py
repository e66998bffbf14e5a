"""``laserkit track``: the stereo laser-dot tracking robot, in simulation (``--sim``) or on hardware."""

from __future__ import annotations

import argparse
import sys
from typing import Any

from laserkit.cli._common import add_json_flag, emit


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "track", help="the tracking robot: find a laser dot in stereo and point the arm's laser at it",
        description="Open-loop laser-dot tracking. --sim: rendered stereo pairs, emulated MX-64 servos on a pty and "
                    "ground truth; prints the hit error on the board (mm, distance between the green dot and the "
                    "arm's red dot). Without --sim: real servos on --port and cameras --left/--right (exit 4 when "
                    "the hardware is absent).")
    p.add_argument("--sim", action="store_true", help="run in simulation")
    p.add_argument("--steps", type=int, default=None, metavar="N",
                   help="number of steps (default: 20 in simulation, until the video ends or Ctrl-C on hardware)")
    p.add_argument("--method", choices=("template", "hsv", "excess"), default="template",
                   help="dot detector (default: %(default)s)")
    p.add_argument("--color", choices=("green", "red"), default="green", help="laser colour of the dot (hardware)")
    s = p.add_argument_group("simulation")
    s.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    s.add_argument("--distance-mm", type=float, default=1000.0, metavar="D",
                   help="board distance in front of the laser at the home posture, mm (default: %(default)s)")
    s.add_argument("--hand-eye-mode", choices=("true", "calibrated", "measured", "perturbed"), default="calibrated",
                   help="tool_from_cam given to the tracker: the simulation's own, calibrate_hand_eye on simulated "
                        "board views, the published measured simplification, or the true one perturbed by "
                        "--hand-eye-error-deg/-mm (default: %(default)s)")
    s.add_argument("--hand-eye-error-deg", type=float, default=0.0, metavar="A", help="perturbation, deg")
    s.add_argument("--hand-eye-error-mm", type=float, default=0.0, metavar="T", help="perturbation, mm")
    s.add_argument("--lighting", choices=("dim", "office", "bright", "glare"), default="office",
                   help="lighting preset (default: %(default)s)")
    s.add_argument("--tilt-deg", type=float, nargs=2, default=(10.0, -5.0), metavar=("YAW", "PITCH"),
                   help="board tilt about its vertical and horizontal axes, deg (default: 10 -5)")
    s.add_argument("--dropout", type=int, action="append", default=[], metavar="K",
                   help="switch the green laser off at step K (repeatable): a detection failure")
    s.add_argument("--images", default=None, metavar="DIR", help="write the stereo pairs of the first steps here")
    s.add_argument("--save-images", type=int, default=4, metavar="N", help="how many steps' pairs --images keeps")
    h = p.add_argument_group("hardware")
    h.add_argument("--port", default=None, help="Dynamixel port, e.g. /dev/ttyUSB0")
    h.add_argument("--baudrate", type=int, default=1_000_000, help="(default: %(default)s)")
    h.add_argument("--ids", type=int, nargs="+", default=[1, 2, 3], metavar="ID", help="servo ids, base to tip")
    h.add_argument("--left", default=None, metavar="SRC", help="left camera index or video file")
    h.add_argument("--right", default=None, metavar="SRC", help="right camera index or video file")
    h.add_argument("--stereo", default=None, metavar="STEREO.yaml", help="stereo calibration file")
    h.add_argument("--arm", default=None, metavar="ARM.yaml", help="arm file (default: the published arm)")
    h.add_argument("--hand-eye", default=None, metavar="TOOL_FROM_CAM.yaml", help="hand-eye file (tool_from_cam)")
    add_json_flag(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from laserkit.errors import InputError

    if args.steps is not None and args.steps < 1:
        raise InputError(f"--steps must be >= 1, got {args.steps}")
    return _run_sim(args) if args.sim else _run_hardware(args)


def _human(r: dict[str, Any]) -> str:
    h = r["hit_error_mm"]
    lines = []
    if "distance_mm" in r:
        he = r["hand_eye"]
        lines.append(f"simulated tracking at {r['distance_mm']:.0f} mm, {r['lighting']} light, {r['method']} "
                     f"detection, hand-eye {he['mode']} ({he['rotation_error_deg']:.2f} deg, "
                     f"{he['translation_error_mm']:.2f} mm from the truth)")
    if h.get("median") is not None:
        lines.append(f"hit error on the board: median {h['median']:.2f} mm, p90 {h['p90']:.2f} mm, max {h['max']:.2f} "
                     f"mm over {h['n']} aimed step(s)")
    lines.append(f"steps {r['steps']}: aimed {r['aimed']}, no dot {r['detection_failures']}, unreachable "
                 f"{r['unreachable']}")
    for f in r["failures"][:5]:
        lines.append(f"  step {f['step']}: {f['status']}: {f['reason']}")
    return "\n".join(lines)


def _run_sim(args: argparse.Namespace) -> int:
    from laserkit.apps.track import DetectOptions, TrackOptions
    from laserkit.apps.track_sim import SimConfig, TrackWorld, run_sim

    cfg = SimConfig(steps=args.steps or 20, seed=args.seed, distance_mm=args.distance_mm,
                    hand_eye=args.hand_eye_mode, hand_eye_error_deg=args.hand_eye_error_deg,
                    hand_eye_error_mm=args.hand_eye_error_mm, lighting=args.lighting,
                    board_tilt_deg=tuple(args.tilt_deg), method=args.method, dropouts=tuple(args.dropout),
                    image_dir=args.images, save_images=args.save_images if args.images else 0)
    world = TrackWorld(distance_mm=cfg.distance_mm, board_tilt_deg=cfg.board_tilt_deg, lighting=cfg.lighting,
                       seed=cfg.seed)
    gain = world.sensor.full_well_e / world.sensor.max_dn
    opts = TrackOptions(detect=DetectOptions(color="green", method=args.method, electrons_per_dn=gain),
                        servo_ids=tuple(args.ids))
    res = run_sim(cfg, world=world, options=opts)
    emit(args, res.summary, _human)
    return 0


def _run_hardware(args: argparse.Namespace) -> int:
    import json

    from laserkit.apps.track import DetectOptions, TrackOptions, load_hand_eye, run_hardware, summarize
    from laserkit.camera.stereo import load_stereo
    from laserkit.cli._common import to_jsonable
    from laserkit.errors import InputError
    from laserkit.robot.arm import load_arm, published_arm

    missing = [f"--{k.replace('_', '-')}" for k in ("port", "left", "right", "stereo", "hand_eye")
               if getattr(args, k) is None]
    if missing:
        raise InputError(f"track without --sim needs {', '.join(missing)} (or use --sim)")
    rig = load_stereo(args.stereo)
    arm = published_arm() if args.arm is None else load_arm(args.arm)
    tool_from_cam = load_hand_eye(args.hand_eye)
    opts = TrackOptions(detect=DetectOptions(color=args.color, method=args.method), servo_ids=tuple(args.ids))

    def on_step(rec: Any) -> None:
        d = rec.to_dict()
        if not args.json:
            where = d.get("point_base_mm")
            txt = (f"aimed at {where[0]:.1f} {where[1]:.1f} {where[2]:.1f} mm (base)" if rec.ok and where
                   else f"{rec.status}: {rec.reason}")
            sys.stderr.write(f"step {rec.step}: {txt}\n")
        else:
            sys.stderr.write(json.dumps(to_jsonable(d)) + "\n")

    records = run_hardware(port=args.port, left=args.left, right=args.right, rig=rig, arm=arm,
                           tool_from_cam=tool_from_cam, steps=args.steps, baudrate=args.baudrate, options=opts,
                           on_step=on_step)
    out = summarize(records)
    out["hit_error_mm"] = {"median": None, "max": None, "n": 0, "note": "no ground truth on hardware"}
    out["records"] = [r.to_dict() for r in records]
    emit(args, out, _human)
    return 0
