"""``laserkit demo``: every system in simulation, a summary row each and report files.

Each system contributes a module with ``run_demo(out_dir, seed) -> DemoResult``; the list
below is the order they run in.
"""

from __future__ import annotations

import importlib
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["DemoResult", "DEMO_PARTS", "run_demo"]

DEMO_PARTS: tuple[tuple[str, str], ...] = (
    ("renderer", "laserkit.sim.demo"),
    ("inspect", "laserkit.apps.inspect"),
    ("pickcell-scan", "laserkit.apps.scan_demo"),
    ("pickcell", "laserkit.apps.pickcell"),
    ("track", "laserkit.apps.track_sim"),
)


@dataclass
class DemoResult:
    """What one system's demo measured.

    Attributes
    ----------
    name : str
        System name.
    ok : bool
        Whether the measured errors are within the demo's own acceptance limits.
    summary : dict
        Key numbers (units in the key names).
    headline : str
        One line for the summary table.
    files : list of str
        Report files written.
    elapsed_s : float
        Wall time of the part.
    """

    name: str
    ok: bool
    summary: dict[str, Any]
    headline: str
    files: list[str] = field(default_factory=list)
    elapsed_s: float = 0.0


def run_demo(
    out_dir: str | Path,
    seed: int = 0,
    only: list[str] | None = None,
    on_part: Callable[[str], None] | None = None,
) -> list[DemoResult]:
    """Run the demo parts (all, or those named in ``only``) and return their results."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    results = []
    for name, module in DEMO_PARTS:
        if only and name not in only:
            continue
        if on_part:
            on_part(name)
        t0 = time.perf_counter()
        res: DemoResult = importlib.import_module(module).run_demo(out / name, seed)
        res.elapsed_s = time.perf_counter() - t0
        results.append(res)
    return results
