"""``laserkit arm aim|fk``: pointing and forward kinematics of the tracking arm (degrees, mm)."""

from __future__ import annotations

import argparse
from typing import TYPE_CHECKING, Any

from laserkit.cli._common import add_json_flag, emit

if TYPE_CHECKING:
    from laserkit.robot.arm import Arm


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("arm", help="pointing and forward kinematics of the 3-axis tracking arm",
                       description="Kinematics of the laser-pointing arm (the published MX-64 arm unless --arm "
                                   "gives an arm YAML). Angles in degrees, lengths in mm, base frame.")
    asub = p.add_subparsers(dest="arm_command", metavar="SUBCOMMAND", parser_class=type(p))
    asub.required = True

    a = asub.add_parser("aim", help="joint angles that point the laser at a point of the base frame",
                        description="Joint angles that point the beam at (X, Y, Z) mm in the base frame. With "
                                    "--theta1-deg the free joint is held there; otherwise it is chosen to keep every "
                                    "joint as far from its limits as possible. Exit 3 when the point cannot be "
                                    "pointed at (the message says why).")
    a.add_argument("x", type=float, metavar="X", help="target x, mm (base frame)")
    a.add_argument("y", type=float, metavar="Y", help="target y, mm")
    a.add_argument("z", type=float, metavar="Z", help="target z, mm")
    a.add_argument("--theta1-deg", type=float, default=None, metavar="A",
                   help="hold the free joint at A degrees (theta1 of the published arm; an arm file's free_joint)")
    _arm_flag(a)
    add_json_flag(a)
    a.set_defaults(func=run_aim)

    f = asub.add_parser("fk", help="tool pose and beam for joint angles (degrees)",
                        description="Forward kinematics: base_from_tool (4x4, mm) and the beam's origin and "
                                    "direction in the base frame for the joint angles given in degrees.")
    f.add_argument("joints_deg", type=float, nargs="+", metavar="Q", help="joint angles, degrees (Q0 Q1 Q2)")
    _arm_flag(f)
    add_json_flag(f)
    f.set_defaults(func=run_fk)


def _arm_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument("--arm", default=None, metavar="ARM.yaml", help="arm YAML (default: the published arm)")


def _load(args: argparse.Namespace) -> Arm:
    from laserkit.robot.arm import load_arm, published_arm

    return published_arm() if args.arm is None else load_arm(args.arm)


def run_aim(args: argparse.Namespace) -> int:
    import math

    import numpy as np

    arm = _load(args)
    target = np.array([args.x, args.y, args.z])
    free = None if args.theta1_deg is None else math.radians(args.theta1_deg)
    sol = arm.aim(target, free_value_rad=free)
    residual = float(arm.residual_mm(sol.joints_rad, target))
    result = {"joints_deg": [float(v) for v in np.degrees(sol.joints_rad)], "residual_mm": residual}
    names = arm.chain.names
    emit(args, result, lambda r: "  ".join(f"{n} = {v:.3f} deg" for n, v in zip(names, r["joints_deg"], strict=True))
         + f"  (residual {r['residual_mm']:.2g} mm)")
    return 0


def run_fk(args: argparse.Namespace) -> int:
    import math

    import numpy as np

    from laserkit.errors import InputError

    arm = _load(args)
    if len(args.joints_deg) != arm.n_joints:
        raise InputError(f"arm fk: expected {arm.n_joints} joint angles (degrees), got {len(args.joints_deg)}")
    q = np.radians(np.array(args.joints_deg, dtype=float))
    arm.chain.check_limits(q)
    T = arm.base_from_tool(q)
    o, d = arm.beam_in_base(q)
    result = {"base_from_tool": T.to_list(), "beam_origin_mm": [float(v) for v in o],
              "beam_direction": [float(v) for v in d]}

    def human(r: dict[str, Any]) -> str:
        rows = "\n".join("  [" + ", ".join(f"{v:10.4f}" for v in row) + "]" for row in r["base_from_tool"])
        o_, d_ = r["beam_origin_mm"], r["beam_direction"]
        return (f"base_from_tool (mm):\n{rows}\nbeam origin (mm): {o_[0]:.3f} {o_[1]:.3f} {o_[2]:.3f}\n"
                f"beam direction: {d_[0]:.6f} {d_[1]:.6f} {d_[2]:.6f}  (elevation "
                f"{math.degrees(math.asin(max(-1.0, min(1.0, d_[2])))):.3f} deg)")

    emit(args, result, human)
    return 0
