"""Conveyor-scan accuracy and speed: ``python benchmarks/bench_scan.py [--quick] [--json]``
(the same as ``laserkit bench scan``); ``--figures DIR`` writes the docs' figures."""

import sys

from laserkit.cli.main import main

if __name__ == "__main__":
    if len(sys.argv) > 2 and sys.argv[1] == "--figures":
        from laserkit.bench.scan import figures

        print("\n".join(figures(sys.argv[2])))
        raise SystemExit(0)
    raise SystemExit(main(["bench", "scan", *sys.argv[1:]]))
