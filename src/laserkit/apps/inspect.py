"""The inspect system: laser projection markers end to end.

Camera 1 photographs the wall with its own spots and camera 2's; from them it measures the wall
(subject view) and camera 2's pose (objective view), optionally fused with camera 2's own
photo, and maps camera 2's photos onto the wall. In simulation the renderer makes both
cameras' images from the same scene, so every estimate is compared with ground truth.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.spatial.transform import Rotation

from laserkit.apps.demo import DemoResult
from laserkit.camera import CameraModel, inspect_camera
from laserkit.geometry import Plane, Pose
from laserkit.laser.spots import SpotResult, detect_spots
from laserkit.markers.objective import ObjectiveView, estimate_objective
from laserkit.markers.rig import BeamRig, objective_rig, subject_rig
from laserkit.markers.simulate import rig_in_frame
from laserkit.markers.subject import SubjectView, estimate_subject
from laserkit.sim import Beam, Lighting, Noise, PlanePatch, Scene, SceneCamera, Sensor, render
from laserkit.sim.truth import beam_hits

__all__ = ["InspectSetup", "inspect_scene", "measure_subject", "measure_objective", "pose_error", "run_demo"]


@dataclass(frozen=True)
class InspectSetup:
    """A simulated inspection: both cameras, both rigs, the wall, camera 2's pose (camera 1's
    frame is the world).

    ``true_rig1`` / ``true_rig2`` are the beams as installed (what the renderer uses); the
    estimators get the rigs as calibrated (``rig1`` / ``rig2``).
    """

    cam1: CameraModel
    rig1: BeamRig
    plane: Plane
    cam2: CameraModel | None = None
    rig2: BeamRig | None = None
    cam1_from_cam2: Pose | None = None
    true_rig1: BeamRig | None = None
    true_rig2: BeamRig | None = None
    power_mw: float = 0.02
    waist_mm: float = 0.8
    divergence_mrad: float = 0.3
    ambient_mw_mm2: float = 0.012
    seed: int = 0


def inspect_scene(s: InspectSetup) -> Scene:
    """The renderer's scene of an inspection set-up (world = camera 1's frame)."""
    n = s.plane.normal
    # Local frame of the wall: z along the normal, x roughly along camera 1's x.
    x = np.array([1.0, 0.0, 0.0]) - n[0] * n
    x /= np.linalg.norm(x)
    world_from_wall = Pose.from_rt(np.column_stack([x, np.cross(n, x), n]), s.plane.point, "world", "wall")
    wall = PlanePatch(world_from_wall, None, Noise(np.full(3, 0.55), 0.05, 40.0, seed=s.seed), "wall")
    cams = [SceneCamera("cam1", s.cam1, Pose.identity("world", "cam1"))]
    beams = []
    for b in (s.true_rig1 or s.rig1).beams:
        beams.append(Beam(b.origin_mm, b.direction, b.color, s.power_mw, s.waist_mm, s.divergence_mrad, name=b.name))
    if s.rig2 is not None and s.cam1_from_cam2 is not None:
        r2 = rig_in_frame(s.true_rig2 or s.rig2, s.cam1_from_cam2, "world")
        for b in r2.beams:
            beams.append(Beam(b.origin_mm, b.direction, b.color, s.power_mw, s.waist_mm, s.divergence_mrad,
                              name=b.name))
        if s.cam2 is not None:
            cams.append(SceneCamera("cam2", s.cam2, s.cam1_from_cam2.renamed(dst="world")))
    return Scene(tuple(cams), (wall,), tuple(beams), Lighting(s.ambient_mw_mm2), Sensor(saturation_mw_mm2=0.02),
                 s.seed)


def measure_subject(image: NDArray, camera: CameraModel, rig: BeamRig, method: str = "ml"
                    ) -> tuple[SubjectView, SpotResult]:
    """Detect spots in camera 1's image and measure the wall."""
    spots = detect_spots(image, tuple(sorted(set(rig.colors))))
    return estimate_subject(camera, rig, spots.spots, method=method), spots


