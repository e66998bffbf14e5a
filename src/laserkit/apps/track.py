"""The track system: a stereo camera on a 3-axis arm finds a laser dot and points the arm's
own laser at it, open loop (angles from geometry, no visual feedback on the aim).

One step of the loop (:meth:`Tracker.step`):

1. a stereo pair is taken while the arm stands at ``q_image`` (the servos' read-back angles);
2. the dot is found in both images (:func:`locate_dot`: ``laser.spots.detect_spots``, then the
   pair of candidates that agrees with the epipolar geometry) and triangulated in the left
   camera frame (:func:`~laserkit.triangulation.two_view.triangulate`);
3. the point goes to the arm's base frame through the posture *at image time*:
   ``p_base = (base_from_tool(q_image) @ tool_from_cam).apply(p_left_cam)``;
4. pointing inverse kinematics (``Arm.aim``, policy ``nearest`` by default: small moves, no
   jumps between branches) gives the joint angles;
5. the servos are sent there in one SYNC_WRITE (speeds scaled so that the joints arrive
   together) and their angles are read back once they stop.

A step that finds no dot (or two images that disagree) or a target the arm cannot point at
keeps the posture and is reported with its reason; nothing is dropped silently.

Hardware: :class:`StereoCapture` (two ``cv2.VideoCapture`` sources: camera indices or video
files) and :class:`~laserkit.devices.dynamixel.DynamixelBus`; :func:`run_hardware` wires them.
Simulation (renderer, emulated servos on a pty, ground truth): :mod:`laserkit.apps.track_sim`.

Hand-eye file (``tool_from_cam.yaml``)::

    tool_from_cam: [[r00, r01, r02, tx], [r10, r11, r12, ty], [r20, r21, r22, tz], [0, 0, 0, 1]]   # mm
    # optional: method: PARK, note: "..." (ignored on load)

mapping points of the left camera's optical frame to the tool frame (the same camera as the
stereo file's ``left``).
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from laserkit._fileio import atomic_write_text, dump_yaml, load_yaml_mapping
from laserkit.camera.stereo import StereoRig, epipolar_distances
from laserkit.errors import DeviceError, EstimationError, InputError
from laserkit.geometry import Pose
from laserkit.laser.spots import Spot, SpotResult, detect_spots
from laserkit.robot.arm import Arm
from laserkit.robot.pointing import Policy, UnreachableError
from laserkit.triangulation.two_view import DEFAULT_MAX_EPIPOLAR_PX, Triangulation, triangulate

__all__ = [
    "DetectOptions",
    "DotLocation",
    "locate_dot",
    "epipolar_band",
    "load_hand_eye",
    "save_hand_eye",
    "TrackOptions",
    "StepRecord",
    "Tracker",
    "StereoCapture",
    "open_source",
    "run_hardware",
    "summarize",
    "STATUSES",
]

#: Step outcomes: aimed; no usable dot (not found, in one image only, or the two disagree);
#: the arm cannot point there.
STATUSES = ("ok", "no_dot", "unreachable")


# ---------------------------------------------------------------------------------- detection
@dataclass(frozen=True)
class DetectOptions:
    """How the dot is found in each image (see :func:`laserkit.laser.spots.detect_spots`).

    Attributes
    ----------
    color : {"green", "red"}
    method : {"template", "hsv", "excess"}
    template_radius_px : float
        Gaussian sigma of the synthesised template, px.
    min_score : float
        Minimum TM_CCOEFF_NORMED score (template method).
    electrons_per_dn : float, "auto" or None
        Sensor gain for the predicted centre noise (bright spots carry their own photon noise).
    max_candidates : int
        Candidates kept per image for the stereo pairing.
    max_epipolar_px : float
        Epipolar gate of the pairing, px.
    epipolar_search : bool
        Look for the dot in the right image only along the epipolar curves of the left
        detections (a band of +-``max_epipolar_px + 18`` px, from ``min_range_mm`` to infinity);
        the whole right image is searched only when that finds nothing (to say why).
    min_range_mm : float
        Nearest dot the epipolar search expects, mm from the left camera.
    """

    color: str = "green"
    method: str = "template"
    template_radius_px: float = 1.2
    min_score: float = 0.6
    electrons_per_dn: float | str | None = "auto"
    max_candidates: int = 5
    max_epipolar_px: float = DEFAULT_MAX_EPIPOLAR_PX
    epipolar_search: bool = True
    min_range_mm: float = 150.0

    def __post_init__(self) -> None:
        if self.color not in ("green", "red"):
            raise InputError(f"dot colour: expected 'green' or 'red', got {self.color!r}")
        if self.method not in ("template", "hsv", "excess"):
            raise InputError(f"dot detection method: expected template, hsv or excess, got {self.method!r}")
        if not (self.template_radius_px > 0 and 0 < self.min_score < 1):
            raise InputError("DetectOptions: template_radius_px > 0 and 0 < min_score < 1 expected")
        if not (isinstance(self.max_candidates, int) and self.max_candidates >= 1):
            raise InputError(f"DetectOptions max_candidates: expected an integer >= 1, got {self.max_candidates!r}")
        if not self.max_epipolar_px > 0:
            raise InputError(f"DetectOptions max_epipolar_px must be > 0, got {self.max_epipolar_px}")
        if not self.min_range_mm > 0:
            raise InputError(f"DetectOptions min_range_mm must be > 0, got {self.min_range_mm}")

    def detect(self, image: NDArray) -> SpotResult:
        return detect_spots(image, (self.color,), method=self.method, template_radius_px=self.template_radius_px,
                            min_score=self.min_score, electrons_per_dn=self.electrons_per_dn,
                            max_spots=self.max_candidates)


@dataclass(frozen=True, eq=False)
class DotLocation:
    """The dot found in a stereo pair and triangulated.

    Attributes
    ----------
    triangulation : Triangulation
        One point, left camera frame (mm).
    left, right : Spot
        The detections used.
    candidates : (int, int)
        Detections of the colour in the left and right image.
    options : DetectOptions
    """

    triangulation: Triangulation
    left: Spot
    right: Spot
    candidates: tuple[int, int]
    options: DetectOptions

    @property
    def point_mm(self) -> NDArray[np.float64]:
        """Shape (3,), mm, left camera frame."""
        return self.triangulation.points_mm[0]

    @property
    def covariance_mm2(self) -> NDArray[np.float64]:
        """Shape (3, 3), mm^2, left camera frame."""
        return self.triangulation.covariance_mm2[0]

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready (the ``laserkit stereo locate`` contract plus quality keys)."""
        d = self.triangulation.to_dict(0)
        d.update({
            "color": self.options.color,
            "detection_method": self.options.method,
            "left_sigma_px": self.left.sigma_px,
            "right_sigma_px": self.right.sigma_px,
            "left_confidence": self.left.confidence,
            "right_confidence": self.right.confidence,
            "saturated": bool(self.left.saturated or self.right.saturated),
            "candidates": {"left": self.candidates[0], "right": self.candidates[1]},
        })
        return d


