"""The demo (``python -m bimloc_addon demo``): the whole pipeline on the built-in synthetic scenes.

One module per step, each with ``step(ctx) -> dict`` of figures (name -> value); ``STEPS`` runs them in
order, and a step that raises stops the demo with its error. ``ctx`` carries the output folder (``out``),
the seed, a progress callback, the Blender layer's tools (``blender``, from the front door) and what
earlier steps made (``bim_map``, the scenes ``scene()`` wrote).
"""

from __future__ import annotations

import importlib
import time
from pathlib import Path

# title, module of this package
STEPS = [
    ("camera model", "camera"),
    ("synthetic scenes", "synth"),
    ("BIM into Blender and the localization map", "bim"),
    ("objects from a fixed camera", "objects"),
    ("align a SLAM session to the BIM", "align"),
    ("vanishing points of the keyframes", "vps"),
    ("refine keyframe poses against the BIM", "refine"),
    ("LiDAR scans localized in the BIM, deviations", "lidar"),
]

# preset -> (ctx key, folder under the demo's out folder)
SCENES = {"corridor": ("synth_corridor_small", "scene"), "cctv": ("cctv", "cctv")}


def scene(ctx, preset: str) -> Path:
    """The demo's small synthetic ``preset`` scene (``corridor``: out/demo/scene, ``cctv``:
    out/demo/cctv): written the first time a step asks for it, then reused by every later step."""
    from ..synth.presets import generate

    key, folder = SCENES[preset]
    if ctx.get(key) is None:
        path = Path(ctx["out"]) / folder
        generate(preset, path, seed=ctx.get("seed", 0), small=True, progress=ctx.get("progress"),
                 render_views=ctx["blender"].render_views)
        ctx[key] = path
    return Path(ctx[key])


def run_steps(ctx) -> list[tuple[str, str, str]]:
    """Run every step; the result table's rows (step, seconds, figure)."""
    rows = []
    for name, module in STEPS:
        t0 = time.perf_counter()
        print(f"== {name}", flush=True)
        figures = importlib.import_module(f".{module}", __name__).step(ctx) or {}
        rows.append((name, f"{time.perf_counter() - t0:.1f} s", ""))
        rows += [("", "", f"{k}: {v}") for k, v in figures.items()]
    return rows
