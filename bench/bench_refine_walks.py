"""Pose refinement (``direct``, without and with depth) on ``synth --preset walk`` sequences through the
five real dev IFCs (Blender renders, as-built switches on, the manifest's degenerate keyframes): accuracy
against poses_gt.txt over the non-degenerate keyframes, flags vs the manifest's degenerate ones, share of the
visible BIM edges covered by a detected segment, and the marginal time per keyframe, wall and CPU, per
stage (model loading and the Refiner's per-model set-up excluded).

Walks are generated into out/walks/<model>_<look> when missing (workbench, 12 keyframes, no scans).
"""

from __future__ import annotations

import json
import os
import sys
import time
from pathlib import Path

from bench.bench_refine_models import MODELS, edge_coverage, errors, summarise
from bench.common import ROOT, write_section
from bimloc_addon.blender_bridge import blender_tools

DATA = ROOT.parent / "shared" / "data" / "ifc"
WALKS = ROOT / "out" / "walks"
LOOKS = ("as-is", "pale")
AS_BUILT = ["moved-wall", "furniture", "people", "missing-floor", "ceiling"]


def walk(name: str, look: str) -> Path:
    out = WALKS / f"{name}_{look}"
    if not (out / "manifest.json").is_file():
        from bimloc_addon.synth.walk_preset import write_walk

        write_walk(DATA / f"{name}.ifc", out, seed=0, engine="workbench", look=look, as_built=AS_BUILT,
                   keyframes=12, scans=0, gap_s=None, render_views=blender_tools().render_views)
    return out


def run_walk(folder: Path, refiner=None, depth: bool = False):
    from bimloc_addon.bim.model import load_model
    from bimloc_addon.formats.intrinsics import read_intrinsics
    from bimloc_addon.formats.trajectory import read_tum
    from bimloc_addon.vp.refine import Refiner
    from bimloc_addon.vp.refine_run import prepare

    manifest = json.loads((folder / "manifest.json").read_text())
    setup = None
    if refiner is None:
        model = load_model(folder / "model.ifc")
        t0, c0 = time.perf_counter(), time.process_time()
        refiner = Refiner.from_model(model, read_intrinsics(folder / "intrinsics.json"))
        setup = (1e3 * (time.perf_counter() - t0), 1e3 * (time.process_time() - c0))
    refiner.measure_agreement = False
    degenerate = {round(k["timestamp"], 3): k.get("degenerate") for k in manifest["keyframes"]}
    gt = read_tum(folder / "poses_gt.txt")
    run = prepare(folder / "model.ifc", folder, folder / "poses_rough.txt", folder / "intrinsics.json",
                  depth_dir=folder if depth else None, refiner=refiner)
    rows = []
    for _ in range(run.total):
        c0, w0 = time.process_time(), time.perf_counter()
        res = run.step()
        cpu, wall = 1e3 * (time.process_time() - c0), 1e3 * (time.perf_counter() - w0)
        T_gt, _ = gt.pose_at(res.timestamp)
        r0, t0_ = errors(T_gt, res.T_rough)
        r1, t1 = errors(T_gt, res.T_refined)
        rows.append({"model": manifest["model"]["source_name"], "timestamp": res.timestamp,
                     "degenerate": degenerate.get(round(res.timestamp, 3)),
                     "flagged": res.flagged, "partial": res.partial, "reason": res.reason,
                     "n_segments": res.n_segments, "coverage": edge_coverage(refiner, res.segments, T_gt),
                     "rot_before": r0, "rot_after": r1, "tr_before": t0_, "tr_after": t1,
                     "translation": res.stages.get("translation", {}).get("chosen"),
                     "wall_ms": wall, "cpu_ms": cpu, "ms": dict(res.ms)})
    return {"triangles": int(len(refiner.scene.faces)), "setup_ms": setup, "rows": rows,
            "storey": manifest["storey"]["name"], "look": manifest["camera"]["rendering"]["look"]}


def _row(name, look, depth, triangles, s) -> str:
    return (f"| {name} | {look} | {depth} | {triangles} | {s['n']} | {s['n_degenerate']} / "
            f"{s['n_flagged']} / {s['n_partial']} | {s['full_pct']:.0f}% | "
            f"{s['rot_med']:.3f} / {s['rot_p90']:.3f} | "
            f"{100 * s['tr_med']:.1f} / {100 * s['tr_p90']:.1f} | {s['n_worse']} | "
            f"{100 * s['coverage_med']:.0f}% | {s['lines_ms']:.0f} / {s['vps_ms']:.0f} / "
            f"{s['rotation_ms']:.1f} / {s['translation_ms']:.0f} | {s['wall_ms']:.0f} / {s['cpu_ms']:.0f} |")


def main(models=MODELS, looks=LOOKS):
    load = os.getloadavg()
    lines = ["| model | look | depth | triangles | keyframes | manifest degenerate / flagged / partial "
             "| fully refined (non-degen.) | rot. median / p90 (°) | transl. median / p90 (cm) "
             "| worse than rough | edges covered | CPU ms lines / VPs / rot. / transl. "
             "| ms per keyframe wall / CPU |",
             "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    stats, all_rows = {}, {False: [], True: []}
    for name in models:
        for lk in looks:
            for depth in (False, True):
                res = run_walk(walk(name, lk), depth=depth)
                all_rows[depth] += res["rows"]
                s = summarise(res["rows"])
                stats[f"{name}/{lk}/{'depth' if depth else 'no depth'}"] = {
                    **s, "triangles": res["triangles"], "setup_ms": res["setup_ms"]}
                lines.append(_row(name, lk, "yes" if depth else "no", res["triangles"], s))
                print(lines[-1], flush=True)
    for depth in (False, True):
        s = summarise(all_rows[depth])
        stats["all/" + ("depth" if depth else "no depth")] = s
        lines.append(_row("**all**", "", "yes" if depth else "no", "", s))
    load_end = os.getloadavg()
    text = "\n".join(lines) + (
        "\n\nWalks: `synth --preset walk --engine workbench --keyframes 12 --scans 0 --as-built "
        + ",".join(AS_BUILT) + "` seed 0 on each dev IFC (the walk preset's default storey), 640x480 with "
        "OpenCV distortion; rough poses 2–5° / 0.1–0.3 m off. Each walk is refined twice: from the "
        "keyframes alone (depth no) and with the walk's depth images (depth yes: `refine --depth`). "
        "Accuracy over the keyframes the manifest does "
        "not list as degenerate (median / p90 of all of them, flagged ones at their rough error); 'fully "
        "refined' = neither flagged nor partial; 'worse than rough' = > 0.05° or > 1 cm worse, any frame. "
        "'Edges covered': median share of the BIM feature-edge samples visible at the true pose within "
        "2.5 px of a detected segment. Times: marginal per keyframe (image reading included, model loading "
        "and the per-model set-up excluded), median; per-stage figures are CPU ms. "
        f"Load average {load[0]:.1f} at start, {load_end[0]:.1f} at the end on 2 shared cores: wall times "
        "are inflated by other jobs; judge the target on CPU time (open3d raycasts may use both cores, "
        "which CPU time counts twice)."
    )
    write_section("refine_walks", "Refine on real models (walks through the dev IFCs)", text,
                  {"stats": stats, "load_average": [load, load_end],
                   "frames": {"no depth": all_rows[False], "depth": all_rows[True]}})
    print(text)
    return stats


if __name__ == "__main__":
    main(sys.argv[1:] or MODELS)