def _check_image(img: NDArray, cam_size: tuple[int, int], side: str) -> NDArray:
    a = np.asarray(img)
    if a.ndim != 3 or a.shape[2] != 3:
        raise InputError(f"{side} image: expected an RGB image of shape (H, W, 3), got {a.shape}")
    if (a.shape[1], a.shape[0]) != tuple(cam_size):
        raise InputError(f"{side} image is {a.shape[1]}x{a.shape[0]} px but the stereo file's {side} camera is "
                         f"{cam_size[0]}x{cam_size[1]} px")
    return a


def _why(res: SpotResult, limit: int = 2) -> str:
    if not res.rejected:
        return "no candidate"
    reasons = list(dict.fromkeys(r.reason for r in res.rejected))
    more = f" (+{len(reasons) - limit} other reasons)" if len(reasons) > limit else ""
    return f"{len(res.rejected)} candidate(s) rejected: " + "; ".join(reasons[:limit]) + more


_BAND_MARGIN_PX = 18  # the band around an epipolar curve: room for the largest template and refine's window
_BAND_DEPTHS = np.geomspace(1.0, 1e5, 12)


def epipolar_band(rig: StereoRig, left_px: ArrayLike, *, max_epipolar_px: float = DEFAULT_MAX_EPIPOLAR_PX,
                  min_range_mm: float = 150.0) -> tuple[int, int, int, int] | None:
    """Bounding box ``(x0, y0, x1, y1)`` (px, x1/y1 exclusive) of the right image where the point
    seen at ``left_px`` can appear: its epipolar curve (with distortion) for depths from
    ``min_range_mm`` to infinity, widened by ``max_epipolar_px + 18`` px; None when it misses
    the image."""
    import cv2

    uv = np.asarray(left_px, dtype=np.float64).reshape(1, 1, 2)
    xy = cv2.undistortPoints(uv, rig.left.K, rig.left.dist).reshape(2)
    ray = np.array([xy[0], xy[1], 1.0])
    z = min_range_mm * _BAND_DEPTHS  # the curve is smooth in 1/z: 12 samples to 1e5 times the range
    p_right = (z[:, None] * ray[None, :]) @ rig.R.T + rig.T_mm
    p_right = p_right[p_right[:, 2] > 1.0]
    if p_right.shape[0] == 0:
        return None
    pr = rig.right.project_raw(p_right)
    W, H = rig.right.size
    m = max_epipolar_px + _BAND_MARGIN_PX
    x0, y0 = int(np.floor(pr[:, 0].min() - m)), int(np.floor(pr[:, 1].min() - m))
    x1, y1 = int(np.ceil(pr[:, 0].max() + m)) + 1, int(np.ceil(pr[:, 1].max() + m)) + 1
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, W), min(y1, H)
    if x1 - x0 < 16 or y1 - y0 < 16:
        return None
    return x0, y0, x1, y1


