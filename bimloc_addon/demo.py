"""``demo``: the whole pipeline on the built-in synthetic scene, ending with a table of what it measured.

Each step is a function ``step(ctx) -> dict`` of figures (name -> value); steps run in order, and a step
that raises stops the demo with its error. ``ctx`` carries the output folder, the Blender layer's tools
(``ctx["blender"]``, from the front door) and what earlier steps made.
"""

from __future__ import annotations

import time
from pathlib import Path

# reads back what it wrote: no command-wide output transaction (cli.run_command)
OUTPUT_TRANSACTION = False


def add_arguments(p):
    p.add_argument("--out", default="out/demo", help="output folder (default: out/demo)")
    p.add_argument("--seed", type=int, default=0)


def step_camera(ctx) -> dict:
    """The paper's CCTV lens: how consistent its stated fields of view are."""
    from .camera import fov_consistency

    rep = fov_consistency(1920, 1080, 47.0, 27.0, 61.0)
    return {"VFOV implied by HFOV 47° (stated 27°)": f"{rep['fov_deg_from_first']['vfov']:.2f}°",
            "DFOV implied by HFOV 47° (stated 61°)": f"{rep['fov_deg_from_first']['dfov']:.2f}°"}


def step_synth(ctx) -> dict:
    """The synthetic scenes later steps use: the small corridor (out/demo/scene) and the small CCTV scene."""
    from .synth.demo_step import step_synth as run_step

    return run_step(ctx)


def step_bim(ctx) -> dict:
    """The corridor's IFC imported into out/demo/model.blend (batch path) and sampled into its map."""
    from .bim.demo_step import step_bim as run_step

    return run_step(ctx)


def step_objects(ctx) -> dict:
    """Detections of the CCTV scene placed on the BIM floor; the error table's totals."""
    from .mapping.demo_step import step_objects as run_step

    return run_step(ctx)


def step_align(ctx) -> dict:
    """A SLAM cloud and its rough trajectory aligned to the BIM (point pairs + ICP), evaluated (ATE)."""
    from .align_demo import step_align as run_step

    return run_step(ctx)


def step_vps(ctx) -> dict:
    """Manhattan VPs of the corridor's keyframes from their rough poses (VPS.json per keyframe)."""
    from .vp.detect_demo import step_vps as run_step

    return run_step(ctx)


def step_refine(ctx) -> dict:
    """The corridor's rough keyframe poses refined against the BIM (direct method, with depth)."""
    from .vp.refine_demo import step_refine as run_step

    return run_step(ctx)


def step_lidar(ctx) -> dict:
    """The corridor's VLP-16 scans localized in its BIM map: RMSE, deviations found, the gap variant."""
    from .lidar.demo_step import step_lidar as run_step

    return run_step(ctx)


STEPS = [
    ("camera model", step_camera),
    ("synthetic scenes", step_synth),
    ("BIM into Blender and the localization map", step_bim),
    ("objects from a fixed camera", step_objects),
    ("align a SLAM session to the BIM", step_align),
    ("vanishing points of the keyframes", step_vps),
    ("refine keyframe poses against the BIM", step_refine),
    ("LiDAR scans localized in the BIM, deviations", step_lidar),
]


def run(args, blender) -> int:
    from .progress import ProgressLine

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    ctx = {"out": out, "seed": args.seed, "progress": ProgressLine(), "blender": blender}
    rows = []
    for name, step in STEPS:
        t0 = time.perf_counter()
        print(f"== {name}", flush=True)
        figures = step(ctx) or {}
        dt = time.perf_counter() - t0
        rows.append((name, f"{dt:.1f} s", ""))
        rows += [("", "", f"{k}: {v}") for k, v in figures.items()]
    width = max(len(r[0]) for r in rows)
    print("\nBIMLoc demo — results under", out)
    for name, dt, fig in rows:
        print(f"  {name.ljust(width)}  {dt:>7}  {fig}")
    return 0
