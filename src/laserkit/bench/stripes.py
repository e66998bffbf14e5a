"""Stripe extraction: accuracy per method against the renderer's exact truth, and speed.

Run ``laserkit bench stripes`` (``--quick`` for a smaller run, ``--json`` for one JSON object
instead of Markdown); ``run(...) -> dict`` and ``markdown(result)`` are the importable entry
points, ``benchmarks/bench_stripes.py`` the script that writes docs/.

Accuracy: rendered 640x480 profiler frames (``mono_camera``, red sheet over a belt) with the
renderer's noise model; the error of every valid column against ``sim.truth.sheet_profile`` in
columns with one truth crossing, away from jumps of the line (the ends of a segment mix two
surfaces in one pixel). Brightness levels reuse one render: laser light is linear in the laser
power, so ``base + k * laser_signal`` through ``sim.sensor.expose`` is the frame with the power
scaled by k. Peak levels are the median column peak of the unclipped laser light, DN (8 bit).

Speed: the single-frame and batch APIs on 640x480 uint8 frames, CPU time (``process_time``)
of a process pinned to one core with OpenCV on one thread, medians of repeats, beside a plain
``frame.copy()`` (the memory-bandwidth floor).
"""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from laserkit.bench._timing import cpu_median, one_core
from laserkit.camera import mono_camera
from laserkit.geometry import Pose, rot_x, rot_y, rot_z
from laserkit.laser.stripes import METHODS, StripeResult, extract_stripe, extract_stripe_batch
from laserkit.sim import (
    Box,
    Constant,
    HeightField,
    Lighting,
    Noise,
    PlanePatch,
    Scene,
    SceneCamera,
    Sensor,
    Sheet,
    look_at,
    render,
)
from laserkit.sim.sensor import expose
from laserkit.sim.truth import sheet_profile

__all__ = ["SCENES", "WIDTHS", "make_scene", "run", "format_markdown"]

SCENES = ("flat", "tilted", "boxes", "heightfield", "reflection", "tape")
"""flat belt; tilted plane; two boxes (the line jumps); a bumpy textured height field; a second,
weaker sheet (a reflection) ~40 px from the line; a white tape beside the line in bright ambient
light (a brighter false line that a laser-off background frame removes)."""

WIDTHS = {  # name: (sheet half-thickness mm, optical blur sigma px); FWHM measured in the run
    "thin": (0.05, 0.3),
    "normal": (0.3, 0.7),
    "wide": (3.0, 0.7),
}


def make_scene(kind: str, width: str = "normal", scale: float = 1.0) -> Scene:
    """A profiler scene: ``kind`` one of :data:`SCENES`, ``width`` one of :data:`WIDTHS`."""
    thickness, blur = WIDTHS[width]
    cam = mono_camera().scaled(scale)
    pose = look_at([0, -150, 400], [0, 10, 0], up=[0, 1, 0], src="p")
    belt = PlanePatch(Pose.identity("world", "belt"), None, Constant(np.full(3, 0.45)), "belt")
    # Turned slightly about z: the line slants and its subpixel phase sweeps all values.
    sheets = [Sheet([0, 0, 450], [0, 0, -1], [1, 0.04, 0], 70.0, "red", 10.0, thickness, 0.5, 450, "main")]
    surfaces: list[Any] = [belt]
    ambient = 0.012
    if kind == "tilted":
        surfaces = [PlanePatch(Pose.from_rt(rot_y(np.radians(25)) @ rot_x(np.radians(10)), [0, 0, 20], "world", "t"),
                               None, Constant(np.full(3, 0.5)), "tilted")]
    elif kind == "boxes":
        surfaces += [Box(Pose.from_rt(rot_z(np.radians(15)), [-70, 0, 12.5], "world", "b1"), (50, 60, 25),
                         Constant(np.full(3, 0.6)), "b1"),
                     Box(Pose.from_rt(rot_z(np.radians(-10)), [55, 5, 30], "world", "b2"), (40, 50, 60),
                         Constant(np.full(3, 0.35)), "b2")]
    elif kind == "heightfield":
        xs = np.linspace(-160, 160, 65)
        X, Y = np.meshgrid(xs, xs)
        Z = (4 + 12 * np.exp(-((X + 60) ** 2 + Y**2) / (2 * 30.0**2)) + 18 * np.exp(-((X - 50) ** 2 + Y**2) / 800.0)
             + 2 * np.sin(X / 9.0) * np.cos(Y / 13.0))
        surfaces = [HeightField(Pose.identity("world", "hf"), (-160, 160), (-160, 160), Z,
                                Noise(np.full(3, 0.5), 0.1, 20.0, seed=3), "hf")]
    elif kind == "reflection":
        sheets.append(Sheet([0, -60, 450], [0, 0, -1], [1, 0, 0], 70.0, "red", 4.0, thickness, 0.5, 450, "ghost"))
    elif kind == "tape":
        surfaces.append(PlanePatch(Pose.from_rt(rot_z(np.radians(-2)), [0, 25, 0.2], "world", "tape"), (400.0, 2.5),
                                   Constant(np.full(3, 0.95)), "tape"))
        ambient = 0.045
    elif kind != "flat":
        raise ValueError(f"unknown scene {kind!r}; choose from {SCENES}")
    sensor = Sensor(mono=True, saturation_mw_mm2=0.06, blur_sigma_px=blur)
    return Scene((SceneCamera("p", cam, pose),), tuple(surfaces), tuple(sheets), Lighting(ambient), sensor, 0)