def _detect_in_bands(opt: DetectOptions, rig: StereoRig, right: NDArray, left_spots: tuple[Spot, ...]
                     ) -> list[Spot]:
    """Right-image detections inside the epipolar bands of the left detections (deduplicated)."""
    import dataclasses

    found: list[Spot] = []
    boxes: list[tuple[int, int, int, int]] = []
    for s in left_spots:
        box = epipolar_band(rig, s.uv, max_epipolar_px=opt.max_epipolar_px, min_range_mm=opt.min_range_mm)
        if box is None or box in boxes:
            continue
        boxes.append(box)
        x0, y0, x1, y1 = box
        res = opt.detect(np.ascontiguousarray(right[y0:y1, x0:x1]))
        for r in res.of_color(opt.color):
            r = dataclasses.replace(r, u=r.u + x0, v=r.v + y0)
            if all((r.u - q.u) ** 2 + (r.v - q.v) ** 2 > 1.0 for q in found):
                found.append(r)
    return found


def locate_dot(rig: StereoRig, left_image: NDArray, right_image: NDArray,
               options: DetectOptions | None = None) -> DotLocation:
    """Find the dot in a stereo pair and triangulate it (left camera frame).

    Each image gives up to ``options.max_candidates`` detections of the colour; the pair used is
    the one within the epipolar gate with the largest product of confidences (so a second dot of
    the same colour elsewhere does not confuse the match), then triangulated with the
    detections' own ``sigma_px``. With ``options.epipolar_search`` (default) the right image is
    searched only in the bands where the left detections can appear (:func:`epipolar_band`),
    about a tenth of it; the whole image only when that finds nothing.

    Parameters
    ----------
    rig : StereoRig
    left_image, right_image : ndarray, shape (H, W, 3)
        RGB, the sizes of the rig's cameras.
    options : DetectOptions, optional

    Returns
    -------
    DotLocation

    Raises
    ------
    InputError
        Images of the wrong shape.
    EstimationError
        No dot in an image (says which, and why candidates were rejected), or no pair of
        detections consistent with the epipolar geometry ("not the same dot").
    """
    opt = options or DetectOptions()
    left = _check_image(left_image, rig.left.size, "left")
    right = _check_image(right_image, rig.right.size, "right")
    rl = opt.detect(left)
    sl = rl.of_color(opt.color)
    sr: tuple[Spot, ...] = ()
    rr: SpotResult | None = None
    if sl and opt.epipolar_search:
        sr = tuple(_detect_in_bands(opt, rig, right, sl))
    if not sr:  # the whole right image: a dot elsewhere, or the reason there is none
        rr = opt.detect(right)
        sr = rr.of_color(opt.color)
    c, m = opt.color, opt.method
    why_r = _why(rr) if rr is not None else "no candidate"  # (rr is set whenever sr is empty)
    if not sl and not sr:
        raise EstimationError(f"no {c} dot in either image ({m}; left: {_why(rl)}; right: {why_r})")
    if not sl:
        raise EstimationError(f"{c} dot in the right image only: none in the left ({m}; {_why(rl)})")
    if not sr:
        raise EstimationError(f"{c} dot in the left image only: none in the right ({m}; {why_r})")
    if len(sl) == 1 and len(sr) == 1:
        a, b = sl[0], sr[0]
    else:
        ga, gb = np.meshgrid(np.arange(len(sl)), np.arange(len(sr)), indexing="ij")
        ia, ib = ga.ravel(), gb.ravel()
        epi = epipolar_distances(rig, np.array([sl[i].uv for i in ia]), np.array([sr[j].uv for j in ib]))
        ok = np.flatnonzero(epi <= opt.max_epipolar_px)
        if ok.size == 0:
            k = int(np.argmin(epi))
            raise EstimationError(
                f"not the same dot: none of the {len(sl)} left and {len(sr)} right {c} detections agree with the "
                f"epipolar geometry (closest pair {epi[k]:.2f} px from its epipolar line, max "
                f"{opt.max_epipolar_px:g} px)")
        score = np.array([sl[ia[k]].confidence * sr[ib[k]].confidence for k in ok])
        peak = np.array([sl[ia[k]].peak + sr[ib[k]].peak for k in ok])
        best = ok[np.lexsort((-peak, -score))[0]]
        a, b = sl[ia[best]], sr[ib[best]]
    tri = triangulate(rig, a.uv, b.uv, sigma_left_px=a.sigma_px, sigma_right_px=b.sigma_px,
                      max_epipolar_px=opt.max_epipolar_px)
    return DotLocation(tri, a, b, (len(sl), len(sr)), opt)


