"""Simulated observations of the markers' systems: exact spot pixels with Gaussian noise (for
bounds checks and fast Monte Carlo), and renderer scenes of the same geometry (for end-to-end
tests and the benchmark, where the noise comes from the rendered images)."""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from laserkit.camera import CameraModel
from laserkit.geometry import Plane, Pose
from laserkit.laser.spots import Spot
from laserkit.markers.bounds import visible_spots
from laserkit.markers.model import spot_points
from laserkit.markers.rig import Beam, BeamRig

__all__ = ["rig_in_frame", "synthetic_spots", "perturb_rig"]


def rig_in_frame(rig: BeamRig, dst_from_rig: Pose, frame: str | None = None) -> BeamRig:
    """The same beams expressed in another frame."""
    beams = tuple(Beam(b.name, b.color, dst_from_rig.apply(b.origin_mm)[0], dst_from_rig.rotate(b.direction)[0])
                  for b in rig.beams)
    return BeamRig(beams, frame or dst_from_rig.dst)


def perturb_rig(rig: BeamRig, angle_std_rad: float, origin_std_mm: float, rng: np.random.Generator,
                declare: bool = False) -> BeamRig:
    """A rig with random errors: each beam's direction tilted by a small angle (std per axis)
    and its origin moved (std per axis). With ``declare`` the beams carry those standard
    deviations as their calibration uncertainty (a calibrated rig as the estimators get it)."""
    beams = []
    for b in rig.beams:
        d = b.direction + rng.normal(0.0, angle_std_rad, 3)
        o = b.origin_mm + rng.normal(0.0, origin_std_mm, 3)
        beams.append(Beam(b.name, b.color, o, d, angle_std_rad if declare else 0.0,
                          origin_std_mm if declare else 0.0))
    return BeamRig(tuple(beams), rig.frame)


def _spots(camera: CameraModel, rig: BeamRig, pts: NDArray, sigma_px: float, rng: np.random.Generator
           ) -> list[Spot]:
    vis = visible_spots(camera, pts)
    out = []
    if vis.any():
        uv = camera.project(pts[vis]) + rng.normal(0.0, sigma_px, (int(vis.sum()), 2))
        for (u, v), b in zip(uv, [b for b, ok in zip(rig.beams, vis, strict=True) if ok], strict=True):
            out.append(Spot(float(u), float(v), b.color, sigma_px, 100.0, 12, 1.5, 50.0, False, 1.0))
    return out


def synthetic_spots(
    cam1: CameraModel,
    rig1: BeamRig,
    plane: Plane,
    sigma_px: float,
    rng: np.random.Generator,
    rig2: BeamRig | None = None,
    cam1_from_cam2: Pose | None = None,
    cam2: CameraModel | None = None,
) -> tuple[list[Spot], list[Spot] | None]:
    """Detected-spot lists as a perfect detector with Gaussian centre noise would give them.

    Returns camera 1's spots (its own and, with ``rig2``, camera 2's; shuffled) and, with
    ``cam2``, camera 2's spots of both rigs; spots outside an image are left out.
    """
    pts = [spot_points(rig1, plane)]
    rigs = [rig1]
    if rig2 is not None and cam1_from_cam2 is not None:
        r2 = rig_in_frame(rig2, cam1_from_cam2, "cam1")
        pts.append(spot_points(r2, plane))
        rigs.append(r2)
    spots1 = [s for r, p in zip(rigs, pts, strict=True) for s in _spots(cam1, r, p, sigma_px, rng)]
    rng.shuffle(spots1)  # type: ignore[arg-type]
    spots2 = None
    if cam2 is not None and cam1_from_cam2 is not None:
        c2 = cam1_from_cam2.inverse()
        spots2 = [s for r, p in zip(rigs, pts, strict=True) for s in _spots(cam2, r, c2.apply(p), sigma_px, rng)]
    return spots1, spots2
