"""``laserkit render SCENE.yaml -o DIR``: images and ground truth from a scene description."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from laserkit.cli._common import add_json_flag, emit


def register(sub: argparse._SubParsersAction) -> None:
    p = sub.add_parser("render", help="render a scene description to images and ground truth",
                       description="Render every camera of a scene YAML (see laserkit.sim.scene) to PNG images "
                                   "and write the exact ground truth (beam hits, sheet lines, board corners) as JSON.")
    p.add_argument("scene", help="scene YAML file")
    p.add_argument("-o", "--out", required=True, help="output folder")
    p.add_argument("--seed", type=int, default=None, help="noise seed (default: the scene's)")
    p.add_argument("--camera", action="append", default=None, help="render only this camera (repeatable)")
    add_json_flag(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import time

    from laserkit._fileio import atomic_write_text
    from laserkit.cli._common import to_jsonable
    from laserkit.images import write_image
    from laserkit.sim import load_scene, render
    from laserkit.sim.truth import scene_truth

    scene = load_scene(args.scene)
    names = args.camera or [c.name for c in scene.cameras]
    for n in names:
        scene.camera(n)  # validates the name
    out = Path(args.out)
    images, truth, times = {}, {}, {}
    for n in names:
        t0 = time.perf_counter()
        r = render(scene, n, seed=args.seed)
        times[n] = time.perf_counter() - t0
        images[n] = str(write_image(out / f"{n}.png", r.image))
        truth[n] = scene_truth(scene, n)
    truth_path = out / "truth.json"
    atomic_write_text(truth_path, json.dumps(to_jsonable({"scene": str(args.scene), "cameras": truth}), indent=1))
    result = {"images": images, "truth": str(truth_path), "render_s": times}
    emit(args, result, lambda r: "\n".join([f"{k}: {v} ({r['render_s'][k]:.2f} s)" for k, v in r["images"].items()]
                                           + [f"ground truth: {r['truth']}"]))
    return 0
