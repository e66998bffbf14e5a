"""Shared pieces of the command line: output, errors, progress."""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Iterable, Iterator
from typing import Any, TypeVar

import numpy as np

__all__ = ["emit", "add_json_flag", "progress", "to_jsonable", "Command"]

T = TypeVar("T")

Command = Callable[[argparse.Namespace], int]


def to_jsonable(obj: Any) -> Any:
    """Convert numpy scalars and arrays (recursively) to plain JSON types; refuse NaN."""
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return [to_jsonable(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return to_jsonable(obj.tolist())
    if isinstance(obj, np.bool_):
        return bool(obj)
    if isinstance(obj, np.integer):
        return int(obj)
    if isinstance(obj, (float, np.floating)):
        f = float(obj)
        if not np.isfinite(f):
            # JSON has no NaN; a NaN here is a bug upstream, never a silent value.
            raise ValueError("refusing to write a non-finite number to JSON")
        return f
    return obj


def add_json_flag(p: argparse.ArgumentParser) -> None:
    p.add_argument("--json", action="store_true", help="print exactly one JSON object on stdout")


def emit(
    args: argparse.Namespace, result: dict[str, Any], human: Callable[[dict[str, Any]], str] | None = None
) -> None:
    """Print ``result`` as one JSON object (``--json``) or as human-readable text."""
    if getattr(args, "json", False):
        sys.stdout.write(json.dumps(to_jsonable(result)) + "\n")
    elif human is not None:
        sys.stdout.write(human(result).rstrip("\n") + "\n")
    else:
        sys.stdout.write(json.dumps(to_jsonable(result), indent=2) + "\n")
    sys.stdout.flush()


def progress(items: Iterable[T], total: int | None = None, desc: str = "", enabled: bool = True) -> Iterator[T]:
    """A progress bar on stderr (tqdm) around an iterable; silent when not a terminal or disabled."""
    if not enabled or not sys.stderr.isatty():
        yield from items
        return
    from tqdm import tqdm

    yield from tqdm(items, total=total, desc=desc, leave=False, file=sys.stderr)


def progress_callback(desc: str, enabled: bool = True) -> Callable[[int, int], None] | None:
    """A ``callback(done, total)`` that draws a progress bar on stderr, or None when off."""
    if not enabled or not sys.stderr.isatty():
        return None
    from tqdm import tqdm

    bar: dict[str, Any] = {}

    def cb(done: int, total: int) -> None:
        if "bar" not in bar:
            bar["bar"] = tqdm(total=total, desc=desc, leave=False, file=sys.stderr)
        b = bar["bar"]
        b.update(done - b.n)
        if done >= total:
            b.close()

    return cb
