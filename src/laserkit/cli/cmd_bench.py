"""``laserkit bench [markers|scan|stereo|stripes|speed|track]``: accuracy and speed against baselines."""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from collections.abc import Callable
from typing import Any

from laserkit.cli._common import add_json_flag, emit, progress_callback
from laserkit.errors import InputError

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
    p.add_argument("--figures", metavar="DIR",
                   help="also draw the benchmark's figures into DIR (markers: the published experiments' error "
                        "plots against distance and angle; track: track_error.png); docs/figures holds the "
                        "documented ones")
    add_json_flag(p)
    p.set_defaults(func=run)


# Benchmarks that draw figures from their result: name -> (module, result, directory) -> paths.
_FIGURES: dict[str, Callable[[Any, dict[str, Any], str], list[str]]] = {
    "markers": lambda mod, res, d: list(mod.plot(res, d)),
    "track": lambda mod, res, d: [str(mod.plot(res, os.path.join(d, "track_error.png")))],
}


def run(args: argparse.Namespace) -> int:
    from laserkit._fileio import atomic_write_text

    if args.figures:
        if args.name not in _FIGURES:
            raise InputError(f"bench {args.name} draws no figures (--figures is for: {', '.join(_FIGURES)})")
        try:  # before the run: a long benchmark must not end in an unwritable directory
            os.makedirs(args.figures, exist_ok=True)
        except OSError as exc:
            raise InputError(f"--figures {args.figures}: cannot create the directory ({exc.strerror})") from None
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
    if args.figures:  # after the result is out
        for path in _FIGURES[args.name](mod, result, args.figures):
            print(f"figure: {path}", file=sys.stderr)  # stdout is the table or the JSON
    return 0
