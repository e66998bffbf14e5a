"""The tracking loop in simulation: hit error on the board against distance and hand-eye error,
and the figure ``docs/figures/track_error.png``.

Run ``laserkit bench track`` (``--quick`` for a smaller run, ``--json``, ``-o FILE``) or
``python benchmarks/bench_track.py [--figure PATH] [--replot JSON]`` to draw the figure.

Every run is :func:`laserkit.apps.track_sim.run_sim`: rendered stereo pairs of a green dot moving
on a white board (office light with a lamp's glare, board tilted 10 / -5 deg), the real
``DynamixelBus`` on an emulated MX-64 bus, pointing IK, and the red beam's hit on the board
compared with the green dot (exact ray-plane intersections).

1. Distance: 600-2000 mm, with the hand-eye of the simulation (``true``), calibrated on
   simulated board views (``calibrated``, one calibration per seed) and the published measured
   simplification (``measured``).
2. Hand-eye error at 1000 mm: the true ``tool_from_cam`` turned by 0-1 deg about a random axis,
   or shifted by 0-5 mm (``perturbed``).
"""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np

from laserkit.apps.track_sim import SimConfig, run_sim

__all__ = ["run", "markdown", "plot"]

DISTANCES_MM = (600.0, 800.0, 1000.0, 1400.0, 2000.0)
ROTATIONS_DEG = (0.0, 0.05, 0.1, 0.2, 0.5, 1.0)
TRANSLATIONS_MM = (0.0, 1.0, 2.0, 5.0)


def _one(**kw: Any) -> dict[str, Any]:
    s = run_sim(SimConfig(**kw)).summary
    hits = [r["hit_error_mm"] for r in s["records"] if r.get("hit_error_mm") is not None]
    return {"hits_mm": hits, "hit_error_mm": s["hit_error_mm"], "hand_eye": s["hand_eye"],
            "failures": s["detection_failures"] + s["unreachable"], "dot_error_mm": s["dot_error_mm"]}


def _pool(runs: list[dict[str, Any]]) -> dict[str, Any]:
    h = np.array([x for r in runs for x in r["hits_mm"]], dtype=np.float64)
    return {"median_mm": float(np.median(h)) if h.size else None, "p90_mm": float(np.percentile(h, 90)) if h.size
            else None, "max_mm": float(h.max()) if h.size else None, "n": int(h.size),
            "failures": int(sum(r["failures"] for r in runs)),
            "hand_eye_rotation_deg": [r["hand_eye"]["rotation_error_deg"] for r in runs],
            "hand_eye_translation_mm": [r["hand_eye"]["translation_error_mm"] for r in runs],
            "hits_mm": h.tolist()}


