"""Stereo laser-dot location: detection per method x lighting, 3D error against its predicted
standard deviation per distance, and speed, on rendered pairs with exact truth.

Run ``laserkit bench stereo`` (``--quick`` for a smaller run, ``--json`` for one JSON object
instead of Markdown, ``-o FILE`` to keep the tables) or ``python benchmarks/bench_stereo.py``
(``--speed-only`` for the speed table alone, to measure again on a quiet machine).

Scenes: the simulated track set-up (:class:`laserkit.apps.track_sim.TrackWorld`: two 640x480
webcams 100 mm apart on the arm's tool at its home posture, a white board in front, a grey wall
behind) with the board at 600-2000 mm, three board tilts, four lighting presets (dim, office
with a lamp's highlight, bright, and a strong, saturating glare) and the green dot at random
places in view (at least 12 px from the border of both images: template matching needs its
window inside the image). Every scene has red dots too: the arm's own laser (where it points, the board
centre) and, in half of the scenes, a second red pointer 4-9 mm from the green dot (2-10 px in
the images, often overlapping it).

Each rendered pair is exposed again with fresh sensor noise several times (the renderer's
expected signal through ``sim.sensor.expose``), so noise draws cost little.

Detection: a detection is correct when the detector's most confident green spot lies within
1.5 px of the exact projection of the green beam's hit; anything else (nothing, or the wrong
place) is a miss. Centre error: of correct detections, px; predicted: the detector's
``sigma_px`` (with the sensor's known gain). 3D: :func:`laserkit.apps.track.locate_dot` on the
pair against the true point in the left camera frame; predicted: ``sqrt(trace Cov)`` from the
pixel sigmas.

Speed: :func:`~laserkit.apps.track.locate_dot` (detection in both images and triangulation) on
640x480 pairs, CPU time (``process_time``) of a process pinned to one core with OpenCV on one
thread, medians of repeats, beside a plain copy of both frames and an HSV conversion of both;
with the right image searched along the left detections' epipolar curves (the default) and in
full.
"""

from __future__ import annotations

import os
import platform
import time
from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

from laserkit.apps.track import DetectOptions, locate_dot
from laserkit.apps.track_sim import LIGHTING, TrackWorld
from laserkit.bench._timing import cpu_median, one_core
from laserkit.errors import EstimationError
from laserkit.laser.spots import detect_spots
from laserkit.sim.lasers import Beam
from laserkit.sim.renderer import render
from laserkit.sim.sensor import expose
from laserkit.sim.truth import beam_hits

__all__ = ["METHODS", "DISTANCES_MM", "TILTS_DEG", "run", "markdown", "speed_markdown", "speed_only", "render_cases"]

METHODS = ("template", "hsv", "excess")
DISTANCES_MM = (600.0, 800.0, 1000.0, 1400.0, 2000.0)
TILTS_DEG = ((0.0, 0.0), (25.0, 0.0), (-15.0, 20.0))
LIGHTS = tuple(LIGHTING)
_MARGIN_PX = 12.0  # dots nearer the image border than this are left out (a template window must fit)


def _cases(quick: bool) -> list[dict[str, Any]]:
    rng = np.random.default_rng(7)
    dists = (600.0, 1000.0, 2000.0) if quick else DISTANCES_MM
    tilts = TILTS_DEG[:2] if quick else TILTS_DEG
    per = 1 if quick else 2
    out = []
    for d in dists:
        for t in tilts:
            for light in LIGHTS:
                for _ in range(per):
                    half = 0.8 * d * 240 / 587  # in view vertically, with margin (mm on the board)
                    ab = rng.uniform([-1.2 * half, -half], [1.2 * half, half])
                    red2 = bool(len(out) % 2)
                    off = rng.uniform(4.0, 9.0) * np.array([np.cos(a := rng.uniform(0, 2 * np.pi)), np.sin(a)])
                    out.append({"distance_mm": d, "tilt_deg": t, "lighting": light, "ab_mm": ab,
                                "second_red": red2, "red_offset_mm": off})
    return out


