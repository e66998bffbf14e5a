"""The pickcell's books: the running record of every piece the sensor reported, its final
outcome, and the report of a run (the CLI's JSON keys of DESIGN.md)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

from laserkit.apps.pickcell_sensor import MeasuredPiece, ScanFailure

__all__ = ["PieceRecord", "PieceOutcome", "CellReport"]


@dataclass
class PieceRecord:
    """The cell's running record of one piece the sensor reported (its outcome comes from it)."""

    id: int
    ref: str
    measurement: MeasuredPiece | None
    failure: ScanFailure | None
    t_scan_s: float
    t_intake_s: float
    status: str = "new"  # new, queued, active, placed, rejected
    reason: str = ""
    attempts: int = 0
    grip_misses: int = 0
    replans: int = 0
    t_done_s: float | None = None
    last_problem: str = ""
    t_scan_end_s: float = 0.0
    queued_logged: bool = False

    @property
    def encoder_mm(self) -> float:
        return self.measurement.encoder_mm if self.measurement is not None else self.failure.encoder_mm  # type: ignore[union-attr]

    def y_at(self, travel_mm: float) -> float:
        if self.measurement is not None:
            return float(self.measurement.center_at(travel_mm)[1])
        f = self.failure
        y = float(f.center_mm[1]) if f is not None and f.center_mm is not None else 0.0
        return y + travel_mm - self.encoder_mm


@dataclass(frozen=True)
class PieceOutcome:
    """The final record of one piece."""

    piece: int
    outcome: str
    reason: str
    ref: str
    attempts: int
    grip_misses: int
    replans: int
    length_mm: float | None
    t_intake_s: float
    t_done_s: float

    def to_dict(self) -> dict[str, Any]:
        return {
            "piece": self.piece, "outcome": self.outcome, "reason": self.reason, "ref": self.ref,
            "attempts": self.attempts, "grip_misses": self.grip_misses, "replans": self.replans,
            "length_mm": self.length_mm, "t_intake_s": self.t_intake_s, "t_done_s": self.t_done_s,
        }  # fmt: skip


@dataclass(frozen=True)
class CellReport:
    """What a run of the cell did.

    Attributes
    ----------
    outcomes : tuple of PieceOutcome
        One per piece the sensor reported, in id order.
    unresolved : tuple of int
        Ids of pieces without an outcome (should be empty).
    retries : dict
        Retries by kind (link retransmissions, resumes, reconnects, grasp misses, re-plans, ...).
    moves : list of dict
        Every robot motion the cell saw completed: ``session``, ``seq``, ``command``, ``piece``.
    link_stats : dict
        :class:`~laserkit.devices.abb_link.LinkStats` at the end.
    cell_time_s : float
        Cell time from the start to the end of the run.
    stopped_by : str
        ``finished`` or why the cell stopped early.
    """

    outcomes: tuple[PieceOutcome, ...]
    unresolved: tuple[int, ...]
    retries: dict[str, int]
    moves: list[dict[str, Any]]
    link_stats: dict[str, int]
    cell_time_s: float
    stopped_by: str

    @property
    def placed(self) -> int:
        return sum(o.outcome == "placed" for o in self.outcomes)

    @property
    def rejected(self) -> list[dict[str, Any]]:
        return [{"piece": o.piece, "reason": o.reason} for o in self.outcomes if o.outcome == "rejected"]

    @property
    def lost(self) -> int:
        return len(self.unresolved)

    @property
    def total_retries(self) -> int:
        return int(sum(self.retries.values()))

    def to_dict(self) -> dict[str, Any]:
        """The CLI's JSON keys (DESIGN.md) plus details."""
        return {
            "pieces": len(self.outcomes) + len(self.unresolved),
            "placed": self.placed,
            "rejected": self.rejected,
            "lost": self.lost,
            "retries": self.total_retries,
            "retries_by_kind": dict(self.retries),
            "outcomes": [o.to_dict() for o in self.outcomes],
            "moves_completed": len(self.moves),
            "cell_time_s": self.cell_time_s,
            "stopped_by": self.stopped_by,
            "link": dict(self.link_stats),
        }