def measure_objective(image1: NDArray, cam1: CameraModel, rig1: BeamRig, rig2: BeamRig, *, method: str = "ml",
                      image2: NDArray | None = None, cam2: CameraModel | None = None
                      ) -> tuple[ObjectiveView, SpotResult]:
    """Detect spots in camera 1's (and camera 2's) image and measure camera 2's pose."""
    colors = tuple(sorted(set(rig1.colors) | set(rig2.colors)))
    s1 = detect_spots(image1, colors)
    s2 = detect_spots(image2, colors).spots if image2 is not None else None
    return estimate_objective(cam1, rig1, rig2, s1.spots, method=method, cam2=cam2, spots2=s2), s1


def pose_error(est: Pose, truth: Pose) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Position error (3,) mm and rotation error as a rotation vector (3,) rad, camera 1's axes."""
    dpos = est.t_mm - truth.t_mm
    drot = (Rotation.from_matrix(est.R) * Rotation.from_matrix(truth.R).inv()).as_rotvec()
    return dpos, drot


def run_demo(out_dir: Path, seed: int = 0) -> DemoResult:
    """Render both cameras, measure the wall and camera 2's pose (alone and fused), compare."""
    from laserkit.images import write_image
    from laserkit.markers.mapping import coverage_map, footprint, plot_coverage
    from laserkit.markers.wall import normal_from_angles

    out_dir.mkdir(parents=True, exist_ok=True)
    n = normal_from_angles(np.radians(5.0), np.radians(-8.0))
    plane = Plane(n, 1800.0 * n[2])
    truth = Pose.from_rt(Rotation.from_euler("xyz", [6.0, -4.0, 3.0], degrees=True).as_matrix(), [200.0, -35.0, 500.0],
                         "cam1", "cam2")
    setup = InspectSetup(inspect_camera("cam1"), subject_rig(), plane, inspect_camera("cam2"), objective_rig(),
                         truth, seed=seed)
    scene = inspect_scene(setup)
    img1 = render(scene, "cam1").image
    img2 = render(scene, "cam2").image
    files = [str(write_image(out_dir / "cam1.png", img1)), str(write_image(out_dir / "cam2.png", img2))]
    sv, _ = measure_subject(img1, setup.cam1, setup.rig1)
    summary: dict[str, Any] = {
        "wall_distance_error_mm": sv.distance_mm - 1800.0,
        "wall_theta_x_error_deg": float(np.degrees(sv.theta_x) - 5.0),
        "wall_theta_y_error_deg": float(np.degrees(sv.theta_y) + 8.0),
    }
    heads = [f"wall {sv.distance_mm - 1800.0:+.2f} mm"]
    ok = abs(summary["wall_distance_error_mm"]) < 5.0
    for label, kw in (("alone", {}), ("fused", {"image2": img2, "cam2": setup.cam2})):
        try:
            ov, _ = measure_objective(img1, setup.cam1, setup.rig1, setup.rig2, **kw)  # type: ignore[arg-type]
        except Exception as exc:  # an estimation failure is a result of the demo, reported
            summary[f"cam2_{label}_error"] = str(exc)
            heads.append(f"cam2 {label}: {exc}")
            ok = ok and label == "alone"
            continue
        dpos, drot = pose_error(ov.cam1_from_cam2, truth)
        summary[f"cam2_{label}_position_error_mm"] = float(np.linalg.norm(dpos))
        summary[f"cam2_{label}_rotation_error_deg"] = float(np.degrees(np.linalg.norm(drot)))
        heads.append(f"cam2 {label} {np.linalg.norm(dpos):.1f} mm / {np.degrees(np.linalg.norm(drot)):.2f} deg")
        if label == "fused":
            ok = ok and np.linalg.norm(dpos) < 10.0
            poly = footprint(setup.cam2, ov.cam1_from_cam2, ov.plane)  # type: ignore[arg-type]
            files.append(plot_coverage(coverage_map([poly]), str(out_dir / "coverage.png")))
    hits = beam_hits(scene, "cam1")
    summary["spots_in_view"] = sum(h.visible for h in hits)
    return DemoResult("inspect", bool(ok), summary, "; ".join(heads), files)
