"""Global alignment without picks on ``synth --preset walk`` clouds (VLP-16 scans with furniture and the
missing-floor planes, placed at their true poses), through every dev IFC.

Per model, ``WALKS`` walks (seeds 1..) are written by ``synth.walk_preset.write_walk`` (one keyframe, no
degenerate views, ``SCANS`` scans); the camera frames are not needed here, so a stub renderer writes them
blank. Each walk's ``cloud_gt.ply`` (the scans at their ground-truth poses, 5 cm voxels) and the scan
positions (``scans_gt.txt``) are moved to ``FRAMES`` random SLAM frames (bench/align_world.py) and aligned
as in bench_align_global. Slow: a walk takes about 30 s of CPU to write.
"""

from __future__ import annotations

import os
import tempfile
import time
from pathlib import Path

import numpy as np

from bench.align_world import random_slam_frame
from bench.bench_align_global import (
    DESCRIPTION,
    IFC_DIR,
    MODELS,
    SUCCESS,
    TABLE_HEAD,
    cpu_s,
    print_row,
    summary,
    table_rows,
    trial,
)
from bench.common import write_section
from bimloc_addon import align_global
from bimloc_addon.bim.model import load_model
from bimloc_addon.formats.clouds import read_cloud
from bimloc_addon.formats.trajectory import read_tum

WALKS = int(os.environ.get("BIMLOC_BENCH_WALKS", "2"))
FRAMES = int(os.environ.get("BIMLOC_BENCH_FRAMES", "5"))
SCANS = int(os.environ.get("BIMLOC_BENCH_SCANS", "300"))
AS_BUILT = ("furniture", "missing-floor")


def blank_frames(meshes, pin, poses, paths, **_):
    """A stand-in for Blender's renderer: black frames (only the scans are used here)."""
    import cv2

    for p in paths:
        cv2.imwrite(str(p), np.zeros((pin.height, pin.width, 3), np.uint8))


def run_model(name: str, rng, tmp: Path) -> dict:
    from bimloc_addon.synth.walk_preset import CLOUD_FILE, write_walk

    path = IFC_DIR / f"{name}.ifc"
    t0 = time.perf_counter()
    gm = align_global.GlobalMap.from_model(load_model(path))
    t_map = time.perf_counter() - t0
    rows, walks = [], []
    for w in range(WALKS):
        out = tmp / f"{name}-{w}"
        c0 = cpu_s()
        try:
            man = write_walk(path, out, seed=1 + w, keyframes=1, degenerate=False, as_built=list(AS_BUILT),
                             scans=SCANS, gap_s=None, render_views=blank_frames)
        except Exception as exc:  # noqa: BLE001 - a model the preset cannot walk is reported, not fatal
            walks.append({"seed": 1 + w, "error": str(exc)})
            print(name, w, "walk failed:", exc, flush=True)
            continue
        pts = read_cloud(out / CLOUD_FILE).points.astype(np.float64)
        sensor = read_tum(out / "scans_gt.txt").poses[:, :3, 3]
        walks.append({"seed": 1 + w, "storey": man["storey"]["name"], "cloud_points": len(pts),
                      "write_cpu_s": cpu_s() - c0, "skipped": man["as_built"]["skipped"]})
        for k in range(FRAMES):
            row = trial(gm, pts, sensor, random_slam_frame(rng))
            row.update(storey=man["storey"]["name"], walk_seed=1 + w)
            rows.append(row)
            print_row(name, f"{w}.{k}", row)
    out = summary(name, gm, rows, t_map) if rows else {"model": name, "n": 0}
    out["walks"] = walks
    return out


def report(results: list) -> None:
    done = [r for r in results if r["n"]]
    failed = [f"{r['model']} (seed {w['seed']}): {w['error']}" for r in results for w in r["walks"]
              if "error" in w]
    table = "\n".join([
        DESCRIPTION + f" Clouds: `synth --preset walk` (`write_walk`, as built: {', '.join(AS_BUILT)}), "
        f"{SCANS} VLP-16 scans (16 beams ±15°, 3 cm noise, 1.2 m above the floor) placed at their true "
        f"poses, 5 cm voxels, the scan positions as the trajectory; {WALKS} walks per model "
        f"(seeds 1–{WALKS}) × {FRAMES} random SLAM frames each (random heading, ≤ 20 m horizontal "
        "offset, ≤ 1 m height, ≤ 0.3° tilt). " + SUCCESS,
        "",
        *TABLE_HEAD,
        *table_rows(done),
        "",
        *([f"- walks the preset could not write: {'; '.join(failed)}"] if failed else []),
    ])
    write_section("align_global_walks", "Global alignment without picks on `synth --preset walk` clouds",
                  table, {"models": results, "walks": WALKS, "frames": FRAMES, "scans": SCANS})
    print(table)


def main():
    rng = np.random.default_rng(2028)
    only = os.environ.get("BIMLOC_BENCH_MODELS", "").split(",") if os.environ.get("BIMLOC_BENCH_MODELS") \
        else None
    results = []
    with tempfile.TemporaryDirectory() as tmp:
        for name in MODELS:
            if (only and name not in only) or not (IFC_DIR / f"{name}.ifc").exists():
                continue
            results.append(run_model(name, rng, Path(tmp)))
    report(results)


if __name__ == "__main__":
    main()
