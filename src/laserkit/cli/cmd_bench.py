"""``laserkit bench [markers|scan|stereo|stripes|speed|track]``: accuracy and speed against baselines."""

from __future__ import annotations

import argparse
import importlib
from typing import Any

from laserkit.cli._common import add_json_flag, emit, progress_callback

# name -> module in laserkit.bench (each has run(quick=..., progress=...) and markdown(result)).
BENCHES = {
    "markers": "laserkit.bench.markers",
    "scan": "laserkit.bench.scan",
    "stereo": "laserkit.bench.stereo",
    "stripes": "laserkit.bench.stripes",
    "speed": "laserkit.bench.speed",
    "track": "laserkit.bench.track",
}


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("bench", help="accuracy and speed benchmarks against baselines, in one run",
                       description="Run benchmarks: each prints a Markdown table (or one JSON object with --json). "
                                   f"Available: {', '.join(BENCHES)}.")
    p.add_argument("name", nargs="?", default="speed", choices=sorted(BENCHES), help="benchmark (default: speed)")
    p.add_argument("--quick", action="store_true", help="a smaller, faster run")
    p.add_argument("-o", "--out", help="also write the Markdown table to this file")
    add_json_flag(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from laserkit._fileio import atomic_write_text

    mod = importlib.import_module(BENCHES[args.name])
    kw: dict[str, Any] = {"quick": args.quick}
    if "progress" in mod.run.__code__.co_varnames:
        kw["progress"] = progress_callback(f"bench {args.name}", not args.json)
    result = mod.run(**kw)
    md = mod.markdown(result)
    if args.out:
        atomic_write_text(args.out, md + "\n")
    if args.json:
        emit(args, result)
    else:
        emit(args, result, lambda _r: md)
    return 0
