"""Laser projection markers (inspect): beam rigs, subject view, objective view, accuracy
bounds, rig design and calibration, wall mapping."""

from laserkit.markers.bounds import (
    ObjectiveBound,
    SubjectBound,
    objective_crb,
    subject_crb,
)
from laserkit.markers.calibrate import (
    BeamCalibration,
    calibrate_beams,
)
from laserkit.markers.mapping import (
    coverage_map,
    footprint,
    pixel_distance_mm,
    wall_frame,
)
from laserkit.markers.objective import (
    ObjectiveView,
    estimate_objective,
)
from laserkit.markers.rig import (
    Beam,
    BeamRig,
    load_rig,
    objective_rig,
    rig_from_dict,
    rig_preset,
    save_rig,
    subject_rig,
)
from laserkit.markers.subject import (
    AssignedSpot,
    SubjectView,
    estimate_subject,
    solve_subject_ml,
    solve_subject_paper,
)
from laserkit.markers.wall import (
    normal_from_angles,
    wall_angles,
)

__all__ = [
    "Beam",
    "BeamRig",
    "load_rig",
    "save_rig",
    "rig_from_dict",
    "subject_rig",
    "objective_rig",
    "rig_preset",
    "SubjectView",
    "AssignedSpot",
    "estimate_subject",
    "solve_subject_ml",
    "solve_subject_paper",
    "ObjectiveView",
    "estimate_objective",
    "SubjectBound",
    "ObjectiveBound",
    "subject_crb",
    "objective_crb",
    "BeamCalibration",
    "calibrate_beams",
    "footprint",
    "coverage_map",
    "pixel_distance_mm",
    "wall_frame",
    "wall_angles",
    "normal_from_angles",
]
