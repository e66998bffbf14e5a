"""Conveyor scans: piece accuracy per method against the rendered truth, and speed.

Run ``laserkit bench scan`` (``--quick`` for a smaller run, ``--json`` for one JSON object);
``run(...) -> dict`` and ``markdown(result)`` are the importable entry points; rendered scans
are cached in the temporary folder between runs.

Accuracy: ``--scans`` rendered scans (:mod:`laserkit.sim.conveyor`): the 640x480 mono camera with
the 4 mm lens at the working distance of the published rule for 120 mm pieces (182.6 mm), 20 deg
triangulation angle, a belt step equal to the pixel footprint (0.256 mm), 6 cork-like slabs per
scan (Noise texture; sizes 20-120 mm, heights 5-40 mm, random positions and orientations, 2 of
them touching another), shot and read noise. Both chains (:mod:`laserkit.scan.pieces`) measure
the same scans; a measured piece matches a true one when its centre lies inside the true
footprint (missed, split, merged, spurious counted), and errors are taken over one-to-one
matches: centre (x, y distance), size (the larger of the length and width errors), orientation
(modulo 180 deg), height. A third row applies the published measurement to the better chain's
segmentation, to separate measurement from segmentation.

Speed: CPU time (``time.process_time``, median of repeats, one core, OpenCV on one thread) of a
whole 1000-frame scan from decoded frames to pieces (:func:`laserkit.scan.pipeline.scan_pieces`,
with the rig's tables built beforehand, as the cell does once at start-up), its stages, the
stripe extraction alone, and baselines: a copy of the frames (memory bandwidth) and
``laser.stripes.extract_stripe_batch`` (the general extractor). PNG decoding is timed apart.

Geometry: for triangulation angles 10-40 deg, the height resolution (mm of height per pixel of
stripe shift at the belt) and the occlusion shadow beyond a 40 mm piece's leading face.
"""

from __future__ import annotations

import json
import os
import platform
import tempfile
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from laserkit.apps.scan_demo import compare_pieces
from laserkit.bench._timing import cpu_median, one_core
from laserkit.scan.pieces import measure_pieces
from laserkit.scan.pipeline import ScanSetup, scan_pieces
from laserkit.scan.profiles import extract_profiles
from laserkit.scan.simulate import default_step_mm, scan_travel_mm
from laserkit.sim.conveyor import ConveyorRig, random_pieces, render_scan_frames

__all__ = ["run", "format_markdown", "markdown", "render_cached", "figures", "METHOD_ROWS"]

#: Rows of the accuracy table: the two chains, and the published measurement (gravity centre,
#: Canny, Hough) applied to the better chain's segmentation.
METHOD_ROWS = ("better", "paper", "paper_measure")




def render_cached(seed: int, n_pieces: int, touching: int, cache: Path, rig: ConveyorRig, n_frames: int | None = None
                  ) -> tuple[np.ndarray, np.ndarray, list[dict[str, Any]]]:
    """Frames, travel and truth of one scan, rendered once into ``cache``."""
    f = cache / f"scan_s{seed}_n{n_pieces}_t{touching}_f{n_frames}_wd{rig.working_distance_mm:.1f}" \
                f"_a{rig.triangulation_deg:g}_{rig.camera.width}.npz"
    if f.is_file():
        d = np.load(f, allow_pickle=False)
        truth = json.loads(str(d["truth"]))
        return d["frames"], d["travel"], truth
    pieces = random_pieces(seed, n_pieces, touching=touching)
    step = default_step_mm(rig)
    travel = scan_travel_mm(pieces, step) if n_frames is None else np.arange(n_frames) * step
    frames = render_scan_frames(rig, pieces, travel, seed=seed)
    truth = [p.truth() for p in pieces]
    cache.mkdir(parents=True, exist_ok=True)
    np.savez_compressed(f, frames=frames, travel=travel, truth=json.dumps(truth))
    return frames, travel, truth


