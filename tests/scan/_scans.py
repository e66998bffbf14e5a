"""A small rendered scan shared by the scan and CLI tests (rendered once per test session)."""

from __future__ import annotations

import atexit
import json
import shutil
import tempfile
from functools import cache
from pathlib import Path

import numpy as np

from laserkit.camera import mono_camera
from laserkit.sim.conveyor import ConveyorRig, PieceSpec

#: The profiler camera at half resolution (320x240: 0.51-0.6 mm per pixel on the belt, the same
#: field of view) and a 0.6 mm step: a scan of ~150 frames renders in a few seconds.
STEP_MM = 0.6

PIECES = (
    PieceSpec((-38.0, -40.0), np.radians(28.0), 42.0, 24.0, 18.0, 11, "tilted"),
    # Two pieces of different heights touching along an edge.
    PieceSpec((22.0, -52.0), np.radians(-8.0), 36.0, 22.0, 9.0, 12, "low"),
    PieceSpec((0.0, 0.0), np.radians(-8.0), 30.0, 14.0, 24.0, 13, "high"),   # placed by _touching_pieces
)


def small_rig() -> ConveyorRig:
    return ConveyorRig.design(120.0, camera=mono_camera("profiler").scaled(0.5))


def _touching_pieces() -> tuple[PieceSpec, ...]:
    low, high = PIECES[1], PIECES[2]
    # Put "high" exactly against the long side of "low" (both turned by -8 deg).
    a = low.angle_rad
    v = np.array([-np.sin(a), np.cos(a)])
    c = np.asarray(low.center_xy_mm) + v * (low.width_mm / 2 + high.width_mm / 2)
    return (PIECES[0], low, PieceSpec(tuple(c), a, high.length_mm, high.width_mm, high.height_mm, 13, "high"))


@cache
def small_scan() -> tuple[Path, dict]:
    """Folder of a rendered scan (frames, scan.yaml, camera.yaml, sheet.yaml, truth.json)."""
    from laserkit.scan.simulate import simulate_scan

    root = Path(tempfile.mkdtemp(prefix="laserkit-scan-test-"))
    atexit.register(shutil.rmtree, root, True)
    folder = root / "scan"
    simulate_scan(folder, _touching_pieces(), rig=small_rig(), step_mm=STEP_MM, seed=5)
    return folder, json.loads((folder / "truth.json").read_text())


def copy_scan(dst: Path) -> Path:
    """A copy of the small scan that a test may modify."""
    src, _ = small_scan()
    shutil.copytree(src, dst)
    return dst