# ---------------------------------------------------------------------------------- hand-eye file
def load_hand_eye(path: str | os.PathLike[str]) -> Pose:
    """Read a hand-eye file (module docstring): the Pose ``tool_from_cam`` (mm).

    Raises
    ------
    InputError
        Naming the file and what is missing or wrong.
    """
    data = load_yaml_mapping(path, "hand-eye file")
    if "tool_from_cam" not in data:
        raise InputError(f"{path}: missing key 'tool_from_cam' (a 4x4 matrix, mm)")
    return Pose.from_list(data["tool_from_cam"], "tool", "cam", name=f"{path}: key 'tool_from_cam'")


def save_hand_eye(tool_from_cam: Pose, path: str | os.PathLike[str], **extra: Any) -> Path:
    """Write ``tool_from_cam`` as a hand-eye file (atomically); ``extra`` keys are appended."""
    if not isinstance(tool_from_cam, Pose) or (tool_from_cam.dst, tool_from_cam.src) != ("tool", "cam"):
        raise InputError("save_hand_eye: expected a Pose tool_from_cam")
    return atomic_write_text(path, dump_yaml({"tool_from_cam": tool_from_cam.to_list(), **extra}))


# ---------------------------------------------------------------------------------- the loop
@dataclass(frozen=True)
class TrackOptions:
    """Loop settings.

    Attributes
    ----------
    detect : DetectOptions
    servo_ids : tuple of int
        Dynamixel ids of the arm's joints, base to tip (servo angle = joint angle ``q``).
    max_speed_rad_s : float
        Speed of the joint that moves farthest; the others are slowed to arrive with it.
    move_timeout_s : float
        Longest wait for the servos to stop.
    policy : {"nearest", "max_margin"}
        Pointing policy for the free joint (``nearest`` to the current posture: small moves).
    tick_aware : bool
        Choose the free joint so that the posture *after rounding to servo ticks* points best
        (:meth:`Tracker.aim`): an MX-64 tick is 0.088 deg, 1.5 mm at 1 m.
    """

    detect: DetectOptions = field(default_factory=DetectOptions)
    servo_ids: tuple[int, ...] = (1, 2, 3)
    max_speed_rad_s: float = 2.0
    move_timeout_s: float = 5.0
    policy: Policy = "nearest"
    tick_aware: bool = True

    def __post_init__(self) -> None:
        if len(set(self.servo_ids)) != len(self.servo_ids) or not self.servo_ids:
            raise InputError(f"servo ids must be distinct and non-empty, got {self.servo_ids}")
        if not (0 < self.max_speed_rad_s <= 12 and self.move_timeout_s > 0):
            raise InputError("TrackOptions: 0 < max_speed_rad_s <= 12 and move_timeout_s > 0 expected")
        if self.policy not in ("nearest", "max_margin"):
            raise InputError(f"TrackOptions policy: expected 'nearest' or 'max_margin', got {self.policy!r}")


