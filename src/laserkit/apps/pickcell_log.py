"""The pickcell's event log (JSON lines) and its timeline figure.

Every record is one JSON object on one line with ``kind`` and ``t_s`` (cell time, s) and
``wall_s`` (wall seconds since the log was opened). Kinds:

``transition``  ``piece``, ``state``, ``event``, ``next``, ``action``
``command``     ``piece``, ``device`` (``robot``/``gripper``), ``command``, ``result``, ``retries``,
                and for robot motions ``seq``, ``duration_s``, ``eta_s``, ``elapsed_s``
``fault``       ``piece``, ``device``, ``fault`` (``retransmissions``, ``timeout``, ``protocol``,
                ``resume``, ``reconnect``, ``grip_miss``, ``late``, ``dropped``, ``device``), ``detail``
``phase``       ``piece``, ``phase`` (``scan``: the piece passing the laser line; ``queued``: waiting for
                its turn; ``move``: approach, descent, retreat; ``track``: above the piece, waiting
                for it; ``grip``; ``place``: lift, check, move to the place pose, release),
                ``t0_s``, ``t1_s``
``intake``      ``piece``, ``ref``, the measurement (``length_mm`` ...) or the failure reason
``outcome``     ``piece``, ``outcome`` (``placed``/``rejected``), ``reason``, ``attempts``

:func:`plot_timeline` draws the phases of every piece as bars and marks the faults.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Iterable, Sequence
from pathlib import Path
from typing import IO, Any

import numpy as np

from laserkit.errors import InputError

__all__ = ["EventLog", "read_event_log", "plot_timeline", "PHASE_COLORS", "FAULT_MARKERS"]

PHASE_COLORS = {"scan": "#9ecae1", "queued": "#d9d9d9", "move": "#3182bd", "track": "#6baed6", "grip": "#e6550d",
                "place": "#31a354"}
"""Bar colour of each phase in the timeline."""

FAULT_MARKERS = {
    "retransmissions": ("|", "#636363"),
    "timeout": ("x", "#d62728"),
    "protocol": ("x", "#9467bd"),
    "resume": ("o", "#d62728"),
    "reconnect": ("s", "#d62728"),
    "grip_miss": ("v", "#ff7f0e"),
    "late": ("<", "#8c564b"),
    "dropped": ("D", "#ff7f0e"),
    "device": ("X", "#000000"),
}
"""Marker and colour of each fault kind in the timeline."""


def _plain(v: Any) -> Any:
    if isinstance(v, dict):
        return {str(k): _plain(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_plain(x) for x in v]
    if isinstance(v, np.ndarray):
        return _plain(v.tolist())
    if isinstance(v, (bool, np.bool_)):
        return bool(v)
    if isinstance(v, (int, np.integer)):
        return int(v)
    if isinstance(v, (float, np.floating)):
        f = float(v)
        return round(f, 6) if math.isfinite(f) else None
    return v


class EventLog:
    """Collects records in memory and, with ``path``, streams them as JSON lines (flushed each line,
    so the log survives a crash of the cell).

    Parameters
    ----------
    path : str or Path, optional
        File to write.
    clock : callable, optional
        Cell clock for ``t_s`` (set later with :attr:`clock` if not known yet).
    """

    def __init__(self, path: str | Path | None = None, clock: Any = None) -> None:
        self.path = Path(path) if path is not None else None
        self.clock = clock
        self.records: list[dict[str, Any]] = []
        self._wall0 = time.perf_counter()
        self._fh: IO[str] | None = None
        if self.path is not None:
            try:
                self.path.parent.mkdir(parents=True, exist_ok=True)
                self._fh = self.path.open("w", encoding="utf-8")
            except OSError as exc:
                raise InputError(f"{self.path}: cannot write the event log: {exc}") from None

    def write(self, kind: str, **fields: Any) -> dict[str, Any]:
        """Add a record; ``t_s`` defaults to the clock's now. Returns the record."""
        rec: dict[str, Any] = {"kind": kind}
        if "t_s" not in fields:
            rec["t_s"] = self.clock() if self.clock is not None else None
        rec.update(fields)
        rec["wall_s"] = time.perf_counter() - self._wall0
        rec = _plain(rec)
        self.records.append(rec)
        if self._fh is not None:
            self._fh.write(json.dumps(rec) + "\n")
            self._fh.flush()
        return rec

    def of_kind(self, kind: str) -> list[dict[str, Any]]:
        return [r for r in self.records if r["kind"] == kind]

    def close(self) -> None:
        if self._fh is not None:
            self._fh.close()
            self._fh = None

    def __enter__(self) -> EventLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


