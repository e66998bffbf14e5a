"""The pickcell's piece sensor interface, and a measurement-model sensor for simulation.

The cell does not care how pieces are measured. It asks a :class:`PieceSensor`, from time to
time, "which pieces have you finished measuring, now that the belt encoder reads ``e``?" and
gets back :class:`MeasuredPiece` records (centre, orientation, length, width, height in the belt
frame, **with the encoder reading at which that centre was true**) and :class:`ScanFailure`
records (something passed the laser line but could not be measured). Each piece is reported
once. The cell predicts where a piece is later from the encoder alone.

Implementations:

* :class:`ModelledProfiler` (here, simulation): takes the simulated pieces' ground truth and
  applies a stated error model (Gaussian: 0.3 mm on the centre x/y and on the height, 0.3 mm on
  length and width, 0.3 deg on the orientation; 2 % of the pieces reported as a failure). It
  renders nothing and runs no scan pipeline.
* ``RenderedProfiler`` (to be written by the integrator): renders laser-sheet frames of the
  simulated belt as it moves and runs the real ``laserkit.scan`` pipeline on them; its
  ``laserkit.scan`` pieces convert with :meth:`MeasuredPiece.from_piece`.
* A hardware profiler: the camera, the sheet calibration and the encoder, the same pipeline.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from laserkit.errors import InputError

__all__ = [
    "MeasuredPiece",
    "ScanFailure",
    "SensorReading",
    "PieceSensor",
    "TruePiece",
    "ProfilerErrorModel",
    "ModelledProfiler",
    "wrap_orientation",
]


def wrap_orientation(theta_rad: float) -> float:
    """An axis direction (rad) wrapped to (-pi/2, pi/2] (an axis has no sign)."""
    t = math.remainder(float(theta_rad), math.pi)  # [-pi/2, pi/2]
    return math.pi / 2 if t <= -math.pi / 2 else t


def _finite(value: Any, name: str) -> float:
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise InputError(f"{name}: expected a number, got {value!r}") from None
    if not math.isfinite(v):
        raise InputError(f"{name}: not finite ({v})")
    return v


@dataclass(frozen=True)
class MeasuredPiece:
    """One piece as the sensor measured it.

    Parameters
    ----------
    center_mm : array_like, shape (3,)
        Footprint centroid (x, y) in the belt frame **at the moment the encoder read
        ``encoder_mm``**, z = half the height (the ``laserkit scan`` convention), mm.
    orientation_rad : float
        Long axis from belt x, counter-clockwise about z, wrapped to (-pi/2, pi/2].
    length_mm, width_mm, height_mm : float
        Extent along the long axis, across it, and above the belt, mm (length >= width > 0).
    encoder_mm : float
        Belt encoder reading (travel, mm) at which ``center_mm`` holds; for the scan pipeline,
        the encoder at the scan's frame 0.
    ref : str
        The sensor's own reference for the piece (scan folder and segment, a simulated piece
        id), carried into the cell's log; the cell never interprets it.
    area_mm2, volume_mm3 : float or None
        Optional extras from the scan pipeline.
    """

    center_mm: NDArray[np.float64]
    orientation_rad: float
    length_mm: float
    width_mm: float
    height_mm: float
    encoder_mm: float
    ref: str = ""
    area_mm2: float | None = None
    volume_mm3: float | None = None

    def __post_init__(self) -> None:
        c = np.asarray(self.center_mm, dtype=np.float64).reshape(-1)
        if c.shape != (3,) or not np.all(np.isfinite(c)):
            raise InputError(f"MeasuredPiece center_mm: expected 3 finite values, got {self.center_mm!r}")
        c.setflags(write=False)
        object.__setattr__(self, "center_mm", c)
        object.__setattr__(self, "orientation_rad", wrap_orientation(_finite(self.orientation_rad, "orientation_rad")))
        for key in ("length_mm", "width_mm", "height_mm"):
            v = _finite(getattr(self, key), f"MeasuredPiece {key}")
            if v <= 0:
                raise InputError(f"MeasuredPiece {key} must be > 0, got {v}")
            object.__setattr__(self, key, v)
        if self.width_mm > self.length_mm:
            raise InputError(f"MeasuredPiece: width {self.width_mm} > length {self.length_mm} "
                             "(length is the long axis)")
        object.__setattr__(self, "encoder_mm", _finite(self.encoder_mm, "MeasuredPiece encoder_mm"))

    @classmethod
    def from_piece(cls, piece: Any, encoder_mm: float, ref: str = "") -> MeasuredPiece:
        """From a ``laserkit.scan`` piece (``center_mm``, ``orientation_rad``, ``length_mm``,
        ``width_mm``, ``height_mm``, optional ``area_mm2``, ``volume_mm3``, in the belt frame at
        the scan's frame 0) and the encoder reading at that frame."""
        try:
            return cls(
                np.asarray(piece.center_mm, dtype=np.float64), piece.orientation_rad, piece.length_mm,
                piece.width_mm, piece.height_mm, encoder_mm, ref,
                getattr(piece, "area_mm2", None), getattr(piece, "volume_mm3", None),
            )  # fmt: skip
        except AttributeError as exc:
            raise InputError(f"MeasuredPiece.from_piece: {type(piece).__name__} lacks {exc.name!r}") from None

    def center_at(self, encoder_mm: float) -> NDArray[np.float64]:
        """Where the centre is when the encoder reads ``encoder_mm`` (belt frame, mm, shape (3,))."""
        return self.center_mm + np.array([0.0, float(encoder_mm) - self.encoder_mm, 0.0])

    def extent_along_travel_mm(self) -> float:
        """Length of the footprint's bounding box along belt y, mm."""
        t = self.orientation_rad
        return self.length_mm * abs(math.sin(t)) + self.width_mm * abs(math.cos(t))


@dataclass(frozen=True)
class ScanFailure:
    """Something passed the laser line but could not be measured (segmentation failed, too few
    points, touching pieces not separable, ...).

    Parameters
    ----------
    encoder_mm : float
        Encoder reading at which ``center_mm`` holds (as for :class:`MeasuredPiece`).
    reason : str
        What went wrong, for the rejection record.
    center_mm : array_like of shape (3,), optional
        Rough position, belt frame, mm, if known.
    ref : str
        The sensor's reference.
    """

    encoder_mm: float
    reason: str
    center_mm: NDArray[np.float64] | None = None
    ref: str = ""

    def __post_init__(self) -> None:
        object.__setattr__(self, "encoder_mm", _finite(self.encoder_mm, "ScanFailure encoder_mm"))
        if not isinstance(self.reason, str) or not self.reason:
            raise InputError("ScanFailure reason: expected a non-empty string")
        if self.center_mm is not None:
            c = np.asarray(self.center_mm, dtype=np.float64).reshape(-1)
            if c.shape != (3,) or not np.all(np.isfinite(c)):
                raise InputError(f"ScanFailure center_mm: expected 3 finite values, got {self.center_mm!r}")
            object.__setattr__(self, "center_mm", c)


@dataclass(frozen=True)
class SensorReading:
    """What one :meth:`PieceSensor.poll` returns: newly measured pieces and failures."""

    pieces: tuple[MeasuredPiece, ...] = ()
    failures: tuple[ScanFailure, ...] = ()

    def __post_init__(self) -> None:
        object.__setattr__(self, "pieces", tuple(self.pieces))
        object.__setattr__(self, "failures", tuple(self.failures))
        if not all(isinstance(p, MeasuredPiece) for p in self.pieces):
            raise InputError("SensorReading pieces: expected MeasuredPiece records")
        if not all(isinstance(f, ScanFailure) for f in self.failures):
            raise InputError("SensorReading failures: expected ScanFailure records")

    def __bool__(self) -> bool:
        return bool(self.pieces or self.failures)


@runtime_checkable
class PieceSensor(Protocol):
    """What the cell needs from a piece sensor (the laser-sheet profiler and its pipeline).

    ``poll(encoder_mm)`` is called by the cell between robot motions with the encoder reading
    of now. It must not block for long (a real sensor captures and processes frames in its own
    thread and hands over the finished pieces here). It returns every piece (or failure) whose
    measurement completed since the previous call, each exactly once. A piece that passed the
    laser line and is neither reported as measured nor as a failure is invisible to the cell:
    report failures, do not drop them.
    """

    def poll(self, encoder_mm: float) -> SensorReading:  # pragma: no cover - protocol
        ...


# ---------------------------------------------------------------------------------- simulation
@dataclass
class TruePiece:
    """A simulated cork piece (ground truth), lying flat on the belt.

    ``center_mm`` is its footprint centre in the belt frame **when the encoder reads 0** (it
    moves with the belt: at travel ``e`` it is at ``center_mm + e * y``); the simulation may
    change it (a piece dropped back onto the belt). Mutable on purpose: the world owns it.
    """

    id: int
    center_mm: NDArray[np.float64]
    orientation_rad: float
    length_mm: float
    width_mm: float
    height_mm: float

    def center_at(self, travel_mm: float) -> NDArray[np.float64]:
        """Footprint centre (z = 0) when the belt has travelled ``travel_mm``, belt frame, mm."""
        return np.array([self.center_mm[0], self.center_mm[1] + travel_mm, 0.0])

    def half_extent_y_mm(self) -> float:
        t = self.orientation_rad
        return 0.5 * (self.length_mm * abs(math.sin(t)) + self.width_mm * abs(math.cos(t)))


@dataclass(frozen=True)
class ProfilerErrorModel:
    """Measurement errors of :class:`ModelledProfiler` (independent Gaussians, 1 sigma).

    Defaults: 0.3 mm on the centre's x and y, 0.3 mm on the height (and the centre's z, half of
    it), 0.3 mm on length and width, 0.3 deg on the orientation; ``failure_rate`` 0.02 of the
    pieces are reported as :class:`ScanFailure` ("segmentation failed") instead of measured.
    ``report_lag_mm``: a piece is reported once its trailing edge is this far past the laser line.
    """

    sigma_xy_mm: float = 0.3
    sigma_height_mm: float = 0.3
    sigma_size_mm: float = 0.3
    sigma_orientation_rad: float = math.radians(0.3)
    failure_rate: float = 0.02
    report_lag_mm: float = 5.0

    def __post_init__(self) -> None:
        for key in ("sigma_xy_mm", "sigma_height_mm", "sigma_size_mm", "sigma_orientation_rad", "report_lag_mm"):
            v = _finite(getattr(self, key), f"ProfilerErrorModel {key}")
            if v < 0:
                raise InputError(f"ProfilerErrorModel {key} must be >= 0, got {v}")
            object.__setattr__(self, key, v)
        if not 0.0 <= self.failure_rate <= 1.0:
            raise InputError(f"ProfilerErrorModel failure_rate must be in [0, 1], got {self.failure_rate}")


class ModelledProfiler:
    """A measurement-model sensor: ground truth plus the errors of :class:`ProfilerErrorModel`.

    The laser line lies across the belt at belt y = ``laser_y_mm``. A piece's scan starts
    (frame 0) when its leading edge reaches the line and it is reported once its trailing edge
    is ``report_lag_mm`` past it; its centre is reported for the encoder reading at frame 0, as
    the scan pipeline does. Pieces are the simulation's :class:`TruePiece` objects, read when
    they pass the line. Touching pieces are not modelled (each piece is measured alone).

    Parameters
    ----------
    pieces : sequence of TruePiece
    error : ProfilerErrorModel
    seed : int
    laser_y_mm : float
    """

    def __init__(
        self,
        pieces: Sequence[TruePiece],
        error: ProfilerErrorModel | None = None,
        *,
        seed: int = 0,
        laser_y_mm: float = 0.0,
    ) -> None:
        self.error = error if error is not None else ProfilerErrorModel()
        self.laser_y_mm = _finite(laser_y_mm, "laser_y_mm")
        self._rng = np.random.default_rng([int(seed), 0x5CA7])
        order = sorted(pieces, key=lambda p: self._trail_travel(p))
        self._pending = list(order)
        self.reported: list[int] = []
        """Ids of the true pieces reported so far (measured or failed), in order."""

    def _lead_travel(self, p: TruePiece) -> float:
        return self.laser_y_mm - p.center_mm[1] - p.half_extent_y_mm()

    def _trail_travel(self, p: TruePiece) -> float:
        return self.laser_y_mm - p.center_mm[1] + p.half_extent_y_mm()

    @property
    def remaining(self) -> int:
        """Pieces not reported yet."""
        return len(self._pending)

    def poll(self, encoder_mm: float) -> SensorReading:
        e_now = _finite(encoder_mm, "encoder_mm")
        err = self.error
        pieces: list[MeasuredPiece] = []
        failures: list[ScanFailure] = []
        while self._pending and self._trail_travel(self._pending[0]) + err.report_lag_mm <= e_now:
            p = self._pending.pop(0)
            self.reported.append(p.id)
            e0 = self._lead_travel(p)
            c = p.center_at(e0)
            rng = self._rng
            draws = rng.normal(size=6)
            fail = rng.random() < err.failure_rate
            ref = f"sim-{p.id}"
            if fail:
                failures.append(ScanFailure(e0, "segmentation failed (too few stripe points on the piece)",
                                            c + [0.0, 0.0, p.height_mm / 2], ref))  # fmt: skip
                continue
            L = p.length_mm + err.sigma_size_mm * draws[3]
            W = min(p.width_mm + err.sigma_size_mm * draws[4], L)
            H = max(p.height_mm + err.sigma_height_mm * draws[2], 0.1)
            center = np.array([c[0] + err.sigma_xy_mm * draws[0], c[1] + err.sigma_xy_mm * draws[1], H / 2])
            theta = p.orientation_rad + err.sigma_orientation_rad * draws[5]
            pieces.append(MeasuredPiece(center, theta, L, W, H, e0, ref, L * W, L * W * H))
        return SensorReading(tuple(pieces), tuple(failures))