@dataclass
class _Rendered:
    scene: Scene
    base: np.ndarray
    laser: np.ndarray
    truth_v: np.ndarray
    good: np.ndarray
    count: np.ndarray

    def frame(self, peak_dn: float, seed: int) -> np.ndarray:
        col_peak = self.laser.max(axis=0)
        k = peak_dn / 255.0 / np.median(col_peak[col_peak > 0])
        sig = (self.base + k * self.laser)[:, :, None].astype(np.float32)
        return expose(sig, self.scene.sensor, np.random.default_rng(seed))

    def background(self, seed: int) -> np.ndarray:
        return expose(self.base[:, :, None].astype(np.float32), self.scene.sensor, np.random.default_rng(seed))

    def score(self, res: StripeResult) -> dict[str, float]:
        """Errors of the correct detections (within 1 px of the truth) in the evaluated columns,
        the fraction of those columns detected correctly, and the wrong detections: valid
        columns more than 1 px from their truth, or with no truth in the column or its neighbours."""
        err = res.position_px - self.truth_v
        ok = self.good & res.valid & (np.abs(err) <= 1.0)
        e = err[ok]
        lit = self.count > 0
        near = np.isfinite(self.truth_v) & res.valid
        return {
            "rms_px": float(np.sqrt(np.mean(e**2))) if e.size else float("nan"),
            "max_px": float(np.abs(e).max()) if e.size else float("nan"),
            "detection": float(np.count_nonzero(ok) / max(np.count_nonzero(self.good), 1)),
            "wrong": int(np.count_nonzero(np.abs(err[near]) > 1.0)
                         + np.count_nonzero(res.valid & ~(np.convolve(lit, np.ones(3), mode="same") > 0))),
            "columns": int(np.count_nonzero(self.good)),
        }


def _render(kind: str, width: str, scale: float) -> _Rendered:
    sc = make_scene(kind, width, scale)
    r = render(sc)
    u, v, _ = sheet_profile(sc, "main")
    W = sc.cameras[0].model.width
    ui = u.astype(int)
    count = np.bincount(ui, minlength=W)
    truth = np.full(W, np.nan)
    one = count[ui] == 1
    truth[ui[one]] = v[one]
    jump = ~(np.abs(np.diff(truth)) <= 1.5)
    near_jump = np.zeros(W, bool)
    near_jump[1:] |= jump
    near_jump[:-1] |= jump
    return _Rendered(sc, (r.signal - r.laser_signal)[:, :, 0], r.laser_signal[:, :, 0], truth,
                     np.isfinite(truth) & ~near_jump, count)


def _pooled(rd: _Rendered, method: str, peak_dn: float, seeds: Sequence[int], background: bool = False
            ) -> dict[str, float]:
    """Scores over several noise draws, pooled (RMS over all errors, max of the maxima)."""
    rows = []
    for s in seeds:
        img = rd.frame(peak_dn, s)
        bg = rd.background(1000 + s) if background else None
        res = extract_stripe(img, method, background=bg)
        rows.append((rd.score(res), res))
    sc = [r for r, _ in rows]
    n = np.array([r["columns"] * r["detection"] for r in sc])
    rms = np.nan_to_num(np.array([r["rms_px"] for r in sc]))
    return {
        "rms_px": float(np.sqrt(np.sum(n * rms**2) / n.sum())) if n.sum() else float("nan"),
        "max_px": float(np.nanmax([r["max_px"] for r in sc])) if n.sum() else float("nan"),
        "detection": float(np.mean([r["detection"] for r in sc])),
        "wrong": int(sum(r["wrong"] for r in sc)),
        "saturated": float(np.mean([res.saturated[res.valid].mean() if res.valid.any() else 0.0 for _, res in rows])),
        "fwhm_px": float(np.nanmedian(np.concatenate([res.width_px for _, res in rows]))),
    }