@dataclass
class StepRecord:
    """What one step did (JSON-ready through :meth:`to_dict`; angles in degrees at that edge).

    ``status`` is one of :data:`STATUSES`; ``reason`` says why a step did not aim. The sim fills
    the ground-truth fields (``extra``).
    """

    step: int
    status: str
    reason: str | None
    joints_image_rad: NDArray[np.float64]
    joints_goal_rad: NDArray[np.float64] | None = None
    joints_after_rad: NDArray[np.float64] | None = None
    location: DotLocation | None = None
    point_base_mm: NDArray[np.float64] | None = None
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return self.status == "ok"

    def to_dict(self) -> dict[str, Any]:
        def deg(q: NDArray | None) -> list[float] | None:
            return None if q is None else [float(v) for v in np.degrees(q)]

        d: dict[str, Any] = {"step": self.step, "status": self.status, "reason": self.reason,
                             "joints_image_deg": deg(self.joints_image_rad),
                             "joints_goal_deg": deg(self.joints_goal_rad),
                             "joints_after_deg": deg(self.joints_after_rad)}
        if self.location is not None:
            t = self.location.triangulation
            d.update({"point_cam_mm": [float(v) for v in t.points_mm[0]],
                      "std_mm": [float(v) for v in t.std_mm[0]],
                      "left_px": [float(v) for v in t.left_px[0]], "right_px": [float(v) for v in t.right_px[0]],
                      "reprojection_error_px": float(t.rms_reprojection_error_px[0])})
        if self.point_base_mm is not None:
            d["point_base_mm"] = [float(v) for v in self.point_base_mm]
        d.update(self.extra)
        return d


