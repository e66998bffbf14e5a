"""``laserkit cell``: the pick cell, in simulation (``--sim``) or on hardware (ports).

Simulation::

    laserkit cell --sim [--pieces N] [--seed S] [--faults drop=P,corrupt=P,nak=P,gripper_fail=P,disconnect_every=N]
                  [--sensor modelled|rendered] [--time-scale TS] [--log events.jsonl] [--timeline timeline.png] [--json]
    -> {"pieces": N, "placed": n, "rejected": [{"piece": id, "reason": ..}], "lost": 0, "retries": k, ...,
        "sensor": {"kind": .., ...}}

``--sensor modelled`` (default): the truth plus a stated Gaussian error model (fast: 50 pieces in
~15 s). ``--sensor rendered``: laser-sheet frames of the belt rendered as the pieces pass the line
and measured by the real ``laserkit.scan`` pipeline (~4 s of rendering per piece on a loaded
2-core machine); ``sensor`` then holds the measured accuracy against the truth.

Exit codes: 0 ok; 2 bad arguments (``--faults`` that does not parse included); 3 the run broke an
invariant (a piece lost, placed twice, a move executed twice); 4 device failure (hardware ports
absent or silent).
"""

from __future__ import annotations

import argparse
from typing import Any

from laserkit.cli._common import add_json_flag, emit
from laserkit.errors import DeviceError, InputError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser(
        "cell", help="run the pick cell (simulation with --sim, or on hardware)",
        description="Scan cork pieces on a belt, pick them with the ABB robot and the AX-12 gripper, place them. "
                    "--sim runs everything on emulated devices over pseudo-terminals (time-scaled); with "
                    "--robot-port and --gripper-port it talks to the hardware.",
    )  # fmt: skip
    p.add_argument("--sim", action="store_true", help="simulate the cell (emulated robot, servos, belt, profiler)")
    p.add_argument("--pieces", type=int, default=20, help="number of cork pieces (simulation; default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    p.add_argument("--faults", default="",
                   help="injected faults, e.g. drop=0.05,corrupt=0.05,nak=0.05,gripper_fail=0.05,disconnect_every=40")
    p.add_argument("--sensor", choices=("modelled", "rendered"), default="modelled",
                   help="simulated profiler: 'modelled' (truth plus Gaussian errors, fast) or 'rendered' (rendered "
                        "frames through the real scan pipeline, ~4 s per piece) (default: %(default)s)")
    p.add_argument("--time-scale", type=float, default=0.05,
                   help="wall seconds per cell second in simulation (default: %(default)s)")
    p.add_argument("--belt-speed", type=float, default=40.0, help="belt speed, mm/s (default: %(default)s)")
    p.add_argument("--log", default=None, help="write the event log (JSON lines) to this file")
    p.add_argument("--timeline", default=None, help="write the timeline figure (PNG) to this file")
    p.add_argument("--robot-port", default=None, help="hardware: serial port of the ABB controller (/dev/ttyS0)")
    p.add_argument("--robot-baud", type=int, default=19200, help="hardware: ABB link baud rate (default: %(default)s)")
    p.add_argument("--gripper-port", default=None, help="hardware: Dynamixel port of the gripper (/dev/ttyUSB0)")
    p.add_argument("--gripper-baud", type=int, default=1_000_000, help="hardware: Dynamixel baud rate")
    p.add_argument("--gripper-ids", default="11,12", help="hardware: gripper servo ids (default: %(default)s)")
    add_json_flag(p)
    p.set_defaults(func=run)