def render_cases(quick: bool = False, lighting: Sequence[str] | None = None) -> list[dict[str, Any]]:
    """Render every case (or those of the given lighting presets) once: the expected signal of both
    images, the sensor, and the truth."""
    out = []
    for c in _cases(quick):
        if lighting is not None and c["lighting"] not in lighting:
            continue
        w = TrackWorld(distance_mm=c["distance_mm"], board_tilt_deg=c["tilt_deg"], lighting=c["lighting"])
        q = np.zeros(3)
        target = w.on_board(c["ab_mm"])
        sc = w.scene(q, target)
        if c["second_red"]:
            p2 = w.on_board(c["ab_mm"] + c["red_offset_mm"])
            o = w.pointer_mm + [0.0, 120.0, 0.0]
            sc = sc.replace(lasers=(*sc.lasers, Beam(o, p2 - o, "red", w.red_power_mw, 1.0, 0.5, name="red2")))
        hits = {cam: {h.beam: h for h in beam_hits(sc, cam)} for cam in ("left", "right")}
        g = hits["left"]["green"]
        if not all(w.rig.left.in_image(hits[cam]["green"].pixel, margin_px=_MARGIN_PX)[0] and hits[cam]["green"].visible
                   for cam in ("left", "right")):
            continue
        sig = {cam: render(sc, cam).signal for cam in ("left", "right")}
        out.append({**c, "index": len(out), "world": w, "scene": sc, "signal": sig,
                    "truth_px": {cam: hits[cam]["green"].pixel for cam in ("left", "right")},
                    "truth_cam_mm": g.point_cam_mm})
    return out


def _frames(case: dict[str, Any], draw: int) -> tuple[np.ndarray, np.ndarray]:
    sensor = case["scene"].sensor
    rng = np.random.default_rng([draw, case["index"], 91])  # reproducible (str hashes are salted per process)
    return expose(case["signal"]["left"], sensor, rng), expose(case["signal"]["right"], sensor, rng)


