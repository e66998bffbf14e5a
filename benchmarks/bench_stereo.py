"""Stereo laser-dot location (detection per method x lighting, 3D error against its predicted
standard deviation, speed): ``python benchmarks/bench_stereo.py [--quick] [--json] [-o FILE]``,
the same as ``laserkit bench stereo``; ``--speed-only`` measures the speed table alone."""

import sys

from laserkit.cli.main import main

if __name__ == "__main__":
    if "--speed-only" in sys.argv[1:]:
        from laserkit.bench.stereo import speed_markdown, speed_only

        res = speed_only()
        print(speed_markdown(res["speed"]) + f"\n\nLoad average {res['load_avg']}.")
        raise SystemExit(0)
    raise SystemExit(main(["bench", "stereo", *sys.argv[1:]]))