class Tracker:
    """The open-loop tracking step on a Dynamixel bus.

    Parameters
    ----------
    arm : Arm
        Kinematics (joint angles = servo angles).
    rig : StereoRig
    tool_from_cam : Pose
        The left camera in the tool frame (hand-eye), mm.
    bus : DynamixelBus
        Open; its servos ``options.servo_ids`` drive the joints.
    options : TrackOptions
    wait : callable, optional
        ``wait(tracker, seconds_expected) -> angles_rad``: how to wait for the move to finish and
        read the angles back (default: ``bus.wait_until_stopped``; the simulation advances its
        clock instead).
    """

    def __init__(self, arm: Arm, rig: StereoRig, tool_from_cam: Pose, bus: Any, options: TrackOptions | None = None,
                 wait: Callable[[Tracker, float], NDArray[np.float64]] | None = None) -> None:
        if not isinstance(arm, Arm):
            raise InputError(f"Tracker arm: expected an Arm, got {type(arm).__name__}")
        if not isinstance(rig, StereoRig):
            raise InputError(f"Tracker rig: expected a StereoRig, got {type(rig).__name__}")
        if not isinstance(tool_from_cam, Pose) or (tool_from_cam.dst, tool_from_cam.src) != ("tool", "cam"):
            raise InputError("Tracker tool_from_cam: expected a Pose tool_from_cam")
        self.arm, self.rig, self.tool_from_cam, self.bus = arm, rig, tool_from_cam, bus
        self.options = options or TrackOptions()
        if len(self.options.servo_ids) != arm.n_joints:
            raise InputError(f"Tracker: {len(self.options.servo_ids)} servo ids for an arm of {arm.n_joints} joints")
        self._wait = wait
        self.steps = 0

    @property
    def ids(self) -> list[int]:
        return list(self.options.servo_ids)

    def start(self) -> NDArray[np.float64]:
        """Attach the servos, switch the torque on, return the present angles (rad)."""
        for i in self.ids:
            self.bus.servo(i)
        self.bus.set_torque(self.ids, True)
        return self.read_angles()

    def read_angles(self) -> NDArray[np.float64]:
        """Present joint angles, rad, shape (n,)."""
        return np.asarray(self.bus.present_angles(self.ids), dtype=np.float64)

    def target_in_base(self, point_cam_mm: ArrayLike, q_image: ArrayLike) -> NDArray[np.float64]:
        """The left-camera point in the base frame through the posture at image time, shape (3,), mm."""
        base_from_cam = self.arm.base_from_tool(q_image) @ self.tool_from_cam
        return base_from_cam.apply(point_cam_mm)[0]

    def aim(self, target_base_mm: NDArray[np.float64], q_now: NDArray[np.float64]) -> NDArray[np.float64]:
        """Joint goal (rad) that points the beam at a base-frame target.

        The policy's solution (``nearest`` the current posture by default); with ``tick_aware``
        the free joint is then tried at the 13 servo ticks around its value, the other joints
        solved for each (``fixed`` policy) and every candidate rounded to ticks, and the rounded
        posture whose beam passes closest to the target wins (never worse than rounding the
        policy's solution). The arm has one redundant joint, so the free joint's own rounding
        costs nothing; how much of the elbow's rounding it can absorb depends on the posture
        (little when link 2 stands across the beam, as near home: then the free joint moves the
        elbow along the beam). The yaw joint's rounding (the beam's azimuth) stays.

        Raises
        ------
        UnreachableError
            From the pointing solver.
        """
        sol = self.arm.aim(target_base_mm, current_rad=q_now, policy=self.options.policy)
        if not self.options.tick_aware:
            return sol.joints_rad
        quanta = np.array([self.bus.servo(i).table.rad_per_tick for i in self.ids], dtype=np.float64)
        fj = self.arm.free_joint
        j = self.arm.chain.joints[fj]
        cands = [sol.joints_rad]
        centre = round(float(sol.joints_rad[fj]) / quanta[fj])
        for k in range(centre - 6, centre + 7):
            v = k * quanta[fj]
            if not j.lower_rad <= v <= j.upper_rad:
                continue
            try:
                cands.append(self.arm.aim(target_base_mm, free_value_rad=v, current_rad=q_now).joints_rad)
            except UnreachableError:
                continue
        Q = np.rint(np.array(cands) / quanta) * quanta
        lo = np.array([jt.lower_rad for jt in self.arm.chain.joints])
        hi = np.array([jt.upper_rad for jt in self.arm.chain.joints])
        inside = np.all((Q >= lo - 1e-12) & (Q <= hi + 1e-12), axis=1)
        if not inside.any():
            return sol.joints_rad
        miss = np.where(inside, self.arm.residual_mm(Q, target_base_mm), np.inf)
        return Q[int(np.argmin(miss))]

    def move(self, q_goal: NDArray[np.float64], q_now: NDArray[np.float64]) -> NDArray[np.float64]:
        """Send the goal (one SYNC_WRITE, joints arriving together), wait, return the angles read back."""
        travel = np.abs(q_goal - q_now)
        vmax = self.options.max_speed_rad_s
        t = float(travel.max()) / vmax
        # Moving speed 0 means "as fast as possible" on a Dynamixel: never send it; 0.02 rad/s is
        # about two speed units of an MX-64 (0.114 rpm each).
        speeds = np.maximum(travel / t, 0.02) if t > 0 else np.full(travel.shape, vmax)
        self.bus.move_to(self.ids, q_goal, speed_rad_s=speeds)
        if self._wait is not None:
            return np.asarray(self._wait(self, t), dtype=np.float64)
        return np.asarray(self.bus.wait_until_stopped(self.ids, timeout_s=self.options.move_timeout_s + t))

    def step(self, left_image: NDArray, right_image: NDArray, q_image: ArrayLike | None = None) -> StepRecord:
        """One step: locate the dot in the pair taken at ``q_image`` (default: read the servos
        now), aim, move, read back. Never raises for a missing dot or an unreachable target:
        the record says so and the arm stays."""
        q = self.read_angles() if q_image is None else np.asarray(q_image, dtype=np.float64)
        k = self.steps
        self.steps += 1
        try:
            loc = locate_dot(self.rig, left_image, right_image, self.options.detect)
        except EstimationError as exc:
            return StepRecord(k, "no_dot", str(exc), q)
        p_base = self.target_in_base(loc.point_mm, q)
        try:
            q_goal = self.aim(p_base, q)
        except UnreachableError as exc:
            return StepRecord(k, "unreachable", str(exc), q, location=loc, point_base_mm=p_base)
        q_after = self.move(q_goal, q)
        return StepRecord(k, "ok", None, q, q_goal, q_after, loc, p_base)