# ---------------------------------------------------------------------------------- speed


def _speed(frames: np.ndarray, methods: Sequence[str], repeats: int) -> dict[str, Any]:

    with one_core():
        F, H, W = frames.shape
        copy_s = cpu_median(lambda: frames[0].copy(), repeats, inner=200)
        out = []
        for m in methods:
            single = cpu_median(lambda m=m: [extract_stripe(f, m) for f in frames], repeats) / F
            batch = cpu_median(lambda m=m: extract_stripe_batch(frames, m), repeats) / F
            out.append({"method": m, "single_ms": 1e3 * single, "batch_ms": 1e3 * batch,
                        "single_profiles_per_s": W / single, "batch_profiles_per_s": W / batch,
                        "single_ratio_to_copy": single / copy_s, "batch_ratio_to_copy": batch / copy_s})
        return {"frame": [H, W], "frames_per_batch": F, "copy_ms": 1e3 * copy_s, "methods": out}


# ---------------------------------------------------------------------------------- run
def run(*, quick: bool = False, scale: float = 1.0, methods: Sequence[str] = METHODS, seeds: int | None = None,
        speed_repeats: int | None = None) -> dict[str, Any]:
    """Accuracy and speed of every stripe method; a JSON-ready dict (see :func:`format_markdown`).

    Parameters
    ----------
    quick : bool
        Fewer scenes, noise draws and repeats (a smoke run, ~1 minute).
    scale : float
        Image scale of the accuracy scenes (1.0: 640x480).
    methods : sequence of str
    seeds : int, optional
        Noise draws per configuration (default 3, quick 1).
    speed_repeats : int, optional
        Timing repeats (default 15, quick 5).
    """
    t_start = time.perf_counter()
    seeds_ = list(range(seeds if seeds is not None else (1 if quick else 3)))
    scenes = ("flat", "boxes", "reflection") if quick else SCENES[:-1]
    realistic = 120.0
    cache: dict[tuple[str, str], _Rendered] = {}

    def rd(kind: str, width: str = "normal") -> _Rendered:
        if (kind, width) not in cache:
            cache[(kind, width)] = _render(kind, width, scale)
        return cache[(kind, width)]

    by_scene = [{"scene": k, "method": m, **_pooled(rd(k), m, realistic, seeds_)} for k in scenes for m in methods]
    by_width = [{"width": w, "method": m, **_pooled(rd("tilted" if not quick else "flat", w), m, realistic, seeds_)}
                for w in WIDTHS for m in methods]
    levels = (40.0, 120.0, 200.0, 510.0, 1020.0) if not quick else (40.0, 200.0, 1020.0)
    by_level = [{"width": w, "peak_dn": lv, "method": m,
                 **_pooled(rd("tilted" if not quick else "flat", w), m, lv, seeds_)}
                for w in ("normal", "wide") for lv in levels for m in methods]
    background = []
    if not quick:
        for m in methods:
            for use_bg in (False, True):
                background.append({"method": m, "background_frame": use_bg,
                                   **_pooled(rd("tape"), m, 80.0, seeds_, background=use_bg)})
    frames_src = rd("boxes") if scale == 1.0 else _render("boxes", "normal", 1.0)
    frames = np.stack([frames_src.frame(realistic, 100 + s) for s in range(8 if quick else 16)])
    speed = _speed(frames, methods, speed_repeats or (5 if quick else 15))
    return {
        "benchmark": "stripes",
        "command": "laserkit bench stripes" + (" --quick" if quick else ""),
        "machine": {"python": platform.python_version(), "numpy": np.__version__, "processor": platform.machine(),
                    "cpus": os.cpu_count(), "load_avg": list(os.getloadavg()) if hasattr(os, "getloadavg") else None},
        "image": [int(frames_src.laser.shape[0] * scale), int(frames_src.laser.shape[1] * scale)],
        "realistic_peak_dn": realistic,
        "noise_draws": len(seeds_),
        "by_scene": by_scene,
        "by_width": by_width,
        "by_level": by_level,
        "background": background,
        "speed": speed,
        "elapsed_s": time.perf_counter() - t_start,
    }