def _accuracy(rig: ConveyorRig, seeds: Sequence[int], n_pieces: int, touching: int, cache: Path) -> dict[str, Any]:
    setup = ScanSetup(rig.camera, rig.sheet_plane_cam, rig.camera_from_belt)
    out: dict[str, Any] = {"scans": []}
    for seed in seeds:
        frames, travel, truth = render_cached(seed, n_pieces, touching, cache, rig)
        row: dict[str, Any] = {"seed": seed, "frames": int(frames.shape[0]), "pieces": len(truth)}
        for method in ("better", "paper"):
            res = scan_pieces(frames, travel, rig.camera, rig.sheet_plane_cam, rig.camera_from_belt, method=method,
                              setup=setup)
            row[method] = compare_pieces(list(res.pieces), truth)
            if method == "better":
                # The published measurement on the better segmentation: the chains' measurement alone.
                row["paper_measure"] = compare_pieces(measure_pieces(res.heightmap, res.labels, "paper"), truth)
        out["scans"].append(row)
    for method in METHOD_ROWS:
        errs = [e for s in out["scans"] for e in s[method]["errors"]]
        agg: dict[str, Any] = {k: int(sum(s[method][k] for s in out["scans"]))
                               for k in ("truth", "measured", "missed", "split", "merged", "spurious")}
        for key in ("center_mm", "size_mm", "orientation_deg", "height_mm"):
            v = np.array([e[key] for e in errs])
            agg[f"max_{key}"] = float(v.max()) if v.size else float("nan")
            agg[f"rms_{key}"] = float(np.sqrt(np.mean(v**2))) if v.size else float("nan")
        agg["matched"] = len(errs)
        out[method] = agg
    return out


#: Variants of the better chain for the ablation table: (label, scan_pieces keyword arguments).
ABLATION = (
    ("default (fast profiles, partial-point cut 0.75)", {}),
    ("no partial-point cut", {"min_relative_peak": 0.0}),
    ("partial-point cut 0.5", {"min_relative_peak": 0.5}),
    ("partial-point cut 0.9", {"min_relative_peak": 0.9}),
    ("general stripe extractor (laser.stripes)", {"profile_method": "stripes"}),
)


def _ablation(rig: ConveyorRig, seeds: Sequence[int], n_pieces: int, touching: int, cache: Path
              ) -> list[dict[str, Any]]:
    setup = ScanSetup(rig.camera, rig.sheet_plane_cam, rig.camera_from_belt)
    scans = [render_cached(seed, n_pieces, touching, cache, rig) for seed in seeds]
    out = []
    for label, kw in ABLATION:
        errs, lost = [], 0
        for frames, travel, truth in scans:
            res = scan_pieces(frames, travel, rig.camera, rig.sheet_plane_cam, rig.camera_from_belt, setup=setup,
                              **kw)
            c = compare_pieces(list(res.pieces), truth)
            errs += c["errors"]
            lost += c["missed"] + c["split"] + c["merged"]
        row: dict[str, Any] = {"variant": label, "not_one_to_one": lost}
        for key in ("center_mm", "size_mm", "orientation_deg", "height_mm"):
            v = np.array([e[key] for e in errs])
            row[f"max_{key}"] = float(v.max()) if v.size else float("nan")
            row[f"rms_{key}"] = float(np.sqrt(np.mean(v**2))) if v.size else float("nan")
        out.append(row)
    return out


