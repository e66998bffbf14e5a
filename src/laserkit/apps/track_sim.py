"""The track system in simulation, with ground truth.

The world frame is the arm's base frame (``world_from_base`` = identity): x forward, y left,
z up (``docs/kinematics.md``). In it stand

* the arm (:func:`~laserkit.robot.arm.published_arm`), driven through the real
  :class:`~laserkit.devices.dynamixel.DynamixelBus` talking to an
  :class:`~laserkit.sim.dynamixel_bus.EmulatedDynamixelBus` of three MX-64 on a pty (a
  :class:`~laserkit.sim.dynamixel_bus.ManualClock` makes the motion deterministic);
* two 640x480 webcams on its tool: ``world_from_left = base_from_tool(q) @ tool_from_cam`` and
  ``world_from_right = world_from_left @ left_from_right`` (:func:`track_rig`); the true
  ``tool_from_cam`` is the nominal mount (camera axes along the tool's, the left camera 50 mm
  left of and 40 mm above the laser, 20 mm behind its aperture) with a mounting error of about
  1.5 deg and 2.7 mm (:data:`TRUE_TOOL_FROM_CAM`);
* a white board (albedo 0.85, 1200 x 900 mm) ``distance_mm`` in front of the laser aperture at
  the home posture, possibly tilted, a grey wall 600 mm behind it, ambient light and a lamp whose
  Phong highlight makes glare on the board (:data:`LIGHTING`);
* a green laser pointer on a tripod beside the arm, aimed at the moving target on the board
  (the green dot), and the arm's own red laser along the tool z axis from the tool origin: it
  hits the board where the arm points and is seen in the images next to the green dot.

Each step renders the pair at the servos' present posture, runs :meth:`Tracker.step` on it,
and measures the **hit error**: the distance on the board between the green dot the images were
taken of and where the red beam meets the board after the move (mm, exact ray-plane
intersections). It also records the triangulated dot's 3D error against the true dot and its
predicted standard deviation.

Hand-eye (``tool_from_cam`` given to the tracker), selectable:

``true``
    The simulation's own ``tool_from_cam``.
``calibrated``
    :func:`~laserkit.robot.hand_eye.calibrate_hand_eye` (PARK) on simulated chessboard views
    (:func:`simulate_hand_eye`: 20 views of a 9x6 board of 25 mm squares at about 450 mm,
    corners projected through the left camera with 0.15 px Gaussian noise, then
    ``cv2.solvePnP``). Not rendered: projected corners with noise stand for a corner detector.
``measured``
    The published simplification :func:`~laserkit.robot.hand_eye.measured_hand_eye`: the nominal
    mount rotation (camera axes = tool axes) and the offset measured with a ruler (1 mm off per
    axis); its error is the mounting error, about 1.5 deg.
``perturbed``
    The true one turned by ``hand_eye_error_deg`` about a random axis and shifted by
    ``hand_eye_error_mm`` in a random direction (for the error-growth study).

The stereo rig given to the tracker is the simulation's exact rig (a calibration error of the
rig is not modelled). The emulated servos have no backlash (an MX-64's is about 0.3 deg), and
every step waits for the arm to stop before the next pair is taken.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from laserkit.apps.track import DetectOptions, StepRecord, Tracker, TrackOptions, summarize
from laserkit.camera import webcam_camera
from laserkit.camera.stereo import StereoRig
from laserkit.errors import DeviceError, InputError
from laserkit.geometry import Pose, matrix_from_euler, rot_x, rot_y
from laserkit.robot.arm import Arm, published_arm
from laserkit.robot.hand_eye import HandEyeResult, calibrate_hand_eye, measured_hand_eye
from laserkit.robot.pointing import UnreachableError
from laserkit.sim.lasers import Beam
from laserkit.sim.scene import Lighting, PointLight, Scene, SceneCamera
from laserkit.sim.sensor import Sensor
from laserkit.sim.spectrum import LASER_COLORS
from laserkit.sim.surfaces import PlanePatch
from laserkit.sim.textures import Constant

__all__ = [
    "NOMINAL_TOOL_FROM_CAM",
    "TRUE_TOOL_FROM_CAM",
    "HAND_EYE_MODES",
    "LIGHTING",
    "track_rig",
    "TrackWorld",
    "simulate_hand_eye",
    "SimConfig",
    "SimResult",
    "run_sim",
    "run_demo",
    "error_stats",
]

#: Camera axes in the tool frame: x_cam = -y_tool, y_cam = x_tool, z_cam = z_tool (the beam).
_R_NOMINAL = np.array([[0.0, 1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
#: The design mount of the left camera (what a drawing says).
NOMINAL_TOOL_FROM_CAM = Pose.from_rt(_R_NOMINAL, [-40.0, 50.0, -20.0], "tool", "cam")
#: The mount as built: 1.5 deg and 2.7 mm from the design.
TRUE_TOOL_FROM_CAM = Pose.from_rt(_R_NOMINAL @ matrix_from_euler("xyz", np.radians([0.8, -1.1, 0.6])),
                                  [-38.5, 49.0, -18.0], "tool", "cam")
HAND_EYE_MODES = ("true", "calibrated", "measured", "perturbed")

_BOARD_SIZE_MM = (1200.0, 900.0)
_BOARD_ALBEDO = 0.85
_APERTURE_HOME = np.array([118.0, 0.0, 200.0])  # tool origin at q = 0 (docs/kinematics.md)


def track_rig() -> StereoRig:
    """The simulated stereo pair: two webcams (slightly different intrinsics), 100 mm apart,
    the right one turned 0.8 deg inward."""
    left = webcam_camera("left")
    right = webcam_camera("right").with_(fx=589.0, fy=588.0, cx=321.0, cy=238.0,
                                         dist=np.array([0.07, -0.18, 0.0005, -0.0003, 0.0]))
    R = rot_y(math.radians(-0.8)) @ rot_x(math.radians(0.2))
    return StereoRig.from_rt(left, right, R, [-100.0, 0.4, 0.8])


def _lamp(distance_mm: float, ambient: float, specular: float) -> PointLight:
    # Above and to the left, between the arm and the board: its mirror image in the board puts
    # the highlight in the upper left of the view. Intensity scaled so the lamp adds about 40 %
    # of the ambient irradiance on the board at any distance.
    pos = _APERTURE_HOME + [0.45 * distance_mm, 0.45 * distance_mm, 0.5 * distance_mm]
    return PointLight(pos, 0.4 * ambient * (0.8 * distance_mm) ** 2, shadows=False, specular=specular,
                      shininess=40.0)


#: Lighting presets: ambient irradiance (mW/mm^2; the sensor saturates at 0.02 on white) and
#: the lamp's specular glare. The board reads about 16 / 65 / 170 DN under dim / office /
#: bright light; ``glare`` is office light with a strong highlight that saturates.
LIGHTING: dict[str, tuple[float, float]] = {
    "dim": (0.0015, 0.0),
    "office": (0.006, 0.3),
    "bright": (0.016, 0.0),
    "glare": (0.006, 2.0),
}


@dataclass(frozen=True)
class TrackWorld:
    """The simulated set-up (see the module docstring).

    Parameters
    ----------
    distance_mm : float
        Board centre in front of the laser aperture at the home posture, mm (600-2000 typical).
    board_tilt_deg : (float, float)
        Board turned about its vertical and its horizontal axis, deg.
    lighting : str
        One of :data:`LIGHTING`.
    green_power_mw, red_power_mw : float
        Laser powers: the green dot is about 4x saturated at 600 mm and peaks 40-60 DN above the
        board at 2000 mm (office light).
    seed : int
        Noise seed of the renders.
    arm : Arm
    rig : StereoRig
    tool_from_cam : Pose
        The true mount of the left camera.
    sensor : Sensor
    """

    distance_mm: float = 1000.0
    board_tilt_deg: tuple[float, float] = (0.0, 0.0)
    lighting: str = "office"
    green_power_mw: float = 0.25
    red_power_mw: float = 0.12
    seed: int = 0
    arm: Arm = field(default_factory=published_arm)
    rig: StereoRig = field(default_factory=track_rig)
    tool_from_cam: Pose = TRUE_TOOL_FROM_CAM
    sensor: Sensor = field(default_factory=Sensor)

    def __post_init__(self) -> None:
        if not 100.0 <= self.distance_mm <= 10_000.0:
            raise InputError(f"distance_mm must be in 100..10000 mm, got {self.distance_mm}")
        if self.lighting not in LIGHTING:
            raise InputError(f"lighting: expected one of {sorted(LIGHTING)}, got {self.lighting!r}")

    # -- geometry
    @property
    def world_from_board(self) -> Pose:
        """Board frame: origin at its centre, x to the robot's right (-y), y up, z toward the robot."""
        R0 = np.column_stack([[0.0, -1.0, 0.0], [0.0, 0.0, 1.0], [-1.0, 0.0, 0.0]])
        a, b = np.radians(self.board_tilt_deg)
        R = R0 @ rot_y(a) @ rot_x(b)
        return Pose.from_rt(R, _APERTURE_HOME + [self.distance_mm, 0.0, 0.0], "world", "board")

    @property
    def board_normal(self) -> NDArray[np.float64]:
        return self.world_from_board.R[:, 2]

    def on_board(self, ab_mm: ArrayLike) -> NDArray[np.float64]:
        """World point (3,) of board coordinates (a, b) mm (a right, b up from the centre)."""
        a, b = np.asarray(ab_mm, dtype=np.float64).reshape(2)
        return self.world_from_board.apply([a, b, 0.0])[0]

    def hit_on_board(self, origin: NDArray, direction: NDArray) -> NDArray[np.float64] | None:
        """Where a ray meets the board's plane (world, mm), None if it does not (or off the board)."""
        n, c = self.board_normal, self.world_from_board.t_mm
        den = float(direction @ n)
        if abs(den) < 1e-12:
            return None
        t = float((c - origin) @ n) / den
        if t <= 0:
            return None
        p = origin + t * direction
        ab = (p - c) @ self.world_from_board.R[:, :2]
        if abs(ab[0]) > _BOARD_SIZE_MM[0] / 2 or abs(ab[1]) > _BOARD_SIZE_MM[1] / 2:
            return None
        return p

    def red_hit(self, q: ArrayLike) -> NDArray[np.float64] | None:
        """Where the arm's laser meets the board at posture ``q`` (world, mm)."""
        o, d = self.arm.beam_in_base(q)
        return self.hit_on_board(np.asarray(o), np.asarray(d))

    @property
    def pointer_mm(self) -> NDArray[np.float64]:
        """The green pointer's position (world): on a tripod to the arm's right."""
        return np.array([100.0 + 0.25 * self.distance_mm, -450.0, 450.0])

    def cameras(self, q: ArrayLike) -> tuple[SceneCamera, SceneCamera]:
        world_from_left = (self.arm.base_from_tool(q) @ self.tool_from_cam).renamed(dst="world", src="left")
        world_from_right = (world_from_left @ self.rig.left_from_right).renamed(src="right")
        return (SceneCamera("left", self.rig.left, world_from_left),
                SceneCamera("right", self.rig.right, world_from_right))

    def scene(self, q: ArrayLike, target_world_mm: ArrayLike | None, *, red: bool = True, seed: int = 0) -> Scene:
        """The scene with the arm at ``q`` and the green dot at ``target_world_mm`` (None: off)."""
        board = PlanePatch(self.world_from_board, _BOARD_SIZE_MM, Constant(np.full(3, _BOARD_ALBEDO)), "board")
        wb = self.world_from_board
        wall = PlanePatch(Pose.from_rt(wb.R, wb.t_mm - 600.0 * self.board_normal, "world", "wall"), None,
                          Constant(np.full(3, 0.4)), "wall")
        lasers: list[Beam] = []
        if target_world_mm is not None:
            tgt = np.asarray(target_world_mm, dtype=np.float64).reshape(3)
            lasers.append(Beam(self.pointer_mm, tgt - self.pointer_mm, LASER_COLORS["green"], self.green_power_mw,
                               1.0, 0.5, name="green"))
        if red:
            o, d = self.arm.beam_in_base(q)
            lasers.append(Beam(np.asarray(o), np.asarray(d), LASER_COLORS["red"], self.red_power_mw, 1.0, 0.5,
                               name="red"))
        ambient, spec = LIGHTING[self.lighting]
        points = (_lamp(self.distance_mm, ambient, spec),) if spec > 0 else ()
        return Scene(self.cameras(q), (board, wall), tuple(lasers), Lighting(ambient, points=points), self.sensor,
                     seed)

    def render_pair(self, q: ArrayLike, target_world_mm: ArrayLike | None, *, red: bool = True, seed: int = 0
                    ) -> tuple[NDArray, NDArray, Scene]:
        """Left and right RGB images (and the scene) at posture ``q``."""
        from laserkit.sim.renderer import render

        sc = self.scene(q, target_world_mm, red=red, seed=seed)
        return render(sc, "left").image, render(sc, "right").image, sc

    def target_path(self, steps: int, seed: int, amplitude_mm: float | None = None) -> NDArray[np.float64]:
        """A smooth random path of the green dot on the board, (steps, 2) board coordinates, mm.

        A Lissajous figure of random phase within +-``amplitude_mm`` (default: a quarter of the
        view's half-width at that distance, at most 300 mm): the dot moves 10-60 mm per step.
        """
        rng = np.random.default_rng(seed)
        amp = amplitude_mm if amplitude_mm is not None else min(0.25 * self.distance_mm * 320 / 587, 300.0)
        k = np.arange(steps, dtype=np.float64)
        pa, pb = rng.uniform(0, 2 * np.pi, 2)
        return np.column_stack([amp * np.sin(2 * np.pi * k / 23.0 + pa), 0.7 * amp * np.sin(2 * np.pi * k / 17.0 + pb)])