def _human(r: dict[str, Any]) -> str:
    lines = [
        f"pieces {r['pieces']}: placed {r['placed']}, rejected {len(r['rejected'])}, lost {r['lost']}",
        f"retries {r['retries']} ({', '.join(f'{k} {v}' for k, v in r['retries_by_kind'].items() if v) or 'none'})",
        f"robot moves executed {r['moves_executed']}, executed twice {r['moves_executed_twice']}; "
        f"placed twice {r['placed_twice']}",
        f"feasible pieces {r['truth']['feasible']}, of them placed {r['truth']['feasible_placed']}",
        f"cell time {r['cell_time_s']:.1f} s, wall {r['duration_s']:.1f} s",
    ]
    s = r.get("sensor", {})
    if s.get("kind") == "rendered":
        a = s["accuracy"]
        lines.append(f"sensor: rendered {s['camera_px'][0]}x{s['camera_px'][1]}, {s['frames']} frames at "
                     f"{s['step_mm']} mm in {s['windows']} windows, rendering {s['render_s']:.1f} s; "
                     f"{s['measured']} measured, {len(s['failures'])} not, {s['extras']} extra")
        if a.get("n"):
            lines.append(f"  vs truth (max): centre {a['center_err_mm']['max']:.2f} mm, orientation "
                         f"{a['orientation_err_deg']['max']:.2f} deg, length {a['length_err_mm']['max']:.2f} mm, "
                         f"width {a['width_err_mm']['max']:.2f} mm, height {a['height_err_mm']['max']:.2f} mm")
    elif s.get("kind") == "modelled":
        lines.append(f"sensor: modelled (truth + {s['sigma_xy_mm']} mm / {s['sigma_orientation_deg']:.1f} deg "
                     f"Gaussian errors, {s['failure_rate']:.0%} failures)")
    for rej in r["rejected"]:
        lines.append(f"  piece {rej['piece']}: {rej['reason']}")
    for key in ("log", "timeline"):
        if key in r:
            lines.append(f"{key}: {r[key]}")
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    hardware = args.robot_port is not None or args.gripper_port is not None
    if args.sim and hardware:
        raise InputError("cell: give either --sim or the hardware ports (--robot-port, --gripper-port), not both")
    if not args.sim and not hardware:
        raise InputError("cell: give --sim, or --robot-port and --gripper-port for the hardware")
    if hardware:
        return _run_hardware(args)
    from laserkit.apps.pickcell_sim import SimConfig, run_simulation

    if args.pieces < 0:
        raise InputError(f"--pieces must be >= 0, got {args.pieces}")
    cfg = SimConfig(pieces=args.pieces, seed=args.seed, faults=args.faults, time_scale=args.time_scale,
                    belt_speed_mm_s=_positive(args.belt_speed, "--belt-speed"), sensor=args.sensor)  # fmt: skip
    res = run_simulation(cfg, log_path=args.log, timeline_path=args.timeline)
    out = res.to_dict()
    emit(args, out, _human)
    broken = (out["lost"] or out["placed_twice"] or out["moves_executed_twice"] or out["truth"]["wrong_piece"]
              or out["truth"]["done_without_execution"])  # fmt: skip
    return 3 if broken else 0


def _positive(v: float, name: str) -> float:
    import math

    if not math.isfinite(v) or v <= 0:
        raise InputError(f"{name} must be > 0, got {v}")
    return float(v)


def _run_hardware(args: argparse.Namespace) -> int:
    """Open and check the hardware; the cell itself needs a profiler and an encoder driver."""
    from laserkit.devices.abb_link import AbbLink
    from laserkit.devices.dynamixel import DynamixelBus
    from laserkit.devices.gripper import AxGripper, GripperConfig, JawServo

    if args.robot_port is None or args.gripper_port is None:
        raise InputError("cell: hardware mode needs both --robot-port and --gripper-port")
    try:
        ids = [int(s) for s in args.gripper_ids.split(",") if s.strip()]
    except ValueError:
        raise InputError(f"--gripper-ids: expected comma-separated integers, got {args.gripper_ids!r}") from None
    if not 1 <= len(ids) <= 2:
        raise InputError(f"--gripper-ids: expected 1 or 2 ids, got {ids}")
    jaws = tuple(JawServo(i, 0.0, 1 if k == 0 else -1) for k, i in enumerate(ids))
    with AbbLink(args.robot_port, baudrate=args.robot_baud) as link:  # DeviceError if the port is absent
        link.ping()
        with DynamixelBus(args.gripper_port, args.gripper_baud) as bus:
            AxGripper(bus, GripperConfig(jaws=jaws)).start()
            raise DeviceError(
                "cell: robot and gripper answer, but laserkit has no driver yet for the laser profiler "
                "(camera + scan pipeline) and the belt encoder on hardware; use --sim"
            )