def run(*, quick: bool = False, steps: int | None = None, seeds: int | None = None,
        progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Hit error against distance (per hand-eye mode) and against hand-eye error; JSON-ready.

    Parameters
    ----------
    quick : bool
        Fewer distances, levels and steps (a smoke run).
    steps : int, optional
        Steps per run (default 10, quick 4).
    seeds : int, optional
        Calibrations per distance for the ``calibrated`` mode (default 3, quick 1).
    progress : callable, optional
        ``progress(done, total)`` over the simulated runs.
    """
    t0 = time.perf_counter()
    n = steps or (4 if quick else 10)
    ns = seeds or (1 if quick else 3)
    dists = (600.0, 1000.0, 2000.0) if quick else DISTANCES_MM
    rots = (0.0, 0.2, 1.0) if quick else ROTATIONS_DEG
    trans = (0.0, 5.0) if quick else TRANSLATIONS_MM
    total = len(dists) * (2 + ns) + (len(rots) + len(trans)) * ns
    done = [0]

    def one(**kw: Any) -> dict[str, Any]:
        r = _one(**kw)
        done[0] += 1
        if progress:
            progress(done[0], total)
        return r

    by_distance = []
    for d in dists:
        for mode, k in (("true", 1), ("calibrated", ns), ("measured", 1)):
            runs = [one(steps=n, seed=s, distance_mm=d, hand_eye=mode) for s in range(k)]
            by_distance.append({"distance_mm": d, "hand_eye": mode, **_pool(runs)})
    by_rotation = [{"rotation_deg": a, **_pool([one(steps=n, seed=s, distance_mm=1000.0, hand_eye="perturbed",
                                                     hand_eye_error_deg=a) for s in range(ns)])} for a in rots]
    by_translation = [{"translation_mm": t, **_pool([one(steps=n, seed=s, distance_mm=1000.0, hand_eye="perturbed",
                                                          hand_eye_error_mm=t) for s in range(ns)])} for t in trans]
    return {
        "benchmark": "track",
        "command": "laserkit bench track" + (" --quick" if quick else ""),
        "machine": {"python": platform.python_version(), "numpy": np.__version__, "processor": platform.machine(),
                    "cpus": os.cpu_count(), "load_avg": list(os.getloadavg()) if hasattr(os, "getloadavg") else None},
        "steps_per_run": n,
        "calibrations_per_distance": ns,
        "by_distance": by_distance,
        "by_rotation": by_rotation,
        "by_translation": by_translation,
        "elapsed_s": time.perf_counter() - t0,
    }


def _fmt(x: float | None) -> str:
    return "-" if x is None else f"{x:.2f}"


def markdown(res: dict[str, Any]) -> str:
    """The Markdown tables of a :func:`run` result."""
    out = [f"Hit error on the board (mm): median / 90th percentile / max over the aimed steps "
           f"({res['steps_per_run']} steps per run; calibrated: {res['calibrations_per_distance']} calibrations "
           "pooled).", "", "### Against distance", "",
           "| distance mm | true hand-eye | calibrated | measured (published) |", "|---|---|---|---|"]
    dists = list(dict.fromkeys(r["distance_mm"] for r in res["by_distance"]))
    for d in dists:
        cells = []
        for mode in ("true", "calibrated", "measured"):
            r = next(x for x in res["by_distance"] if x["distance_mm"] == d and x["hand_eye"] == mode)
            fail = f" ({r['failures']} failed)" if r["failures"] else ""
            cells.append(f"{_fmt(r['median_mm'])} / {_fmt(r['p90_mm'])} / {_fmt(r['max_mm'])}{fail}")
        out.append(f"| {d:.0f} | " + " | ".join(cells) + " |")
    cal = [x for r in res["by_distance"] if r["hand_eye"] == "calibrated" for x in r["hand_eye_rotation_deg"]]
    calt = [x for r in res["by_distance"] if r["hand_eye"] == "calibrated" for x in r["hand_eye_translation_mm"]]
    mes = next(r for r in res["by_distance"] if r["hand_eye"] == "measured")
    out += ["", f"Calibrated hand-eye errors: {min(cal):.3f}-{max(cal):.3f} deg, {min(calt):.2f}-{max(calt):.2f} mm; "
                f"measured: {mes['hand_eye_rotation_deg'][0]:.2f} deg, {mes['hand_eye_translation_mm'][0]:.2f} mm.",
            "", "### Against hand-eye error at 1000 mm", "", "| rotation deg | hit error mm |", "|---|---|"]
    for r in res["by_rotation"]:
        out.append(f"| {r['rotation_deg']:g} | {_fmt(r['median_mm'])} / {_fmt(r['p90_mm'])} / {_fmt(r['max_mm'])} |")
    out += ["", "| translation mm | hit error mm |", "|---|---|"]
    for r in res["by_translation"]:
        out.append(f"| {r['translation_mm']:g} | {_fmt(r['median_mm'])} / {_fmt(r['p90_mm'])} / "
                   f"{_fmt(r['max_mm'])} |")
    m = res["machine"]
    out += ["", f"Machine: {m['processor']}, {m['cpus']} CPUs, Python {m['python']}, load average {m['load_avg']}; "
                f"`{res['command']}`, {res['elapsed_s']:.0f} s."]
    return "\n".join(out)


def plot(res: dict[str, Any], path: str | os.PathLike[str]) -> Path:
    """Two panels: hit error against distance per hand-eye mode, and against hand-eye rotation error."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4), constrained_layout=True)
    styles = {"true": ("tab:green", "o", "true hand-eye"), "calibrated": ("tab:blue", "s", "calibrated hand-eye"),
              "measured": ("tab:red", "^", "measured (published) hand-eye")}
    for mode, (col, mk, label) in styles.items():
        rows = [r for r in res["by_distance"] if r["hand_eye"] == mode]
        d = np.array([r["distance_mm"] for r in rows])
        med = np.array([r["median_mm"] for r in rows], dtype=float)
        p90 = np.array([r["p90_mm"] for r in rows], dtype=float)
        a.plot(d, med, marker=mk, color=col, label=f"{label} (median)")
        a.plot(d, p90, marker=mk, color=col, ls=":", alpha=0.7, label="90th percentile")
    a.set_xlabel("board distance, mm")
    a.set_ylabel("hit error on the board, mm")
    a.set_yscale("log")
    a.axhline(3.0, color="grey", lw=0.8, ls="--", label="3 mm")
    a.set_title("Hit error against distance")
    a.legend(fontsize=7)
    rot = np.array([r["rotation_deg"] for r in res["by_rotation"]])
    med = np.array([r["median_mm"] for r in res["by_rotation"]], dtype=float)
    p90 = np.array([r["p90_mm"] for r in res["by_rotation"]], dtype=float)
    b.plot(rot, med, "o-", color="tab:purple", label="median")
    b.plot(rot, p90, "o:", color="tab:purple", alpha=0.7, label="90th percentile")
    b.plot(rot, 1000.0 * np.radians(rot), "k--", lw=0.8, label="1000 mm x rotation error")
    b.set_xlabel("hand-eye rotation error, deg")
    b.set_ylabel("hit error at 1000 mm, mm")
    b.set_title("Hit error against hand-eye error")
    b.legend(fontsize=7)
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(p, dpi=120)
    plt.close(fig)
    return p
