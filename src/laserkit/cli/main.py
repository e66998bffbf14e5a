"""Entry point of the ``laserkit`` command.

Exit codes (DESIGN.md): 0 ok; 2 usage or bad input; 3 estimation failed; 4 device failure.
A user error prints one line on stderr, no traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from laserkit import __version__
from laserkit.errors import (
    CalibrationError,
    DeviceError,
    EstimationError,
    InputError,
    LaserkitError,
)

__all__ = ["main", "build_parser", "EXIT_OK", "EXIT_INPUT", "EXIT_ESTIMATION", "EXIT_DEVICE"]

EXIT_OK = 0
EXIT_INPUT = 2
EXIT_ESTIMATION = 3
EXIT_DEVICE = 4

# Each command group lives in its own module with ``register(subparsers)``; modules are
# imported when the parser is built, and each imports its heavy dependencies lazily.
_COMMAND_MODULES = (
    "laserkit.cli.cmd_demo",
    "laserkit.cli.cmd_render",
    "laserkit.cli.cmd_calibrate",
    "laserkit.cli.cmd_arm",
    "laserkit.cli.cmd_pose",
    "laserkit.cli.cmd_rig",
    "laserkit.cli.cmd_wall",
    "laserkit.cli.cmd_bench",
    "laserkit.cli.cmd_scan",
    "laserkit.cli.cmd_cell",
    "laserkit.cli.cmd_stereo",
    "laserkit.cli.cmd_track",
)


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> None:  # one line, exit 2
        sys.stderr.write(f"laserkit: error: {message} (see '{self.prog} --help')\n")
        raise SystemExit(EXIT_INPUT)


def build_parser() -> argparse.ArgumentParser:
    parser = _Parser(
        prog="laserkit",
        description="Laser-aided machine vision on robots: inspect, track, pickcell.",
    )
    parser.add_argument("--version", action="version", version=f"laserkit {__version__}")
    parser.add_argument("--traceback", action="store_true", help="show the full traceback on errors")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for name in _COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def exit_code_for(exc: BaseException) -> int:
    """The exit code of a laserkit error."""
    if isinstance(exc, InputError):
        return EXIT_INPUT
    if isinstance(exc, DeviceError):
        return EXIT_DEVICE
    if isinstance(exc, (EstimationError, CalibrationError)):
        return EXIT_ESTIMATION
    return EXIT_ESTIMATION


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or EXIT_OK)
    except LaserkitError as exc:
        if args.traceback:
            raise
        msg = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        sys.stderr.write(f"laserkit: {type(exc).__name__}: {msg}\n")
        return exit_code_for(exc)
    except KeyboardInterrupt:
        sys.stderr.write("laserkit: interrupted\n")
        return 130
    except BrokenPipeError:
        return EXIT_OK


if __name__ == "__main__":  # pragma: no cover
    raise SystemExit(main())