def summarize(records: list[StepRecord]) -> dict[str, Any]:
    """Counts per status and the failures with their reasons (JSON-ready)."""
    counts = {s: sum(r.status == s for r in records) for s in STATUSES}
    return {
        "steps": len(records),
        "aimed": counts["ok"],
        "detection_failures": counts["no_dot"],
        "unreachable": counts["unreachable"],
        "failures": [{"step": r.step, "status": r.status, "reason": r.reason} for r in records if not r.ok],
    }


# ---------------------------------------------------------------------------------- capture
def open_source(source: str | int) -> Any:
    """A ``cv2.VideoCapture`` of a camera index (``0``, ``"1"``) or a video file / image sequence.

    Raises
    ------
    InputError
        A file that does not exist.
    DeviceError
        The source cannot be opened (no such camera, unsupported file).
    """
    import cv2

    src: str | int = source
    if isinstance(source, str) and source.strip().lstrip("-").isdigit():
        src = int(source)
    if isinstance(src, str) and "%" not in src and not Path(src).exists():
        raise InputError(f"{src}: video file not found")
    cap = cv2.VideoCapture(src)
    if not cap.isOpened():
        cap.release()
        what = f"camera {src}" if isinstance(src, int) else f"video {src}"
        raise DeviceError(f"cannot open {what} (cv2.VideoCapture)")
    return cap


class StereoCapture:
    """Two ``cv2.VideoCapture`` sources read as pairs (RGB).

    Both are *grabbed* first and decoded afterwards, so the two exposures are as close in time as
    the drivers allow (``grab`` is quick, ``retrieve`` decodes). Iterating yields pairs until
    either source ends.
    """

    def __init__(self, left: str | int, right: str | int) -> None:
        self.left_source, self.right_source = left, right
        self._caps: list[Any] = []
        try:
            self._caps.append(open_source(left))
            self._caps.append(open_source(right))
        except BaseException:
            self.close()
            raise

    def read(self) -> tuple[NDArray[np.uint8], NDArray[np.uint8]] | None:
        """The next pair (RGB uint8), or None at the end of a file."""
        import cv2

        if not self._caps:
            raise DeviceError("stereo capture is closed")
        if not all(c.grab() for c in self._caps):
            return None
        out = []
        for c in self._caps:
            ok, frame = c.retrieve()
            if not ok or frame is None:
                return None
            out.append(cv2.cvtColor(frame, cv2.COLOR_BGR2RGB) if frame.ndim == 3 else cv2.cvtColor(
                frame, cv2.COLOR_GRAY2RGB))
        return out[0], out[1]

    def __iter__(self) -> Iterator[tuple[NDArray[np.uint8], NDArray[np.uint8]]]:
        while (pair := self.read()) is not None:
            yield pair

    def close(self) -> None:
        for c in self._caps:
            c.release()
        self._caps = []

    def __enter__(self) -> StereoCapture:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def run_hardware(
    *,
    port: str,
    left: str | int,
    right: str | int,
    rig: StereoRig,
    arm: Arm,
    tool_from_cam: Pose,
    steps: int | None = None,
    baudrate: int = 1_000_000,
    options: TrackOptions | None = None,
    on_step: Callable[[StepRecord], None] | None = None,
) -> list[StepRecord]:
    """The tracking loop on real servos and cameras, until ``steps`` or the end of a video source.

    The servo port is opened first (a missing adapter fails before the cameras are touched).
    Ctrl-C stops the loop between steps (the records so far are returned).

    Raises
    ------
    DeviceError
        The port or a camera cannot be opened, a servo does not answer.
    """
    from laserkit.devices.dynamixel import DynamixelBus

    if steps is not None and steps < 1:
        raise InputError(f"steps must be >= 1, got {steps}")
    records: list[StepRecord] = []
    with DynamixelBus(port, baudrate) as bus:
        tracker = Tracker(arm, rig, tool_from_cam, bus, options)
        tracker.start()
        with StereoCapture(left, right) as cap:
            try:
                while steps is None or len(records) < steps:
                    q = tracker.read_angles()  # the posture the next pair is taken at
                    pair = cap.read()
                    if pair is None:
                        break
                    rec = tracker.step(pair[0], pair[1], q)
                    records.append(rec)
                    if on_step is not None:
                        on_step(rec)
            except KeyboardInterrupt:
                pass
    return records
