"""``laserkit demo``: the three systems in simulation, a summary table and report files."""

from __future__ import annotations

import argparse
import sys

from laserkit.cli._common import add_json_flag, emit
from laserkit.errors import InputError


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("demo", help="run every system in simulation and print a summary",
                       description="Run every system in simulation (renderer, inspect, track, pickcell) and "
                                   "write report files.")
    p.add_argument("-o", "--out", default="laserkit-demo", help="folder for report files (default: %(default)s)")
    p.add_argument("--seed", type=int, default=0, help="random seed (default: %(default)s)")
    p.add_argument("--only", default="", help="comma-separated parts to run (default: all)")
    add_json_flag(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from laserkit.apps.demo import DEMO_PARTS, run_demo

    only = [s.strip() for s in args.only.split(",") if s.strip()]
    known = [n for n, _ in DEMO_PARTS]
    for name in only:
        if name not in known:
            raise InputError(f"--only: unknown part {name!r}; choose from {known}")

    def on_part(name: str) -> None:
        if not args.json:
            sys.stderr.write(f"running {name} ...\n")

    results = run_demo(args.out, args.seed, only or None, on_part)
    out = {
        "out_dir": str(args.out),
        "ok": all(r.ok for r in results),
        "parts": [
            {"name": r.name, "ok": r.ok, "headline": r.headline, "elapsed_s": r.elapsed_s,
             "summary": r.summary, "files": r.files}
            for r in results
        ],
    }

    def human(res: dict) -> str:
        w = max([4, *(len(part["name"]) for part in res["parts"])])
        lines = [f"{'part':<{w}} {'ok':<4} {'time_s':>7}  result"]
        for part in res["parts"]:
            lines.append(f"{part['name']:<{w}} {'yes' if part['ok'] else 'NO':<4} {part['elapsed_s']:7.1f}  "
                         f"{part['headline']}")
        lines.append(f"report files in {res['out_dir']}/")
        return "\n".join(lines)

    emit(args, out, human)
    return 0 if out["ok"] else 3