def read_event_log(path: str | Path) -> list[dict[str, Any]]:
    """Read a JSON-lines event log.

    Raises
    ------
    InputError
        Missing file or a line that is not a JSON object (names the line).
    """
    p = Path(path)
    try:
        lines = p.read_text(encoding="utf-8").splitlines()
    except FileNotFoundError:
        raise InputError(f"{p}: event log not found") from None
    out = []
    for k, line in enumerate(lines, 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError as exc:
            raise InputError(f"{p}:{k}: not JSON: {exc}") from None
        if not isinstance(rec, dict) or "kind" not in rec:
            raise InputError(f"{p}:{k}: expected a JSON object with 'kind'")
        out.append(rec)
    return out


def plot_timeline(records: Sequence[dict[str, Any]] | Iterable[dict[str, Any]], path: str | Path,
                  *, title: str = "pickcell timeline") -> Path:
    """Draw the timeline of a run: one row per piece, bars for its phases, faults marked.

    Parameters
    ----------
    records : sequence of dict
        Event log records (:attr:`EventLog.records` or :func:`read_event_log`).
    path : str or Path
        PNG file to write.

    Returns
    -------
    Path
    """
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    recs = list(records)
    phases = [r for r in recs if r["kind"] == "phase" and r.get("piece") is not None]
    faults = [r for r in recs if r["kind"] == "fault"]
    outcomes = {r["piece"]: r for r in recs if r["kind"] == "outcome"}
    pieces = sorted({r["piece"] for r in recs if r.get("piece") is not None})
    row = {p: k for k, p in enumerate(pieces)}
    n = max(len(pieces), 1)
    fig = Figure(figsize=(12, max(3.0, 0.22 * n + 1.5)))
    FigureCanvasAgg(fig)  # no pyplot: no global backend switch
    ax = fig.subplots()
    for r in phases:
        y = row[r["piece"]]
        t0, t1 = r["t0_s"], r["t1_s"]
        ax.barh(y, max(t1 - t0, 1e-3), left=t0, height=0.25 if r["phase"] == "queued" else 0.6,
                color=PHASE_COLORS.get(r["phase"], "#bbbbbb"), edgecolor="none")
    used_faults = set()
    for r in faults:
        p = r.get("piece")
        y = row[p] if p in row else -1
        m, c = FAULT_MARKERS.get(r["fault"], ("*", "#000000"))
        ax.plot(r["t_s"], y, marker=m, color=c, markersize=6, linestyle="none")
        used_faults.add(r["fault"])
    t_max = max([r.get("t1_s", r.get("t_s") or 0.0) or 0.0 for r in recs] + [1.0])
    for p, r in outcomes.items():
        if r["outcome"] != "placed" and p in row:
            ax.text(t_max * 1.005, row[p], str(r.get("reason", ""))[:38], va="center", fontsize=6, color="#a50f15")
    ax.set_yticks(range(len(pieces)))
    ax.set_yticklabels([f"{p}{'' if outcomes.get(p, {}).get('outcome') == 'placed' else ' x'}" for p in pieces],
                       fontsize=6)
    ax.invert_yaxis()
    ax.set_xlabel("cell time (s)")
    ax.set_ylabel("piece (x: rejected)")
    ax.set_title(title, loc="left", fontsize=9, pad=18)
    handles: list[Any] = [Patch(color=c, label=k) for k, c in PHASE_COLORS.items()]
    for k in sorted(used_faults):
        m, c = FAULT_MARKERS.get(k, ("*", "#000000"))
        handles.append(Line2D([], [], marker=m, color=c, linestyle="none", label=k))
    ax.legend(handles=handles, loc="lower left", bbox_to_anchor=(0.0, 1.0), fontsize=7, ncol=min(len(handles), 12),
              frameon=False, borderaxespad=0.2, handlelength=1.5, columnspacing=1.2)
    ax.set_xlim(left=min([r["t0_s"] for r in phases] + [0.0]), right=t_max * 1.25)
    ax.grid(axis="x", alpha=0.3)
    fig.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(out, dpi=110, bbox_inches="tight")
    return out
