"""The published projection-marker experiments, reproduced with the renderer.

For every experiment: images rendered from the published geometry (2592x1944, f = 12 mm; beams
installed with realistic errors; noise from the rendering), spots detected, the wall and camera
2's pose estimated by ``paper`` (nominal beams, as published) and ``ml`` (calibrated beams), and
the errors compared with the published maxima and with the Cramer-Rao bound computed from the
detected spots' own predicted noise.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from scipy.spatial.transform import Rotation

from laserkit.apps.inspect import InspectSetup, inspect_scene, pose_error
from laserkit.camera import inspect_camera
from laserkit.errors import EstimationError
from laserkit.geometry import Plane, Pose
from laserkit.laser.spots import detect_spots
from laserkit.markers._batch import batch_lm
from laserkit.markers.bounds import objective_crb, subject_crb
from laserkit.markers.objective import _inflate, estimate_objective
from laserkit.markers.objective_model import Observations, _model, params_from_pose, pose_from_params
from laserkit.markers.rig import Beam, BeamRig, objective_rig, subject_rig
from laserkit.markers.simulate import perturb_rig, synthetic_spots
from laserkit.markers.subject import estimate_subject
from laserkit.markers.wall import normal_from_angles
from laserkit.sim import render

__all__ = ["run", "markdown", "PUBLISHED", "INSTALL_ERROR", "CALIBRATION_RESIDUAL"]

# Published maxima (the systems we start from).
PUBLISHED = {
    "subject_distance_pct": 2.8,
    "subject_theta_x_alone_deg": 0.5,
    "subject_theta_y_alone_deg": 6.6,
    "subject_both_theta_x_deg": 2.6,
    "subject_both_theta_y_deg": 11.7,
    "objective_x_mm": 2.5,
    "objective_y_mm": 19.0,
    "objective_z_mm": 32.0,
    "objective_theta_x_deg": 12.5,
    "objective_theta_y_deg": 4.0,
    "objective_theta_z_deg": 1.7,
}
# Beams as installed deviate from the design by this (std per axis): direction rad, origin mm.
# The published results (2.8 % at 7 m with 100 mm spacing) imply beams parallel to about
# 0.02 deg; the paper method's errors scale with this figure.
INSTALL_ERROR = (np.radians(0.02), 0.2)
# What remains after beam calibration (std per axis), assumed from laserkit rig calibrate.
CALIBRATION_RESIDUAL = (np.radians(0.002), 0.02)
# Laser pointer power: the spots stay visible at 7 m (and saturate near the camera).
POWER_MW = 0.05
# The paper method uses the design rig: its spots are found with a gate wide enough for the
# installation error (0.3 deg is 37 mm at 7 m).
PAPER_GATE_PX = 150.0
# Calibration draws evaluated on every rendered image (the images depend only on the beams
# as installed, so each draw costs an estimate, not a render).
CAL_DRAWS = 40

POSITIONS = [(-300, -35, 300), (-300, -35, 600), (-200, -35, 300), (-200, -35, 600), (200, -35, 300),
             (200, -35, 600), (300, -35, 600)]


def _rigs(seed: int) -> dict[str, Any]:
    rng = np.random.default_rng(seed)
    nominal1, nominal2 = subject_rig(), objective_rig()
    true1 = perturb_rig(nominal1, *INSTALL_ERROR, rng)
    true2 = perturb_rig(nominal2, *INSTALL_ERROR, rng)
    cal1 = [perturb_rig(true1, *CALIBRATION_RESIDUAL, rng, declare=True) for _ in range(CAL_DRAWS)]
    cal2 = [perturb_rig(true2, *CALIBRATION_RESIDUAL, rng, declare=True) for _ in range(CAL_DRAWS)]
    # The rigs as installed, declaring the calibration's uncertainty: the bound that includes it.
    b1 = BeamRig(tuple(Beam(b.name, b.color, b.origin_mm, b.direction, *CALIBRATION_RESIDUAL) for b in true1.beams),
                 "cam1")
    b2 = BeamRig(tuple(Beam(b.name, b.color, b.origin_mm, b.direction, *CALIBRATION_RESIDUAL) for b in true2.beams),
                 "cam2")
    return {"nominal1": nominal1, "nominal2": nominal2, "true1": true1, "true2": true2, "cal1": cal1, "cal2": cal2,
            "bound1": b1, "bound2": b2}


def _wall(tx_deg: float, ty_deg: float, axis_mm: float) -> Plane:
    n = normal_from_angles(np.radians(tx_deg), np.radians(ty_deg))
    return Plane(n, axis_mm * n[2])


def _subject_point(rigs: dict, plane: Plane, seed: int) -> dict[str, Any]:
    cam = inspect_camera("cam1")
    setup = InspectSetup(cam, rigs["nominal1"], plane, true_rig1=rigs["true1"], power_mw=POWER_MW, seed=seed)
    img = render(inspect_scene(setup), "cam1").image
    spots = detect_spots(img, ("red",)).spots
    row: dict[str, Any] = {"paper": [], "ml": []}
    runs = [("paper", rigs["nominal1"], PAPER_GATE_PX)] + [("ml", r, 4.0) for r in rigs["cal1"]]
    for method, rig, gate in runs:
        try:
            sv = estimate_subject(cam, rig, spots, method=method, gate_px=gate)
            row[method].append({"distance_mm": sv.distance_mm, "theta_x_deg": float(np.degrees(sv.theta_x)),
                                "theta_y_deg": float(np.degrees(sv.theta_y))})
        except EstimationError as exc:
            row[method].append({"error": str(exc)})
    sig = float(np.mean([s.sigma_px for s in spots])) if spots else 0.05
    for key, rig in (("crb_noise", rigs["true1"]), ("crb", rigs["bound1"])):
        try:
            b = subject_crb(cam, rig, plane, sig)
            row[key] = {"distance_mm": b.distance_std_mm, "theta_x_deg": float(np.degrees(b.theta_x_std_rad)),
                        "theta_y_deg": float(np.degrees(b.theta_y_std_rad)), "sigma_px": sig}
        except EstimationError as exc:
            row[key] = {"error": str(exc)}
    return row


def _objective_point(rigs: dict, plane: Plane, truth: Pose, seed: int) -> dict[str, Any]:
    cam1, cam2 = inspect_camera("cam1"), inspect_camera("cam2")
    setup = InspectSetup(cam1, rigs["nominal1"], plane, cam2, rigs["nominal2"], truth, true_rig1=rigs["true1"],
                         true_rig2=rigs["true2"], power_mw=POWER_MW, seed=seed)
    sc = inspect_scene(setup)
    img1, img2 = render(sc, "cam1").image, render(sc, "cam2").image
    s1 = detect_spots(img1, ("green", "red")).spots
    s2 = detect_spots(img2, ("green", "red")).spots
    row: dict[str, Any] = {"paper": [], "ml": [], "fused": []}
    runs = [("paper", rigs["nominal1"], rigs["nominal2"], None, None, PAPER_GATE_PX)]
    for r1, r2 in zip(rigs["cal1"], rigs["cal2"], strict=True):
        runs += [("ml", r1, r2, None, None, 4.0), ("fused", r1, r2, cam2, s2, 4.0)]
    for name, r1, r2, c2, sp2, gate in runs:
        try:
            ov = estimate_objective(cam1, r1, r2, s1, method="paper" if name == "paper" else "ml", cam2=c2,
                                    spots2=sp2, gate_px=gate)
            dpos, drot = pose_error(ov.cam1_from_cam2, truth)
            row[name].append({"position_error_mm": dpos.tolist(), "rotation_error_deg": np.degrees(drot).tolist()})
        except EstimationError as exc:
            row[name].append({"error": str(exc)})
    sig = float(np.mean([s.sigma_px for s in s1])) if s1 else 0.05
    for name, c2, r1, r2 in (("crb", None, rigs["bound1"], rigs["bound2"]),
                             ("crb_fused", cam2, rigs["bound1"], rigs["bound2"]),
                             ("crb_noise", None, rigs["true1"], rigs["true2"]),
                             ("crb_fused_noise", cam2, rigs["true1"], rigs["true2"])):
        try:
            b = objective_crb(cam1, r1, r2, plane, truth, sig, c2)
            bd = b.to_dict()  # an unobservable component is None
            row[name] = {"position_mm": bd["position_std_mm"], "rotation_deg": bd["rotation_std_deg"]}
        except EstimationError as exc:
            row[name] = {"error": str(exc)}
    row["sigma_px"] = sig
    return row


def objective_geometries(positions: list[tuple[float, float, float]], tilts: list[float]
                         ) -> list[tuple[str, Any, Plane, Pose, int]]:
    """The published objective experiments: (experiment, swept value, wall, ``cam1_from_cam2``,
    render seed) for camera 2 at each position (wall at 1800 mm), and turned by each tilt about
    each axis at (0, -35, 1500) mm (wall at 1900 mm)."""
    out: list[tuple[str, Any, Plane, Pose, int]] = []
    for k, pos in enumerate(positions):
        out.append(("objective_position", list(pos), Plane([0.0, 0.0, 1.0], 1800.0),
                    Pose.from_rt(np.eye(3), pos, "cam1", "cam2"), 100 + k))
    for axis, label in enumerate(("objective_theta_x", "objective_theta_y", "objective_theta_z")):
        for t in tilts:
            rot = np.zeros(3)
            rot[axis] = t
            truth = Pose.from_rt(Rotation.from_euler("xyz", rot, degrees=True).as_matrix(), (0.0, -35.0, 1500.0),
                                 "cam1", "cam2")
            out.append((label, t, Plane([0.0, 0.0, 1.0], 1900.0), truth, 200 + axis * 20 + int(t)))
    return out


def run(quick: bool = False, progress: Callable[[int, int], None] | None = None, seed: int = 0) -> dict[str, Any]:
    """Run all experiments; ``quick`` uses a few points of each sweep (for tests)."""
    rigs = _rigs(seed)
    dists = [1000.0, 4000.0, 7000.0] if quick else list(np.arange(1000.0, 7001.0, 500.0))
    angles = [-20.0, 0.0, 20.0] if quick else list(np.arange(-20.0, 20.1, 5.0))
    tilts = [0.0, 30.0] if quick else list(np.arange(0.0, 60.1, 5.0))
    positions = POSITIONS[:2] if quick else POSITIONS
    jobs: list[tuple[str, Any, Callable[[], dict[str, Any]]]] = []
    for d in dists:
        jobs.append(("subject_distance", d, lambda d=d: _subject_point(rigs, _wall(0, 0, d), int(d))))
    for a in angles:
        jobs.append(("subject_theta_x", a, lambda a=a: _subject_point(rigs, _wall(a, 0, 300.0), 111 + int(a))))
        jobs.append(("subject_theta_y", a, lambda a=a: _subject_point(rigs, _wall(0, a, 300.0), 131 + int(a))))
        jobs.append(("subject_both", a, lambda a=a: _subject_point(rigs, _wall(a, a, 300.0), 151 + int(a))))
    for name, x, plane, truth, seed in objective_geometries(positions, tilts):
        jobs.append((name, x, lambda p=plane, t=truth, s=seed: _objective_point(rigs, p, t, s)))
    results: dict[str, list[dict[str, Any]]] = {}
    for i, (name, x, job) in enumerate(jobs):
        row = job()
        row["x"] = x
        results.setdefault(name, []).append(row)
        if progress:
            progress(i + 1, len(jobs))
    oracle = tilt_oracle(rigs, 10 if quick else 60)
    return {"experiments": results, "summary": _summary(results), "quick": quick, "tilt_oracle": oracle,
            "install_error": {"direction_deg": float(np.degrees(INSTALL_ERROR[0])), "origin_mm": INSTALL_ERROR[1]},
            "calibration_residual": {"direction_deg": float(np.degrees(CALIBRATION_RESIDUAL[0])),
                                     "origin_mm": CALIBRATION_RESIDUAL[1]}}


def tilt_oracle(rigs: dict[str, Any], draws: int, seed: int = 5, sigma_px: float = 0.005) -> list[dict[str, Any]]:
    """Camera 1 alone, camera 2 parallel to the wall and turned about z (the theta_z sweep):
    is the excess over the bound in theta_z the tilts' doing? Perfect synthetic spots (no
    detector), one calibration draw each; the same observations refitted with camera 2's tilt
    (rotation about camera 1's x and y) held at the truth, everything else free.

    Returns, per angle, the RMS rotation errors (deg) of the free and the tilt-known fit and
    the bound.
    """
    cam1 = inspect_camera("cam1")
    rng = np.random.default_rng(seed)
    plane = Plane([0.0, 0.0, 1.0], 1900.0)
    rows = []
    for t_deg in (0.0, 40.0):
        truth = Pose.from_rt(Rotation.from_euler("z", t_deg, degrees=True).as_matrix(), (0.0, -35.0, 1500.0),
                             "cam1", "cam2")
        free_err, known_err, failed = [], [], 0
        for _ in range(draws):
            s1, _ = synthetic_spots(cam1, rigs["true1"], plane, sigma_px, rng, rigs["true2"], truth)
            r1 = perturb_rig(rigs["true1"], *CALIBRATION_RESIDUAL, rng, declare=True)
            r2 = perturb_rig(rigs["true2"], *CALIBRATION_RESIDUAL, rng, declare=True)
            try:
                ov = estimate_objective(cam1, r1, r2, s1)
            except EstimationError:
                failed += 1
                continue
            free_err.append(np.degrees(pose_error(ov.cam1_from_cam2, truth)[1]))
            groups = []
            for rig in (r1, r2):
                sp = [s for s in ov.spots if s.camera == "cam1" and s.beam in rig.names]
                groups.append((np.array([rig.names.index(s.beam) for s in sp]), np.array([[s.u, s.v] for s in sp]),
                               np.array([s.sigma_px for s in sp])))
            obs = Observations(groups[0], groups[1])
            obs = _inflate(obs, obs, ov.params, cam1, r1, r2, None)
            x0 = params_from_pose(ov.plane, truth)
            x0[6:9] = ov.params[6:9]
            free = np.ones(9, bool)
            free[3:6] = False  # the rotation at the truth: its z part is then refitted below
            x1 = batch_lm(_model(cam1, r1, r2, obs), x0[None], free=free, max_iter=100, lam0=1e-6).x[0]
            free[5] = True
            x2 = batch_lm(_model(cam1, r1, r2, obs), x1[None], free=free, max_iter=100, tol=1e-10, atol=1e-5,
                          lam0=1e-6).x[0]
            known_err.append(np.degrees(pose_error(pose_from_params(x2), truth)[1]))
        b = objective_crb(cam1, rigs["bound1"], rigs["bound2"], plane, truth, sigma_px)
        rms = lambda e: np.sqrt(np.mean(np.square(e), axis=0)).tolist() if e else None  # noqa: E731
        rows.append({"theta_z_deg": t_deg, "runs": len(free_err), "failed": failed, "sigma_px": sigma_px,
                     "free_rms_deg": rms(free_err), "tilt_known_rms_deg": rms(known_err),
                     "bound_deg": np.degrees(b.rotation_std_rad).tolist()})
    return rows


def _stats(values: list[float | None]) -> dict[str, Any]:
    v = np.array([x for x in values if x is not None and np.isfinite(x)], float)
    failed = sum(1 for x in values if x is None)
    if v.size == 0:
        return {"max": None, "rms": None, "n": 0, "failed": failed}
    return {"max": float(np.abs(v).max()), "rms": float(np.sqrt(np.mean(v**2))), "n": int(v.size), "failed": failed}


def _summary(results: dict[str, list[dict[str, Any]]]) -> list[dict[str, Any]]:
    rows = []

    def subj(exp: str, key: str, truth: Callable[[Any], float], published: float | None, unit: str,
             pct: bool = False) -> None:
        pts = results.get(exp, [])
        if not pts:
            return
        out: dict[str, Any] = {"experiment": exp, "quantity": key + ("_pct" if pct else ""),
                               "unit": "%" if pct else unit, "published_max": published}
        for m in ("paper", "ml"):
            errs = []
            for p in pts:
                for est in p[m]:
                    if "error" in est:
                        errs.append(None)
                        continue
                    e = est[key] - truth(p["x"])
                    errs.append(100.0 * e / truth(p["x"]) if pct else e)
            out[m] = _stats(errs)
        for ck in ("crb", "crb_noise"):
            vals = [p[ck][key] / (truth(p["x"]) / 100.0) if pct else p[ck][key] for p in pts if "error" not in p[ck]]
            out[ck + "_rms"] = float(np.sqrt(np.mean(np.square(vals)))) if vals else None
        rows.append(out)

    subj("subject_distance", "distance_mm", lambda x: float(x), PUBLISHED["subject_distance_pct"], "mm", pct=True)
    subj("subject_distance", "distance_mm", lambda x: float(x), None, "mm")
    subj("subject_theta_x", "theta_x_deg", lambda x: float(x), PUBLISHED["subject_theta_x_alone_deg"], "deg")
    subj("subject_theta_y", "theta_y_deg", lambda x: float(x), PUBLISHED["subject_theta_y_alone_deg"], "deg")
    subj("subject_both", "theta_x_deg", lambda x: float(x), PUBLISHED["subject_both_theta_x_deg"], "deg")
    subj("subject_both", "theta_y_deg", lambda x: float(x), PUBLISHED["subject_both_theta_y_deg"], "deg")

    def obj(exp: str, comp: int, kind: str, published: float | None) -> None:
        pts = results.get(exp, [])
        if not pts:
            return
        key = "position_error_mm" if kind == "position" else "rotation_error_deg"
        ckey = "position_mm" if kind == "position" else "rotation_deg"
        out: dict[str, Any] = {"experiment": exp, "quantity": f"{kind}_{'xyz'[comp]}",
                               "unit": "mm" if kind == "position" else "deg", "published_max": published}
        for m in ("paper", "ml", "fused"):
            out[m] = _stats([None if "error" in est else est[key][comp] for p in pts for est in p[m]])
        for c in ("crb", "crb_fused", "crb_noise", "crb_fused_noise"):
            vals = [None if "error" in p[c] else p[c][ckey][comp] for p in pts]
            fin = [v for v in vals if v is not None and np.isfinite(v)]
            out[c + "_rms"] = float(np.sqrt(np.mean(np.square(fin)))) if len(fin) == len(vals) and fin else None
        rows.append(out)

    for c, key in enumerate(("objective_x_mm", "objective_y_mm", "objective_z_mm")):
        obj("objective_position", c, "position", PUBLISHED[key])
    for c, (exp, key) in enumerate((("objective_theta_x", "objective_theta_x_deg"),
                                    ("objective_theta_y", "objective_theta_y_deg"),
                                    ("objective_theta_z", "objective_theta_z_deg"))):
        obj(exp, c, "rotation", PUBLISHED[key])
    return rows


def _f(v: Any, nd: int = 3) -> str:
    if v is None:
        return "-"
    return f"{v:.{nd}g}"


def markdown(result: dict[str, Any]) -> str:
    """The summary as a Markdown table."""
    lines = ["| experiment | quantity | published max | paper max / RMS | ml max / RMS | fused max / RMS | "
             "bound RMS, alone / fused | noise-only CRB RMS, alone / fused | published / best max |",
             "|---|---|---|---|---|---|---|---|---|"]
    for r in result["summary"]:
        def cell(m: str, r: dict[str, Any] = r) -> str:
            s = r.get(m)
            if not s:
                return "n/a"
            fail = f" ({s['failed']} failed)" if s["failed"] else ""
            return f"{_f(s['max'])} / {_f(s['rms'])}{fail}"

        crb = f"{_f(r.get('crb_rms'))}" + (f" / {_f(r.get('crb_fused_rms'))}" if "crb_fused_rms" in r else "")
        crbn = f"{_f(r.get('crb_noise_rms'))}" + (f" / {_f(r.get('crb_fused_noise_rms'))}"
                                                  if "crb_fused_noise_rms" in r else "")
        best = r.get("fused", r.get("ml"))
        ratio = (r["published_max"] / best["max"] if r["published_max"] and best and best["max"] else None)
        lines.append(f"| {r['experiment']} | {r['quantity']} ({r['unit']}) | {_f(r['published_max'])} | "
                     f"{cell('paper')} | {cell('ml')} | {cell('fused') if 'fused' in r else 'n/a'} | {crb} | "
                     f"{crbn} | {_f(ratio)} |")
    if result.get("tilt_oracle"):
        lines += ["", "Camera 1 alone, camera 2 parallel to the wall (perfect synthetic spots, one calibration draw "
                  "each): RMS rotation error about z, deg", "",
                  "| theta_z | runs (failed) | tilt fitted (ml) | tilt held at the truth | bound |",
                  "|---|---|---|---|---|"]
        for o in result["tilt_oracle"]:
            f_, k_, b_ = (o["free_rms_deg"] or [None] * 3), (o["tilt_known_rms_deg"] or [None] * 3), o["bound_deg"]
            lines.append(f"| {o['theta_z_deg']:g} deg | {o['runs']} ({o['failed']}) | {_f(f_[2])} | {_f(k_[2])} | "
                         f"{_f(b_[2])} |")
    return "\n".join(lines)


def plot(result: dict[str, Any], out_dir: str) -> list[str]:
    """The published experiments' plots: errors vs distance and vs angle, paper vs ml (and
    fused), with the bound (noise and calibration) as a band. Returns the PNG paths."""
    import os

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    os.makedirs(out_dir, exist_ok=True)
    ex = result["experiments"]
    files = []

    def save(fig: Any, name: str) -> None:
        fig.tight_layout()
        files.append(os.path.join(out_dir, name))
        fig.savefig(files[-1], dpi=110)
        plt.close(fig)

    def est_values(pts: list, method: str, fn: Callable[[dict, Any], float]) -> tuple[list, list]:
        xs, ys = [], []
        for p in pts:
            for e in p[method]:
                if "error" not in e:
                    xs.append(p["x"])
                    ys.append(fn(e, p["x"]))
        return xs, ys

    # Subject view: distance error vs distance.
    pts = ex.get("subject_distance", [])
    if pts:
        fig, ax = plt.subplots(figsize=(6.5, 4))
        for m, style in (("paper", "s"), ("ml", "o")):
            xs, ys = est_values(pts, m, lambda e, x: abs(e["distance_mm"] - x))
            ax.semilogy(xs, np.maximum(ys, 1e-3), style, alpha=0.7, label=m)
        d = [p["x"] for p in pts]
        ax.semilogy(d, [p["crb"].get("distance_mm", np.nan) for p in pts], "k-", label="bound (1 sigma)")
        ax.semilogy(d, [PUBLISHED["subject_distance_pct"] / 100 * x for x in d], "r--", label="published max (2.8 %)")
        ax.set_xlabel("wall distance (mm)")
        ax.set_ylabel("|distance error| (mm)")
        ax.set_title("Subject view: distance error vs distance")
        ax.legend()
        save(fig, "markers_subject_distance.png")
    # Subject view: angle errors vs angle at 300 mm.
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.8), sharey=True)
    for ax, (exp, key, pub) in zip(axes, (("subject_theta_x", "theta_x_deg", "subject_theta_x_alone_deg"),
                                          ("subject_theta_y", "theta_y_deg", "subject_theta_y_alone_deg"),
                                          ("subject_both", "theta_y_deg", "subject_both_theta_y_deg")), strict=True):
        pts = ex.get(exp, [])
        for m, style in (("paper", "s"), ("ml", "o")):
            xs, ys = est_values(pts, m, lambda e, x, key=key: abs(e[key] - x))
            ax.semilogy(xs, np.maximum(ys, 1e-5), style, alpha=0.7, label=m)
        if pts:
            ax.semilogy([p["x"] for p in pts], [p["crb"].get(key, np.nan) for p in pts], "k-", label="bound (1 sigma)")
        ax.axhline(PUBLISHED[pub], color="r", ls="--", label="published max")
        ax.set_title(f"{exp.replace('subject_', '')}: {key}")
        ax.set_xlabel("angle (deg)")
    axes[0].set_ylabel("|angle error| (deg)")
    axes[0].legend(fontsize=8)
    fig.suptitle("Subject view at 300 mm")
    save(fig, "markers_subject_angles.png")
    # Objective view: posture sweeps.
    fig, axes = plt.subplots(1, 3, figsize=(12, 3.8), sharey=True)
    for comp, (ax, exp) in enumerate(zip(axes, ("objective_theta_x", "objective_theta_y", "objective_theta_z"),
                                         strict=True)):
        pts = ex.get(exp, [])
        for m, style in (("paper", "s"), ("ml", "o"), ("fused", "^")):
            xs, ys = est_values(pts, m, lambda e, x, c=comp: abs(e["rotation_error_deg"][c]))
            ax.semilogy(xs, np.maximum(ys, 1e-5), style, alpha=0.7, label=m)
        for ck, ls, lab in (("crb", "k:", "bound, camera 1 alone (1 sigma)"), ("crb_fused", "k-", "bound, fused")):
            bound = [(p["x"], p[ck]["rotation_deg"][comp]) for p in pts
                     if "error" not in p[ck] and p[ck]["rotation_deg"][comp] is not None]
            if bound:
                ax.semilogy(*zip(*bound, strict=True), ls, label=lab)
        ax.axhline(PUBLISHED[exp + "_deg"], color="r", ls="--", label="published max")
        ax.set_title(exp.replace("objective_", "camera 2 "))
        ax.set_xlabel("angle (deg)")
    axes[0].set_ylabel("|rotation error| (deg)")
    axes[0].legend(fontsize=8)
    fig.suptitle("Objective view: posture, wall at 1900 mm")
    save(fig, "markers_objective_posture.png")
    return files
