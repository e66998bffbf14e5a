"""Speed of the core paths, each beside a baseline measured in the same run.

Times are CPU seconds of this process (``time.process_time``) pinned to one core with OpenCV on
one thread, medians of repeats: the machines are shared, and wall-clock times move with the load.
"""

from __future__ import annotations

import os
import platform
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from laserkit.bench._timing import cpu_median, one_core

__all__ = ["run", "markdown", "median_cpu_s", "machine"]


def median_cpu_s(fn: Callable[[], Any], repeats: int, warmup: int = 1) -> float:
    """Median CPU time of ``fn`` over ``repeats`` calls, seconds."""
    return cpu_median(fn, repeats, warmup=warmup)


def machine() -> dict[str, Any]:
    import cv2

    return {"processor": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
            "python": platform.python_version(), "numpy": np.__version__, "opencv": cv2.__version__,
            "load_avg": [round(v, 2) for v in os.getloadavg()]}


def run(quick: bool = False, progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Measure the renderer, the spot detector and the markers' solvers against baselines."""
    import cv2

    from laserkit.apps.inspect import InspectSetup, inspect_scene
    from laserkit.camera import inspect_camera, webcam_camera
    from laserkit.geometry import Plane, Pose
    from laserkit.laser.spots import detect_spots
    from laserkit.markers.objective import estimate_objective
    from laserkit.markers.rig import objective_rig, subject_rig
    from laserkit.markers.subject import estimate_subject
    from laserkit.sim import render

    reps = 3 if quick else 7
    rows: list[dict[str, Any]] = []
    with one_core():
        truth = Pose.from_rt(Rotation.from_euler("xyz", [8.0, -5.0, 2.0], degrees=True).as_matrix(),
                             [200.0, -35.0, 600.0], "cam1", "cam2")
        plane = Plane([0.0, 0.0, 1.0], 1800.0)
        for cam in (webcam_camera("cam1"), inspect_camera("cam1")):
            setup = InspectSetup(cam, subject_rig(), plane, cam.with_(name="cam2"), objective_rig(), truth)
            sc = inspect_scene(setup)
            frame = render(sc, "cam1").image
            t_render = median_cpu_s(lambda sc=sc: render(sc, "cam1"), max(2, reps // 2))
            t_copy = median_cpu_s(lambda f=frame: f.copy(), 20)
            t_blur = median_cpu_s(lambda f=frame: cv2.GaussianBlur(f, (0, 0), 0.7), 10)
            rows.append({"task": f"render {cam.width}x{cam.height} RGB frame (8 spots, textured wall)",
                         "cpu_ms": 1e3 * t_render, "baseline": "cv2.GaussianBlur of the frame",
                         "baseline_ms": 1e3 * t_blur, "ratio": t_render / t_blur, "copy_ms": 1e3 * t_copy})
            if progress:
                progress(len(rows), 7)
            colors = ("green", "red")
            t_det = median_cpu_s(lambda f=frame, c=colors: detect_spots(f, c), reps)
            rows.append({"task": f"detect spots, {cam.width}x{cam.height}", "cpu_ms": 1e3 * t_det,
                         "baseline": "cv2.GaussianBlur of the frame", "baseline_ms": 1e3 * t_blur,
                         "ratio": t_det / t_blur, "copy_ms": 1e3 * t_copy})
        spots = detect_spots(frame, ("green", "red")).spots
        frame2 = render(sc, "cam2").image
        spots2 = detect_spots(frame2, ("green", "red")).spots
        cam = inspect_camera("cam1")
        rig1, rig2 = subject_rig(), objective_rig()
        t_subj = median_cpu_s(lambda: estimate_subject(cam, rig1, spots), reps * 3)
        rows.append({"task": "subject view (ml), correspondence included", "cpu_ms": 1e3 * t_subj})
        t_obj = median_cpu_s(lambda: estimate_objective(cam, rig1, rig2, spots), reps)
        rows.append({"task": "objective view (ml, camera 1 alone), correspondence included", "cpu_ms": 1e3 * t_obj})
        t_fus = median_cpu_s(lambda: estimate_objective(cam, rig1, rig2, spots, cam2=cam, spots2=spots2), reps)
        rows.append({"task": "objective view (ml, fused), correspondence included", "cpu_ms": 1e3 * t_fus})
        rows.append({"task": "detection + objective (alone), 2592x1944 frame", "cpu_ms": 1e3 * (t_det + t_obj),
                     "target_ms": 50.0})
        # One frame's search is one case: the number of assignments, starts and basins (and
        # hence the time) depends on where camera 2 is. Every geometry of bench markers'
        # objective experiments, synthetic spots (0.05 px), three calibration draws each.
        times = _objective_times(cam, 1 if quick else 3)
        rows.append({"task": f"objective view (ml, camera 1 alone), {len(times)} solves over the published "
                             "geometries: median", "cpu_ms": float(np.median(times)),
                     "max_ms": float(np.max(times))})
        rows.append({"task": f"the same: 90th percentile (max {np.max(times):.0f} ms)",
                     "cpu_ms": float(np.percentile(times, 90))})
        rows.append({"task": "detection + objective (alone), median over the geometries",
                     "cpu_ms": 1e3 * t_det + float(np.median(times)), "target_ms": 50.0})
        if progress:
            progress(7, 7)
    return {"rows": rows, "machine": machine(), "quick": quick}


def _objective_times(cam: Any, draws: int) -> NDArray[np.float64]:
    """CPU ms of camera 1's objective view (correspondence included) for every camera-2 pose of
    the published experiments (7 positions, 0-60 deg about each axis in 15 deg steps)."""
    import time

    from laserkit.bench.markers import POSITIONS, _rigs, objective_geometries
    from laserkit.errors import EstimationError
    from laserkit.markers.objective import estimate_objective
    from laserkit.markers.simulate import synthetic_spots

    rigs = _rigs(0)
    rng = np.random.default_rng(1)
    cases = [(plane, truth) for _, _, plane, truth, _ in objective_geometries(POSITIONS, [0.0, 15.0, 30.0, 45.0, 60.0])]
    out = []
    for plane, truth in cases:
        spots, _ = synthetic_spots(cam, rigs["true1"], plane, 0.05, rng, rigs["true2"], truth)
        for k in range(draws):
            t0 = time.process_time()
            try:
                estimate_objective(cam, rigs["cal1"][k], rigs["cal2"][k], spots)
            except EstimationError:
                pass  # ambiguous or too few spots: the time is still spent
            out.append(1e3 * (time.process_time() - t0))
    return np.array(out)


def markdown(result: dict[str, Any]) -> str:
    lines = ["| task | CPU ms (median) | baseline | baseline ms | ratio |", "|---|---|---|---|---|"]
    for r in result["rows"]:
        b = r.get("baseline", "")
        extra = f" (target {r['target_ms']:.0f})" if "target_ms" in r else ""
        lines.append(f"| {r['task']} | {r['cpu_ms']:.1f}{extra} | {b} | "
                     f"{r['baseline_ms']:.1f} | {r['ratio']:.1f} |" if b else
                     f"| {r['task']} | {r['cpu_ms']:.1f}{extra} | | | |")
    m = result["machine"]
    lines += ["", f"Machine: {m['processor']}, {m['cpus']} CPUs, Python {m['python']}, numpy {m['numpy']}, "
                  f"OpenCV {m['opencv']} (one pinned core), load average {m['load_avg']}."]
    return "\n".join(lines)