# ---------------------------------------------------------------------------------- output
def _cell(r: dict[str, Any]) -> str:
    det = f"{100 * r['detection']:.0f}%"
    wrong = f", {r['wrong']} wrong" if r["wrong"] else ""
    err = "-" if not np.isfinite(r["rms_px"]) else f"{r['rms_px']:.3f} / {r['max_px']:.2f}"
    return f"{err} ({det}{wrong})"


def _table(rows: list[dict[str, Any]], col_key: str, col_fmt: Callable[[Any], str], methods: Sequence[str]) -> str:
    cols = list(dict.fromkeys(r[col_key] for r in rows))
    head = "| method | " + " | ".join(col_fmt(c) for c in cols) + " |"
    sep = "|---|" + "---|" * len(cols)
    lines = [head, sep]
    for m in methods:
        cells = [next(_cell(r) for r in rows if r["method"] == m and r[col_key] == c) for c in cols]
        lines.append(f"| {m} | " + " | ".join(cells) + " |")
    return "\n".join(lines)


def format_markdown(res: dict[str, Any]) -> str:
    """The Markdown tables of a :func:`run` result."""
    methods = list(dict.fromkeys(r["method"] for r in res["by_scene"]))
    H, W = res["image"]
    out = [f"Cells: RMS / max error (px) against the exact truth, of the columns found within 1 px of it; the "
           f"share of columns found so (and wrong detections: more than 1 px off, or where there is no line); "
           f"{res['noise_draws']} noise draw(s) pooled; {W}x{H} frames.", ""]
    out += [f"### By scene (normal stripe, peak {res['realistic_peak_dn']:.0f} DN)", "",
            _table(res["by_scene"], "scene", str, methods), ""]
    fw = {r["width"]: r["fwhm_px"] for r in res["by_width"] if r["method"] == "cog"}
    out += [f"### By stripe width (peak {res['realistic_peak_dn']:.0f} DN)", "",
            _table(res["by_width"], "width", lambda w: f"{w} (FWHM {fw[w]:.1f} px)", methods), ""]
    for w in dict.fromkeys(r["width"] for r in res["by_level"]):
        rows = [r for r in res["by_level"] if r["width"] == w]
        sat = {r["peak_dn"]: r["saturated"] for r in rows if r["method"] == methods[0]}
        out += [f"### By brightness ({w} stripe; peak of the unclipped stripe, 255 = full scale)", "",
                _table(rows, "peak_dn", lambda p, sat=sat: f"{p:.0f} DN" + (f" ({100 * sat[p]:.0f}% sat.)"
                                                                           if sat[p] > 0 else ""), methods), ""]
    if res["background"]:
        rows = [{**r, "bg": "with background frame" if r["background_frame"] else "without"}
                for r in res["background"]]
        out += ["### Laser-off background frame (white tape beside the line in bright ambient light, 80 DN)", "",
                _table(rows, "bg", str, methods), ""]
    sp = res["speed"]
    H2, W2 = sp["frame"]
    out += [f"### Speed ({W2}x{H2} uint8, one core, CPU time, median of repeats; batch of "
            f"{sp['frames_per_batch']} frames)", "",
            f"`frame.copy()`: {1e3 * sp['copy_ms']:.1f} us (the memory-bandwidth floor).", "",
            "| method | single frame ms | profiles/s | x copy | batch ms/frame | profiles/s | x copy |",
            "|---|---|---|---|---|---|---|"]
    for r in sp["methods"]:
        out.append(f"| {r['method']} | {r['single_ms']:.2f} | {r['single_profiles_per_s']:,.0f} | "
                   f"{r['single_ratio_to_copy']:.0f} | {r['batch_ms']:.2f} | {r['batch_profiles_per_s']:,.0f} | "
                   f"{r['batch_ratio_to_copy']:.0f} |")
    m = res["machine"]
    out += ["", f"Machine: {m['processor']}, {m['cpus']} CPUs, Python {m['python']}, numpy {m['numpy']}, "
                f"load average {m['load_avg']}; `{res['command']}`, {res['elapsed_s']:.0f} s."]
    return "\n".join(out)


markdown = format_markdown
