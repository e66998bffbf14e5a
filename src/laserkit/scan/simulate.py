"""Rendered scan folders with ground truth, for tests, benchmarks and the demo.

:func:`simulate_scan` writes what a real scan would leave on disk -- ``frame_0000.png`` ...,
``camera.yaml``, ``sheet.yaml`` (the true sheet), ``scan.yaml`` with the true
``camera_from_belt`` and step -- plus ``truth.json`` with the pieces (in the output convention of
``laserkit scan``) and the rig. The rig and pieces come from :mod:`laserkit.sim.conveyor`.
"""

from __future__ import annotations

import json
import os
from collections.abc import Sequence
from dataclasses import asdict
from pathlib import Path
from typing import Any

import numpy as np

from laserkit._fileio import atomic_write_text
from laserkit.camera import save_camera
from laserkit.errors import InputError
from laserkit.images import write_image
from laserkit.scan.manifest import save_manifest
from laserkit.sim.conveyor import ConveyorRig, PieceSpec, random_pieces, render_scan_frames
from laserkit.triangulation.sheet import save_sheet

__all__ = ["simulate_scan", "scan_travel_mm", "default_step_mm"]


def default_step_mm(rig: ConveyorRig) -> float:
    """The belt step from the pixel footprint: the footprint across the belt at the working
    distance (square sampling of the belt)."""
    return round(rig.footprint_mm(), 4)


def scan_travel_mm(pieces: Sequence[PieceSpec], step_mm: float, margin_mm: float = 25.0) -> np.ndarray:
    """Travel of every frame so that all pieces (upstream of the line at frame 0, y < 0) cross the
    laser line with ``margin_mm`` to spare, shape (F,), mm."""
    if step_mm <= 0:
        raise InputError(f"step_mm must be > 0, got {step_mm}")
    ymin = min(float(p.corners_xy()[:, 1].min()) for p in pieces) if pieces else -margin_mm
    total = max(-ymin + margin_mm, margin_mm)
    return np.arange(int(np.ceil(total / step_mm)) + 1) * step_mm


def simulate_scan(
    out_dir: str | os.PathLike[str],
    pieces: Sequence[PieceSpec] | None = None,
    *,
    rig: ConveyorRig | None = None,
    n_pieces: int = 5,
    touching: int = 1,
    seed: int = 0,
    step_mm: float | None = None,
    n_frames: int | None = None,
    band: bool = True,
    on_frame: Any = None,
) -> dict[str, Any]:
    """Render a scan folder.

    Parameters
    ----------
    out_dir : path
    pieces : sequence of PieceSpec, optional
        Default: :func:`~laserkit.sim.conveyor.random_pieces` (``n_pieces``, ``touching``, ``seed``).
    rig : ConveyorRig, optional
        Default: :meth:`ConveyorRig.design` for 120 mm pieces.
    seed : int
        Pieces (if drawn) and image noise.
    step_mm : float, optional
        Belt step; default :func:`default_step_mm`.
    n_frames : int, optional
        Default: enough for every piece to cross the line (:func:`scan_travel_mm`).
    band : bool
        Render only the rows where the laser can appear (see :mod:`laserkit.sim.conveyor`).

    Returns
    -------
    dict
        The truth written to ``truth.json``.
    """
    rig = rig or ConveyorRig.design(120.0)
    if pieces is None:
        pieces = random_pieces(seed, n_pieces, touching=touching)
    step = float(step_mm) if step_mm is not None else default_step_mm(rig)
    travel = scan_travel_mm(pieces, step)
    if n_frames is not None:
        travel = np.arange(int(n_frames)) * step
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    frames = render_scan_frames(rig, pieces, travel, seed=seed, band=band, on_frame=on_frame)
    for k, img in enumerate(frames):
        write_image(out / f"frame_{k:04d}.png", img)
    save_camera(rig.camera, out / "camera.yaml")
    save_sheet(rig.sheet_plane_cam, out / "sheet.yaml")
    save_manifest(out, camera_file="camera.yaml", sheet="sheet.yaml", camera_from_belt=rig.camera_from_belt,
                  frames="frame_*.png", step_mm=step, description=f"laserkit simulated conveyor scan, seed {seed}")
    truth = {
        "pieces": [p.truth() for p in pieces],
        "step_mm": step,
        "frames": int(travel.size),
        "rig": {"working_distance_mm": rig.working_distance_mm, "triangulation_deg": rig.triangulation_deg,
                "laser_height_mm": rig.laser_height_mm, "footprint_mm": rig.footprint_mm()},
        "specs": [asdict(p) for p in pieces],
        "seed": seed,
    }
    atomic_write_text(out / "truth.json", json.dumps(truth, indent=1))
    return truth
