"""The demo's object step: place the CCTV scene's detections in the BIM and summarise the error table."""

from __future__ import annotations

from pathlib import Path


def cctv_folder(ctx) -> tuple[Path, str]:
    """The CCTV scene of this demo run: one an earlier step wrote (``ctx["cctv"]``), else ``synth --preset
    cctv --small`` when that preset exists, else the geometric CCTV scene."""
    if ctx.get("cctv"):
        return Path(ctx["cctv"]), "synthetic cctv scene"
    folder = Path(ctx["out"]) / "cctv"
    try:
        from ..synth import cctv  # noqa: F401  (the preset exists)
        from ..synth.cli import generate
    except ImportError:
        from .geometric_scene import write_geometric_cctv

        write_geometric_cctv(folder, seed=ctx.get("seed", 0))
        return folder, "geometric cctv scene (no renderer needed)"
    generate("cctv", folder, seed=ctx.get("seed", 0), small=True, progress=ctx.get("progress"),
             render_views=ctx["blender"].render_views)
    ctx["cctv"] = folder
    return folder, "synth --preset cctv --small"


def step_objects(ctx) -> dict:
    from .evaluate import evaluate_scene
    from .pipeline import write_objects_csv
    from .session import LiveSession, build_placer, open_detections

    folder, source = cctv_folder(ctx)
    model = folder / "model.ifc"
    setup = build_placer(folder / "camera.json", model if model.is_file() else None)
    intr = setup.camera.intrinsics
    dets, _ = open_detections(str(folder / "detections_coco.json"), intr.width, intr.height)
    log = LiveSession(setup.placer, detections=dets).run()
    out = Path(ctx["out"]) / "objects.csv"
    write_objects_csv(out, log.rows)
    ev = evaluate_scene(folder)
    ours, paper = ev["tables"]["ours, no correction"]["total"], ev["tables"]["paper, no correction"]["total"]
    reg = ev["tables"]["paper + linear regression"]["total"]
    return {
        "scene": source,
        "objects.csv": f"{len(log.rows)} positions, {len(log.tracks())} tracks, "
        f"{len(log.skipped)} boxes skipped",
        "mean error X / Y (ours, no regression)": f"{ours['mean_x']:.4f} / {ours['mean_y']:.4f} m",
        "mean error X / Y (paper's method)": f"{paper['mean_x']:.4f} / {paper['mean_y']:.4f} m",
        "mean error X / Y (paper + regression)": f"{reg['mean_x']:.4f} / {reg['mean_y']:.4f} m",
    }
