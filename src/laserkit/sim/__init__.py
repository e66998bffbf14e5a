"""Simulation: scenes, the physically based renderer, ground truth and emulated devices."""

from laserkit.sim.lasers import Beam, Laser, Sheet
from laserkit.sim.renderer import Rendering, nearest_hit, occluded, render
from laserkit.sim.scene import (
    Lighting,
    PointLight,
    Scene,
    SceneCamera,
    load_scene,
    look_at,
    pose_from_spec,
    scene_from_dict,
)
from laserkit.sim.sensor import Sensor
from laserkit.sim.surfaces import Box, HeightField, PlanePatch, Surface, chessboard_surface
from laserkit.sim.textures import Checker, Constant, Noise, Texture

__all__ = [
    "Scene",
    "SceneCamera",
    "Lighting",
    "PointLight",
    "Sensor",
    "load_scene",
    "scene_from_dict",
    "look_at",
    "pose_from_spec",
    "Surface",
    "PlanePatch",
    "Box",
    "HeightField",
    "chessboard_surface",
    "Texture",
    "Constant",
    "Checker",
    "Noise",
    "Laser",
    "Beam",
    "Sheet",
    "Rendering",
    "render",
    "nearest_hit",
    "occluded",
]
