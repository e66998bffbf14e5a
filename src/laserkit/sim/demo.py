"""The renderer's part of ``laserkit demo``: a laser spot and a laser sheet, rendered with noise,
their measured centres compared with the exact ground truth."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from laserkit.apps.demo import DemoResult
from laserkit.camera import inspect_camera, mono_camera
from laserkit.geometry import Pose
from laserkit.images import write_image
from laserkit.sim.lasers import Beam, Sheet
from laserkit.sim.renderer import render
from laserkit.sim.scene import Lighting, Scene, SceneCamera, look_at
from laserkit.sim.sensor import Sensor
from laserkit.sim.surfaces import PlanePatch
from laserkit.sim.textures import Constant, Noise
from laserkit.sim.truth import beam_hits, sheet_profile

__all__ = ["run_demo", "spot_scene", "sheet_scene"]


def spot_scene(distance_mm: float = 2000.0, seed: int = 0) -> Scene:
    """The inspection camera facing a concrete-like wall with one red pointer spot."""
    cam = inspect_camera("cam1")
    wall = PlanePatch(Pose.from_rt(np.diag([1.0, -1.0, -1.0]), [0, 0, distance_mm], "world", "wall"), None,
                      Noise(np.full(3, 0.55), 0.05, 40.0, seed=seed), "wall")
    beam = Beam([80.0, -60.0, 0.0], [0.0, 0.0, 1.0], "red", 0.02, 0.8, 0.3, name="r1")
    return Scene((SceneCamera("cam1", cam, Pose.identity("world", "cam1")),), (wall,), (beam,),
                 Lighting(0.012), Sensor(saturation_mw_mm2=0.02), seed)


def sheet_scene(seed: int = 0) -> Scene:
    """The profiler's mono camera over a belt crossed by a red laser sheet."""
    cam = mono_camera("profiler")
    belt = PlanePatch(Pose.identity("world", "belt"), None, Constant(np.full(3, 0.45)), "belt")
    sheet = Sheet([0.0, 0.0, 450.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0], 70.0, "red", 40.0, 0.3, 0.5, 450.0)
    return Scene((SceneCamera("profiler", cam, look_at([0, -150, 400], [0, 0, 0], up=[0, 1, 0], src="profiler")),),
                 (belt,), (sheet,), Lighting(0.01), Sensor(mono=True, saturation_mw_mm2=0.06), seed)


def _spot_centroid(img: np.ndarray, uv: np.ndarray, half: int = 7) -> np.ndarray:
    u0, v0 = int(round(uv[0])), int(round(uv[1]))
    win = img[v0 - half : v0 + half + 1, u0 - half : u0 + half + 1].astype(float)
    ring = np.concatenate([win[0], win[-1], win[:, 0], win[:, -1]])
    w = np.clip(win - np.median(ring), 0, None)
    yy, xx = np.mgrid[v0 - half : v0 + half + 1, u0 - half : u0 + half + 1]
    return np.array([(w * xx).sum() / w.sum(), (w * yy).sum() / w.sum()])


def run_demo(out_dir: Path, seed: int = 0) -> DemoResult:
    out_dir.mkdir(parents=True, exist_ok=True)
    sc = spot_scene(seed=seed)
    r = render(sc)
    hit = beam_hits(sc)[0]
    # Red minus green: the grey wall texture cancels, the red spot stays.
    c = _spot_centroid(r.image[:, :, 0].astype(float) - r.image[:, :, 1], hit.pixel)
    spot_err = float(np.linalg.norm(c - hit.pixel))
    f1 = write_image(out_dir / "spot.png", r.image)
    ss = sheet_scene(seed)
    rs = render(ss)
    u, v, _ = sheet_profile(ss)
    img = rs.image.astype(float)
    errs = []
    for ui, vi in zip(u.astype(int), v, strict=True):
        v0 = int(round(vi))
        lo, hi = max(v0 - 6, 0), min(v0 + 7, img.shape[0])
        col = np.clip(img[lo:hi, ui] - np.median(img[:, ui]), 0, None)
        if col.sum() > 0:
            errs.append((col * np.arange(lo, hi)).sum() / col.sum() - vi)
    stripe_rms = float(np.sqrt(np.mean(np.square(errs)))) if errs else float("inf")
    f2 = write_image(out_dir / "stripe.png", rs.image)
    ok = spot_err < 0.3 and stripe_rms < 0.3
    return DemoResult(
        "renderer", ok,
        {"spot_centroid_error_px": spot_err, "stripe_centroid_rms_px": stripe_rms, "stripe_columns": len(errs)},
        f"spot centroid error {spot_err:.3f} px; stripe centroid RMS {stripe_rms:.3f} px over {len(errs)} columns "
        "(plain centroids)",
        [str(f1), str(f2)],
    )