def _speed(rig: ConveyorRig, cache: Path, repeats: int, n_frames: int) -> dict[str, Any]:
    import cv2

    from laserkit.laser.stripes import extract_stripe_batch

    frames, travel, _ = render_cached(100, 6, 2, cache, rig, n_frames=n_frames)
    with one_core():
        t0 = time.process_time()
        setup = ScanSetup(rig.camera, rig.sheet_plane_cam, rig.camera_from_belt)
        setup_s = time.process_time() - t0
        args = (frames, travel, rig.camera, rig.sheet_plane_cam, rig.camera_from_belt)
        whole = cpu_median(lambda: scan_pieces(*args, setup=setup), repeats)
        res = scan_pieces(*args, setup=setup)
        stages = {k: v for k, v in res.timings_s.items() if k not in ("total", "setup")}
        profiles = cpu_median(lambda: extract_profiles(frames, rows=setup.rows), repeats)
        full_rows = cpu_median(lambda: extract_profiles(frames), max(1, repeats // 2))
        copy = cpu_median(lambda: frames.copy(), repeats)
        sub = frames[:50]
        general = cpu_median(lambda: extract_stripe_batch(sub), max(1, repeats // 2)) / sub.shape[0]
        pngs = [cv2.imencode(".png", f)[1] for f in frames[:100]]
        decode = cpu_median(lambda: [cv2.imdecode(b, cv2.IMREAD_UNCHANGED) for b in pngs], max(1, repeats // 2))
        F = frames.shape[0]
        return {"frames": F, "frame": list(frames.shape[1:]), "rows_read": list(setup.rows),
                "setup_s": setup_s, "scan_s": whole, "scan_ms_per_frame": 1e3 * whole / F,
                "stages_s": stages, "profiles_s": profiles, "profiles_full_frame_s": full_rows, "copy_s": copy,
                "extract_stripe_batch_ms_per_frame": 1e3 * general,
                "extract_stripe_batch_1000_frames_s": general * 1000,
                "png_decode_ms_per_frame": 1e3 * decode / len(pngs), "points": len(res.cloud),
                "pieces": len(res.pieces)}


def _geometry(angles: Sequence[float] = (10, 15, 20, 25, 30, 40)) -> list[dict[str, Any]]:
    out = []
    for a in angles:
        rig = ConveyorRig.design(120.0, triangulation_deg=float(a))
        s = ScanSetup(rig.camera, rig.sheet_plane_cam, rig.camera_from_belt, z_range_mm=(-5.0, 45.0))
        z = s.lut.lut[:, rig.camera.width // 2, 2]
        dz = np.abs(np.diff(z))
        k = int(np.nanargmin(np.abs(z)))
        out.append({"triangulation_deg": float(a), "height_per_px_mm": float(dz[min(k, dz.size - 1)]),
                    "height_per_0.02px_mm": float(0.02 * dz[min(k, dz.size - 1)]),
                    "shadow_40mm_mm": float(40.0 * np.tan(np.radians(a))),
                    "rows_for_0_40mm": int(s.rows[1] - s.rows[0])})
    return out


def figures(out_dir: str | os.PathLike[str], cache: str | os.PathLike[str] | None = None, seed: int = 0
            ) -> list[str]:
    """The figures of docs/scan.md from scan ``seed``: height map with both chains' outlines
    (truth dashed) and the point cloud."""
    from laserkit.scan.figures import cloud_figure_png, heightmap_figure_png, save_figure

    rig = ConveyorRig.design(120.0)
    c = Path(cache) if cache else Path(tempfile.gettempdir()) / "laserkit-bench-scan"
    frames, travel, truth = render_cached(seed, 6, 2, c, rig)
    out = Path(out_dir)
    files = []
    for method in ("better", "paper"):
        res = scan_pieces(frames, travel, rig.camera, rig.sheet_plane_cam, rig.camera_from_belt, method=method)
        files.append(str(save_figure(heightmap_figure_png(res, truth=truth), out / f"scan_heightmap_{method}.png")))
        if method == "better":
            files.append(str(save_figure(cloud_figure_png(res), out / "scan_cloud.png")))
    files.append(str(out / "scan_frame.png"))
    from laserkit.images import write_image

    k = int(np.argmax([np.count_nonzero(f > 60) for f in frames[::10]])) * 10
    write_image(out / "scan_frame.png", frames[k])
    return files


def run(*, quick: bool = False, scans: int | None = None, cache: str | os.PathLike[str] | None = None,
        repeats: int | None = None) -> dict[str, Any]:
    """Accuracy over rendered scans (both methods), speed of a 1000-frame scan, geometry table."""
    rig = ConveyorRig.design(120.0)
    c = Path(cache) if cache else Path(tempfile.gettempdir()) / "laserkit-bench-scan"
    n = scans if scans is not None else (1 if quick else 4)
    acc = _accuracy(rig, list(range(n)), 6, 2, c)
    abl = _ablation(rig, list(range(n)), 6, 2, c)
    spd = _speed(rig, c, repeats or (3 if quick else 7), 200 if quick else 1000)
    return {
        "rig": {"camera": f"{rig.camera.width}x{rig.camera.height}", "working_distance_mm": rig.working_distance_mm,
                "triangulation_deg": rig.triangulation_deg, "footprint_mm": rig.footprint_mm(),
                "step_mm": default_step_mm(rig)},
        "accuracy": acc, "ablation": abl, "speed": spd, "geometry": _geometry(),
        "machine": {"python": platform.python_version(), "machine": platform.machine(), "cpus": os.cpu_count(),
                    "numpy": np.__version__},
    }


def format_markdown(r: dict[str, Any]) -> str:
    rig, acc, spd = r["rig"], r["accuracy"], r["speed"]
    lines = [f"Rig: {rig['camera']} mono camera, 4 mm lens, working distance {rig['working_distance_mm']:.1f} mm, "
             f"triangulation {rig['triangulation_deg']:g} deg, footprint {rig['footprint_mm']:.3f} mm, "
             f"step {rig['step_mm']:.4f} mm.", "",
             "### Accuracy per method (max / RMS over one-to-one matched pieces)", "",
             "| method | pieces | found 1:1 | missed | split | merged | spurious | centre mm | size mm | "
             "orientation deg | height mm |", "|---|---|---|---|---|---|---|---|---|---|---|"]
    for m in METHOD_ROWS:
        a = acc[m]
        lines.append(f"| {m} | {a['truth']} | {a['matched']} | {a['missed']} | {a['split']} | {a['merged']} | "
                     f"{a['spurious']} | {a['max_center_mm']:.3f} / {a['rms_center_mm']:.3f} | "
                     f"{a['max_size_mm']:.3f} / {a['rms_size_mm']:.3f} | {a['max_orientation_deg']:.3f} / "
                     f"{a['rms_orientation_deg']:.3f} | {a['max_height_mm']:.3f} / {a['rms_height_mm']:.3f} |")
    lines += ["", "Per scan (max errors, better | paper):", "",
              "| seed | frames | pieces | centre mm | size mm | orientation deg | found (paper) |",
              "|---|---|---|---|---|---|---|"]
    for s in acc["scans"]:
        b, p = s["better"], s["paper"]
        lines.append(f"| {s['seed']} | {s['frames']} | {s['pieces']} | {b['max_center_mm']:.3f} \\| "
                     f"{p['max_center_mm']:.3f} | {b['max_size_mm']:.3f} \\| {p['max_size_mm']:.3f} | "
                     f"{b['max_orientation_deg']:.3f} \\| {p['max_orientation_deg']:.3f} | "
                     f"{len(b['errors'])} ({len(p['errors'])}) |")
    lines += ["", "### Better chain variants (all scans; max / RMS)", "",
              "| variant | not 1:1 | centre mm | size mm | orientation deg | height mm |", "|---|---|---|---|---|---|"]
    for a in r.get("ablation", []):
        cells = [f"{a['max_' + k]:.3f} / {a['rms_' + k]:.3f}" for k in ("center_mm", "size_mm", "orientation_deg",
                                                                          "height_mm")]
        lines.append(f"| {a['variant']} | {a['not_one_to_one']} | " + " | ".join(cells) + " |")
    st = spd["stages_s"]
    lines += ["", f"### Speed ({spd['frames']} frames of {spd['frame'][1]}x{spd['frame'][0]}, CPU time, one core)",
              "", "| what | s | ms/frame |", "|---|---|---|",
              f"| whole scan, decoded frames -> pieces | {spd['scan_s']:.3f} | {spd['scan_ms_per_frame']:.3f} |"]
    for k, v in st.items():
        lines.append(f"| - stage {k} | {v:.3f} | {1e3 * v / spd['frames']:.3f} |")
    F = spd["frames"]
    lines += [f"| stripe profiles alone (rows {spd['rows_read'][0]}-{spd['rows_read'][1]}) | {spd['profiles_s']:.3f} | "
              f"{1e3 * spd['profiles_s'] / F:.3f} |",
              f"| stripe profiles, all 480 rows | {spd['profiles_full_frame_s']:.3f} | "
              f"{1e3 * spd['profiles_full_frame_s'] / F:.3f} |",
              f"| baseline: copy of the frames | {spd['copy_s']:.3f} | {1e3 * spd['copy_s'] / F:.3f} |",
              f"| baseline: laser.stripes.extract_stripe_batch | {spd['extract_stripe_batch_1000_frames_s']:.3f} "
              f"(1000 frames) | {spd['extract_stripe_batch_ms_per_frame']:.3f} |",
              f"| rig tables (once per calibration) | {spd['setup_s']:.3f} | |",
              f"| PNG decoding (apart) | | {spd['png_decode_ms_per_frame']:.3f} |",
              "", "### Triangulation angle", "",
              "| angle deg | height per px of stripe shift mm | per 0.02 px mm | shadow beyond a 40 mm face mm | "
              "rows for 0-40 mm |", "|---|---|---|---|---|"]
    for g in r["geometry"]:
        lines.append(f"| {g['triangulation_deg']:g} | {g['height_per_px_mm']:.3f} | {g['height_per_0.02px_mm']:.4f} | "
                     f"{g['shadow_40mm_mm']:.1f} | {g['rows_for_0_40mm']} |")
    m = r["machine"]
    lines += ["", f"Machine: {m['machine']}, {m['cpus']} CPUs, Python {m['python']}, numpy {m['numpy']}."]
    return "\n".join(lines)


markdown = format_markdown