def _accuracy(cases: list[dict[str, Any]], methods: Sequence[str], draws: int, gain: float,
              progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    det: list[dict[str, Any]] = []
    tri: list[dict[str, Any]] = []
    for i, c in enumerate(cases):
        if progress:
            progress(i, len(cases))
        for k in range(draws):
            frames = dict(zip(("left", "right"), _frames(c, k), strict=True))
            for m in methods:
                opts = DetectOptions(method=m, electrons_per_dn=gain)
                for cam, img in frames.items():
                    res = detect_spots(img, ("green",), method=m, template_radius_px=opts.template_radius_px,
                                       min_score=opts.min_score, electrons_per_dn=gain, max_spots=opts.max_candidates)
                    g = res.of_color("green")
                    best = max(g, key=lambda s: (s.confidence, s.peak)) if g else None
                    err = None if best is None else float(np.linalg.norm(best.uv - c["truth_px"][cam]))
                    det.append({"method": m, "lighting": c["lighting"], "distance_mm": c["distance_mm"],
                                "second_red": c["second_red"], "ok": err is not None and err <= 1.5,
                                "found": best is not None, "error_px": err,
                                "sigma_px": None if best is None else best.sigma_px,
                                "err_uv": None if best is None else (best.uv - c["truth_px"][cam]).tolist(),
                                "saturated": None if best is None else best.saturated})
                try:
                    loc = locate_dot(c["world"].rig, frames["left"], frames["right"], opts)
                except EstimationError as exc:
                    tri.append({"method": m, "distance_mm": c["distance_mm"], "lighting": c["lighting"], "ok": False,
                                "reason": str(exc)})
                    continue
                e = loc.point_mm - c["truth_cam_mm"]
                tri.append({"method": m, "distance_mm": c["distance_mm"], "lighting": c["lighting"], "ok": True,
                            "error_mm": float(np.linalg.norm(e)), "z_error_mm": float(e[2]),
                            "predicted_mm": float(loc.triangulation.position_std_mm[0]),
                            "predicted_z_mm": float(loc.triangulation.depth_std_mm[0]),
                            "mahalanobis2": float(e @ np.linalg.solve(loc.covariance_mm2, e))})
    return {"detections": det, "triangulations": tri}


def _rms(x: Sequence[float]) -> float:
    a = np.asarray(list(x), dtype=np.float64)
    return float(np.sqrt(np.mean(a**2))) if a.size else float("nan")


def _detection_table(det: list[dict[str, Any]], methods: Sequence[str]) -> list[dict[str, Any]]:
    rows = []
    for m in methods:
        for light in (*LIGHTS, "all"):
            r = [d for d in det if d["method"] == m and (light == "all" or d["lighting"] == light)]
            ok = [d for d in r if d["ok"]]
            rows.append({"method": m, "lighting": light, "n": len(r), "rate": len(ok) / max(len(r), 1),
                         "wrong": sum(1 for d in r if d["found"] and not d["ok"]),
                         "rms_px": _rms(d["error_px"] for d in ok), "max_px": max((d["error_px"] for d in ok),
                                                                                    default=float("nan")),
                         "predicted_px": _rms(d["sigma_px"] for d in ok)})
    return rows


def _triangulation_table(tri: list[dict[str, Any]], methods: Sequence[str]) -> list[dict[str, Any]]:
    rows = []
    dists = sorted({t["distance_mm"] for t in tri})
    for m in methods:
        for d in (*dists, "all"):
            r = [t for t in tri if t["method"] == m and (d == "all" or t["distance_mm"] == d)]
            ok = [t for t in r if t["ok"]]
            err, pred = _rms(t["error_mm"] for t in ok), _rms(t["predicted_mm"] for t in ok)
            rows.append({"method": m, "distance_mm": d, "n": len(r), "located": len(ok) / max(len(r), 1),
                         "rms_error_mm": err, "rms_predicted_mm": pred, "ratio": err / pred if pred > 0 else None,
                         "rms_z_error_mm": _rms(t["z_error_mm"] for t in ok),
                         "rms_predicted_z_mm": _rms(t["predicted_z_mm"] for t in ok),
                         "mean_mahalanobis2": float(np.mean([t["mahalanobis2"] for t in ok])) if ok else None,
                         "failures": [t["reason"] for t in r if not t["ok"]][:3]})
    return rows


# ---------------------------------------------------------------------------------- speed
def _speed(cases: list[dict[str, Any]], methods: Sequence[str], repeats: int, gain: float) -> dict[str, Any]:
    import cv2

    with one_core():
        office = [c for c in cases if c["lighting"] == "office"] or cases
        pool = [c for d in sorted({c["distance_mm"] for c in office})  # office light, two pairs per distance
                for c in [c for c in office if c["distance_mm"] == d][:2]]
        pairs = [_frames(c, 99) for c in pool]
        rig = pool[0]["world"].rig

        def over_pairs(f: Callable[[np.ndarray, np.ndarray], object]) -> Callable[[], None]:
            def g() -> None:
                for a, b in pairs:
                    f(a, b)
            return g

        n = len(pairs)
        copy_s = cpu_median(over_pairs(lambda a, b: (a.copy(), b.copy())), repeats, inner=20) / n
        hsv_s = cpu_median(over_pairs(lambda a, b: (cv2.cvtColor(a, cv2.COLOR_RGB2HSV),
                                                     cv2.cvtColor(b, cv2.COLOR_RGB2HSV))), repeats, inner=5) / n
        rows = []
        for m in methods:
            for band in (True, False):
                opts = DetectOptions(method=m, electrons_per_dn=gain, epipolar_search=band)

                def loc(a: np.ndarray, b: np.ndarray, opts: DetectOptions = opts) -> None:
                    try:
                        locate_dot(rig, a, b, opts)
                    except EstimationError:
                        pass

                t = cpu_median(over_pairs(loc), repeats) / n
                left = cpu_median(over_pairs(lambda a, b, opts=opts: opts.detect(a)), repeats) / n
                rows.append({"method": m, "epipolar_search": band, "pair_ms": 1e3 * t, "pairs_per_s": 1.0 / t,
                             "left_detect_ms": 1e3 * left, "rest_ms": 1e3 * max(t - left, 0.0),
                             "ratio_to_copy": t / copy_s})
        return {"frame": [480, 640], "pairs": n, "copy_pair_ms": 1e3 * copy_s, "hsv_pair_ms": 1e3 * hsv_s,
                "methods": rows}


# ---------------------------------------------------------------------------------- run
def speed_only(methods: Sequence[str] = METHODS, repeats: int = 15) -> dict[str, Any]:
    """Only the speed table (renders the office-light cases it uses): to measure again when the
    machine is quiet."""
    cases = render_cases(False, lighting=("office",))
    sensor = cases[0]["scene"].sensor
    return {"speed": _speed(cases, methods, repeats, sensor.full_well_e / sensor.max_dn),
            "load_avg": list(os.getloadavg()) if hasattr(os, "getloadavg") else None}


def run(*, quick: bool = False, methods: Sequence[str] = METHODS, draws: int | None = None,
        speed_repeats: int | None = None, progress: Callable[[int, int], None] | None = None) -> dict[str, Any]:
    """Detection, 3D accuracy and speed; a JSON-ready dict (see :func:`markdown`).

    Parameters
    ----------
    quick : bool
        Fewer scenes, noise draws and repeats (a smoke run, about a minute).
    methods : sequence of {"template", "hsv", "excess"}
    draws : int, optional
        Noise draws per rendered pair (default 5, quick 2).
    speed_repeats : int, optional
        Timing repeats (default 15, quick 5).
    progress : callable, optional
        ``progress(done, total)`` over the rendered pairs' accuracy runs.
    """
    t_start = time.perf_counter()
    cases = render_cases(quick)
    sensor = cases[0]["scene"].sensor
    gain = sensor.full_well_e / sensor.max_dn
    acc = _accuracy(cases, methods, draws if draws is not None else (2 if quick else 5), gain, progress)
    if progress:
        progress(len(cases), len(cases))
    speed = _speed(cases, methods, speed_repeats or (5 if quick else 15), gain)
    return {
        "benchmark": "stereo",
        "command": "laserkit bench stereo" + (" --quick" if quick else ""),
        "machine": {"python": platform.python_version(), "numpy": np.__version__, "processor": platform.machine(),
                    "cpus": os.cpu_count(), "load_avg": list(os.getloadavg()) if hasattr(os, "getloadavg") else None},
        "rendered_pairs": len(cases),
        "noise_draws": draws if draws is not None else (2 if quick else 5),
        "electrons_per_dn": gain,
        "detection": _detection_table(acc["detections"], methods),
        "detection_second_red": [
            {"method": m, "second_red": sr, "rate": float(np.mean([d["ok"] for d in acc["detections"]
                                                                   if d["method"] == m and d["second_red"] == sr]))}
            for m in methods for sr in (False, True)],
        "triangulation": _triangulation_table(acc["triangulations"], methods),
        "speed": speed,
        "elapsed_s": time.perf_counter() - t_start,
    }


# ---------------------------------------------------------------------------------- output
def speed_markdown(sp: dict[str, Any]) -> str:
    out = [f"### Speed (640x480 pairs, one core, CPU time, median of repeats over {sp['pairs']} pairs)", "",
           f"Baselines per pair: copy of both frames {1e3 * sp['copy_pair_ms']:.0f} us, HSV conversion of both "
           f"{sp['hsv_pair_ms']:.2f} ms. locate = detection in both images + pairing + triangulation; the right "
           "image is searched along the epipolar curves of the left detections (band) or in full.", "",
           "| method | right image | locate ms/pair | pairs/s | left detection ms | right + triangulation ms "
           "| x copy |",
           "|---|---|---|---|---|---|---|"]
    for r in sp["methods"]:
        out.append(f"| {r['method']} | {'band' if r['epipolar_search'] else 'full'} | {r['pair_ms']:.2f} | "
                   f"{r['pairs_per_s']:.0f} | {r['left_detect_ms']:.2f} | {r['rest_ms']:.2f} | "
                   f"{r['ratio_to_copy']:.0f} |")
    return "\n".join(out)


def markdown(res: dict[str, Any]) -> str:
    """The Markdown tables of a :func:`run` result."""
    methods = list(dict.fromkeys(r["method"] for r in res["detection"]))
    dists = sorted({r["distance_mm"] for r in res["triangulation"]} - {"all"})
    out = [f"{res['rendered_pairs']} rendered pairs x {res['noise_draws']} noise draws, both images each "
           f"(board at {', '.join(str(int(d)) for d in dists)} mm, tilts, a second red dot in half of them).", ""]
    out += ["### Detection of the green dot (per image)", "",
            "Cells: detection rate (correct = the most confident green detection within 1.5 px of the truth), "
            "RMS / max centre error of correct detections, px, and the RMS predicted sigma_px; wrong = found "
            "elsewhere.", "",
            "| method | " + " | ".join(LIGHTS) + " | all |", "|---|" + "---|" * (len(LIGHTS) + 1)]
    for m in methods:
        cells = []
        for light in (*LIGHTS, "all"):
            r = next(x for x in res["detection"] if x["method"] == m and x["lighting"] == light)
            wrong = f", {r['wrong']} wrong" if r["wrong"] else ""
            cells.append(f"{100 * r['rate']:.1f}% ({r['n']}{wrong}); {r['rms_px']:.3f} / {r['max_px']:.2f} px "
                         f"(pred. {r['predicted_px']:.3f})")
        out.append(f"| {m} | " + " | ".join(cells) + " |")
    sr = {(r["method"], r["second_red"]): r["rate"] for r in res["detection_second_red"]}
    out += ["", "With / without a second red dot 4-9 mm away: " + "; ".join(
        f"{m} {100 * sr[(m, True)]:.1f}% / {100 * sr[(m, False)]:.1f}%" for m in methods), ""]
    out += ["### 3D error against the predicted standard deviation (left camera frame)", "",
            "RMS of |error| and of sqrt(trace Cov) over located pairs, their ratio, the same for depth z, and the "
            "mean squared Mahalanobis distance (3 when the covariance is right).", "",
            "| method | distance mm | located | RMS error mm | RMS predicted mm | ratio | z: RMS error / predicted mm "
            "| mean d^2 |", "|---|---|---|---|---|---|---|---|"]
    for r in res["triangulation"]:
        d = r["distance_mm"] if r["distance_mm"] == "all" else f"{r['distance_mm']:.0f}"
        md = "-" if r["mean_mahalanobis2"] is None else f"{r['mean_mahalanobis2']:.2f}"
        ratio = "-" if r["ratio"] is None else f"{r['ratio']:.2f}"
        out.append(f"| {r['method']} | {d} | {100 * r['located']:.1f}% ({r['n']}) | {r['rms_error_mm']:.3f} | "
                   f"{r['rms_predicted_mm']:.3f} | {ratio} | {r['rms_z_error_mm']:.3f} / "
                   f"{r['rms_predicted_z_mm']:.3f} | {md} |")
    out += ["", speed_markdown(res["speed"])]
    m = res["machine"]
    out += ["", f"Machine: {m['processor']}, {m['cpus']} CPUs, Python {m['python']}, numpy {m['numpy']}, "
                f"load average {m['load_avg']}; `{res['command']}`, {res['elapsed_s']:.0f} s."]
    return "\n".join(out)
