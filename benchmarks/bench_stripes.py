"""Stripe extraction accuracy and speed: ``python benchmarks/bench_stripes.py [--quick] [--json]``
(the same as ``laserkit bench stripes``)."""

from laserkit.cli.main import main

if __name__ == "__main__":
    import sys

    raise SystemExit(main(["bench", "stripes", *sys.argv[1:]]))
