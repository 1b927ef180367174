"""The demo's object step: place the CCTV scene's detections in the BIM and summarise the error table."""

from __future__ import annotations

from pathlib import Path

from . import scene


def step(ctx) -> dict:
    """Detections of the CCTV scene placed on the BIM floor; the error table's totals."""
    from ..mapping.evaluate import evaluate_scene
    from ..mapping.pipeline import write_objects_csv
    from ..mapping.session import LiveSession, build_placer, open_detections

    source = "synthetic cctv scene" if ctx.get("cctv") else "synth --preset cctv --small"
    folder = scene(ctx, "cctv")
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
