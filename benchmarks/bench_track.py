"""The tracking loop in simulation (hit error against distance and hand-eye error):
``python benchmarks/bench_track.py [--quick] [--json] [-o FILE]``, the same as
``laserkit bench track``; ``--figure PATH [--replot JSON]`` draws docs/figures/track_error.png
(from a new run, or from a saved ``--json`` result)."""

import json
import sys
from pathlib import Path

from laserkit.cli.main import main

if __name__ == "__main__":
    args = sys.argv[1:]
    if "--figure" in args:
        from laserkit.bench.track import markdown, plot, run

        path = args[args.index("--figure") + 1]
        if "--replot" in args:
            res = json.loads(Path(args[args.index("--replot") + 1]).read_text())
        else:
            res = run(quick="--quick" in args)
        print(markdown(res) + f"\n\nFigure: {plot(res, path)}")
        raise SystemExit(0)
    raise SystemExit(main(["bench", "track", *args]))