# ---------------------------------------------------------------------------------- hand-eye
def simulate_hand_eye(world: TrackWorld, *, views: int = 20, corner_noise_px: float = 0.15, seed: int = 0,
                      method: str = "PARK") -> HandEyeResult:
    """Hand-eye calibration on simulated chessboard views (see the module docstring).

    A 9x6 board of 25 mm squares stands 450 mm in front of the arm facing it; each view aims the
    laser at a random point within 120 x 100 mm of its centre with a random shoulder angle
    (+-60 deg) and keeps the views in which the left camera sees every corner with a 2 px margin.
    """
    import cv2

    rng = np.random.default_rng(seed)
    cam = world.rig.left
    cols, rows, sq = 9, 6, 25.0
    board = np.array([[i * sq, j * sq, 0.0] for j in range(rows) for i in range(cols)])
    axes = np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])  # board x right, y down, z away
    centre = np.array([450.0, 0.0, 200.0])
    base_from_board = Pose.from_rt(axes, centre - axes @ [(cols - 1) * sq / 2, (rows - 1) * sq / 2, 0.0],
                                   "base", "board")
    arm = world.arm
    base_from_tool: list[Pose] = []
    cam_from_board: list[Pose] = []
    for _ in range(50 * views):
        if len(base_from_tool) == views:
            break
        target = centre + [0.0, rng.uniform(-120, 120), rng.uniform(-100, 100)]
        try:
            q = arm.aim(target, free_value_rad=math.radians(rng.uniform(-60, 60))).joints_rad
        except UnreachableError:
            continue
        b_t = arm.base_from_tool(q)
        p_cam = ((b_t @ world.tool_from_cam).inverse() @ base_from_board).apply(board)
        if np.any(p_cam[:, 2] <= 0):
            continue
        uv = cam.project(p_cam)
        if not cam.in_image(uv, margin_px=2).all():
            continue
        uv = uv + rng.normal(0.0, corner_noise_px, uv.shape)
        ok, rvec, tvec = cv2.solvePnP(board.reshape(-1, 1, 3), uv.reshape(-1, 1, 2), cam.K, cam.dist,
                                      flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok:
            continue
        base_from_tool.append(b_t)
        cam_from_board.append(Pose.from_rotvec(np.ravel(rvec), np.ravel(tvec), "cam", "board"))
    return calibrate_hand_eye(base_from_tool, cam_from_board, method=method, on_inconsistent="flag")


def _random_unit(rng: np.random.Generator) -> NDArray[np.float64]:
    v = rng.normal(size=3)
    return v / np.linalg.norm(v)


def hand_eye_for(world: TrackWorld, mode: str, *, seed: int = 0, error_deg: float = 0.0, error_mm: float = 0.0,
                 calib_views: int = 20, calib_noise_px: float = 0.15) -> tuple[Pose, dict[str, Any]]:
    """The ``tool_from_cam`` the tracker gets in ``mode`` (:data:`HAND_EYE_MODES`) and how far it is
    from the truth (JSON-ready info)."""
    true = world.tool_from_cam
    info: dict[str, Any] = {"mode": mode}
    if mode == "true":
        est = true
    elif mode == "calibrated":
        res = simulate_hand_eye(world, views=calib_views, corner_noise_px=calib_noise_px, seed=1000 + seed)
        est = res.tool_from_cam
        info.update({"method": res.method, "views": int(res.consistency.translation_mm.size),
                     "corner_noise_px": calib_noise_px,
                     "board_pose_spread_mm": res.consistency.translation_spread_mm})
    elif mode == "measured":
        est = measured_hand_eye(true.t_mm + [1.0, -1.0, 1.0], NOMINAL_TOOL_FROM_CAM.R)
    elif mode == "perturbed":
        if error_deg < 0 or error_mm < 0:
            raise InputError(f"hand-eye error must be >= 0, got {error_deg} deg, {error_mm} mm")
        rng = np.random.default_rng(2000 + seed)
        from laserkit.geometry import matrix_from_rotvec

        dR = matrix_from_rotvec(_random_unit(rng) * math.radians(error_deg))
        est = Pose.from_rt(true.R @ dR, true.t_mm + _random_unit(rng) * error_mm, "tool", "cam")
    else:
        raise InputError(f"hand-eye mode: expected one of {HAND_EYE_MODES}, got {mode!r}")
    dt, dr = est.distance_to(true)
    info.update({"translation_error_mm": dt, "rotation_error_deg": math.degrees(dr)})
    return est, info


# ---------------------------------------------------------------------------------- the run
@dataclass(frozen=True)
class SimConfig:
    """A simulated tracking run.

    Attributes
    ----------
    steps : int
    seed : int
        Path of the dot, render noise and the hand-eye calibration's noise.
    distance_mm : float
    hand_eye : str
        One of :data:`HAND_EYE_MODES`.
    hand_eye_error_deg, hand_eye_error_mm : float
        For ``hand_eye="perturbed"``.
    lighting : str
    board_tilt_deg : (float, float)
    method : {"template", "hsv", "excess"}
    dropouts : sequence of int
        Steps at which the green laser is off (a detection failure the loop must survive).
    robot_laser : bool
        The arm's red laser is on while the images are taken (it is seen next to the dot).
    amplitude_mm : float, optional
        Half-range of the dot's path on the board (default: :meth:`TrackWorld.target_path`).
    arm : Arm, optional
        Another arm (e.g. with tight limits, to test unreachable targets).
    image_dir : str, optional
        Write the pairs of the first ``save_images`` steps there.
    save_images : int
    """

    steps: int = 20
    seed: int = 0
    distance_mm: float = 1000.0
    hand_eye: str = "calibrated"
    hand_eye_error_deg: float = 0.0
    hand_eye_error_mm: float = 0.0
    lighting: str = "office"
    board_tilt_deg: tuple[float, float] = (10.0, -5.0)
    method: str = "template"
    dropouts: tuple[int, ...] = ()
    robot_laser: bool = True
    amplitude_mm: float | None = None
    arm: Arm | None = None
    image_dir: str | None = None
    save_images: int = 0

    def __post_init__(self) -> None:
        if not (isinstance(self.steps, int) and 1 <= self.steps <= 100_000):
            raise InputError(f"steps must be an integer in 1..100000, got {self.steps!r}")
        if self.hand_eye not in HAND_EYE_MODES:
            raise InputError(f"hand-eye mode: expected one of {HAND_EYE_MODES}, got {self.hand_eye!r}")
        object.__setattr__(self, "dropouts", tuple(int(k) for k in self.dropouts))


@dataclass(frozen=True, eq=False)
class SimResult:
    """Records of every step and the summary (JSON-ready)."""

    records: tuple[StepRecord, ...]
    summary: dict[str, Any]
    tool_from_cam_used: Pose
    world: TrackWorld
    images: tuple[str, ...] = ()


def error_stats(values: Sequence[float | None]) -> dict[str, float | int | None]:
    """median, mean, RMS, 90th percentile, max and count of errors (None when empty)."""
    a = np.asarray([v for v in values if v is not None and np.isfinite(v)], dtype=np.float64)
    if a.size == 0:
        return {"median": None, "mean": None, "rms": None, "p90": None, "max": None, "n": 0}
    return {"median": float(np.median(a)), "mean": float(a.mean()), "rms": float(np.sqrt(np.mean(a**2))),
            "p90": float(np.percentile(a, 90)), "max": float(a.max()), "n": int(a.size)}


def run_sim(config: SimConfig | None = None, *, world: TrackWorld | None = None,
            options: TrackOptions | None = None) -> SimResult:
    """Run the tracking loop in simulation (module docstring) and measure it against the truth.

    Parameters
    ----------
    config : SimConfig
    world : TrackWorld, optional
        Default: built from ``config`` (distance, tilt, lighting, seed, arm).
    options : TrackOptions, optional
        Default: the config's detection method with the simulated sensor's gain.

    Returns
    -------
    SimResult

    Raises
    ------
    DeviceError
        The emulated bus failed (a bug: the emulator's own error is named).
    """
    from laserkit.devices.dynamixel import DynamixelBus
    from laserkit.sim.dynamixel_bus import EmulatedDynamixelBus, ManualClock

    cfg = config or SimConfig()
    w = world or TrackWorld(distance_mm=cfg.distance_mm, board_tilt_deg=cfg.board_tilt_deg, lighting=cfg.lighting,
                            seed=cfg.seed, arm=cfg.arm or published_arm())
    gain = w.sensor.full_well_e / w.sensor.max_dn
    opts = options or TrackOptions(detect=DetectOptions(method=cfg.method, electrons_per_dn=gain))
    est, he_info = hand_eye_for(w, cfg.hand_eye, seed=cfg.seed, error_deg=cfg.hand_eye_error_deg,
                                error_mm=cfg.hand_eye_error_mm)
    path = w.target_path(cfg.steps, cfg.seed, cfg.amplitude_mm)
    ids = list(opts.servo_ids)
    clock = ManualClock()
    records: list[StepRecord] = []
    images: list[str] = []
    # The emulator's thread shares the CPU with the renderer: on a loaded machine (or one short of
    # memory) it can be late by far more than the 50 ms a real servo gets, which says nothing about
    # the tracker. An answer normally comes within a millisecond; the long timeout only bounds a stall.
    with EmulatedDynamixelBus({i: "MX-64" for i in ids}, clock=clock) as emu, \
            DynamixelBus(emu.port, answer_timeout_s=2.0) as bus:

        def wait(tracker: Tracker, seconds: float) -> NDArray[np.float64]:
            tracker.bus.present_angles(tracker.ids)  # one round trip: the SYNC_WRITE has been applied
            clock.advance(seconds + 0.05)
            return tracker.bus.wait_until_stopped(tracker.ids, timeout_s=1.0)

        try:
            _loop(cfg, w, est, bus, emu, opts, wait, path, records, images)
        except DeviceError as exc:
            if emu.error is not None:  # the emulator failed (a bug there), not the driver
                raise DeviceError(f"emulated Dynamixel bus failed: {emu.error!r} (then: {exc})") from exc
            raise
        if emu.error is not None:
            raise DeviceError(f"emulated Dynamixel bus failed: {emu.error!r}")
    summary = _summary(cfg, w, records, he_info)
    if images:
        summary["images"] = images
    return SimResult(tuple(records), summary, est, w, tuple(images))


def _loop(cfg: SimConfig, w: TrackWorld, est: Pose, bus: Any, emu: Any, opts: TrackOptions, wait: Any,
          path: NDArray[np.float64], records: list[StepRecord], images: list[str]) -> None:
    """The steps of :func:`run_sim` (appends to ``records`` and ``images``)."""
    from laserkit.images import write_image

    ids = list(opts.servo_ids)
    tracker = Tracker(w.arm, w.rig, est, bus, opts, wait=wait)
    tracker.start()
    for i, j in zip(ids, w.arm.chain.joints, strict=True):  # joint limits into the servos' EEPROM
        bus.servo(i).set_angle_limits(j.lower_rad, j.upper_rad)
    for k in range(cfg.steps):
        q_read = tracker.read_angles()
        q_true = np.array([emu.position_rad(i) for i in ids])
        target = w.on_board(path[k])
        green_on = k not in cfg.dropouts
        left, right, _ = w.render_pair(q_true, target if green_on else None, red=cfg.robot_laser,
                                       seed=cfg.seed * 100_003 + k)
        if cfg.image_dir is not None and k < cfg.save_images:
            d = Path(cfg.image_dir)
            images += [str(write_image(d / f"step{k:03d}_left.png", left)),
                       str(write_image(d / f"step{k:03d}_right.png", right))]
        rec = tracker.step(left, right, q_read)
        truth_cam = (w.arm.base_from_tool(q_true) @ w.tool_from_cam).inverse().apply(target)[0]
        rec.extra.update({"target_world_mm": [float(v) for v in target], "green_laser": green_on})
        if rec.location is not None:
            err = float(np.linalg.norm(rec.location.point_mm - truth_cam))
            rec.extra.update({"dot_error_mm": err,
                              "dot_predicted_std_mm": float(rec.location.triangulation.position_std_mm[0])})
        if rec.ok:
            q_after = np.array([emu.position_rad(i) for i in ids])
            hit = w.red_hit(q_after)
            rec.extra["hit_world_mm"] = None if hit is None else [float(v) for v in hit]
            rec.extra["hit_error_mm"] = None if hit is None else float(np.linalg.norm(hit - target))
        records.append(rec)


def _summary(cfg: SimConfig, w: TrackWorld, records: list[StepRecord], he_info: dict[str, Any]) -> dict[str, Any]:
    hits = [r.extra.get("hit_error_mm") for r in records if r.ok]
    dot_err = np.array([r.extra["dot_error_mm"] for r in records if "dot_error_mm" in r.extra])
    dot_std = np.array([r.extra["dot_predicted_std_mm"] for r in records if "dot_predicted_std_mm" in r.extra])
    out: dict[str, Any] = {
        "steps": cfg.steps,
        "hit_error_mm": error_stats(hits),
        **{k: v for k, v in summarize(records).items() if k != "steps"},
        "off_board": sum(1 for r in records if r.ok and r.extra.get("hit_error_mm") is None),
        "dot_error_mm": {"rms": float(np.sqrt(np.mean(dot_err**2))) if dot_err.size else None,
                         "predicted_rms": float(np.sqrt(np.mean(dot_std**2))) if dot_std.size else None},
        "hand_eye": he_info,
        "distance_mm": w.distance_mm,
        "board_tilt_deg": list(w.board_tilt_deg),
        "lighting": w.lighting,
        "method": cfg.method,
        "seed": cfg.seed,
        "dropouts": list(cfg.dropouts),
        "records": [r.to_dict() for r in records],
    }
    return out


def run_demo(out_dir: Path, seed: int = 0) -> Any:
    """The track part of ``laserkit demo``: 10 steps at 1 m with a calibrated hand-eye."""
    import json

    from laserkit._fileio import atomic_write_text
    from laserkit.apps.demo import DemoResult

    out = Path(out_dir)
    res = run_sim(SimConfig(steps=10, seed=seed, distance_mm=1000.0, hand_eye="calibrated", image_dir=str(out),
                            save_images=2))
    s = res.summary
    report = atomic_write_text(out / "track.json", json.dumps({k: v for k, v in s.items()}, indent=1))
    h = s["hit_error_mm"]
    ok = h["median"] is not None and h["median"] < 3.0 and s["detection_failures"] == 0 and s["unreachable"] == 0
    he = s["hand_eye"]
    headline = (f"hit error on the board at 1 m: median {h['median']:.2f} mm, max {h['max']:.2f} mm over "
                f"{h['n']} steps (calibrated hand-eye {he['rotation_error_deg']:.2f} deg / "
                f"{he['translation_error_mm']:.1f} mm off)" if h["median"] is not None else "no step aimed")
    summary = {"hit_error_median_mm": h["median"], "hit_error_max_mm": h["max"], "steps": s["steps"],
               "detection_failures": s["detection_failures"], "unreachable": s["unreachable"]}
    return DemoResult("track", ok, summary, headline, [str(report), *res.images])
