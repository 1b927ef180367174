"""The demo's LiDAR step: the small corridor's VLP-16 scans (as-built world) localized in its BIM map,
evaluated against the scans' ground truth, the deviations checked against the scene's manifest, the gap
variant's loss and recovery, and the deviations exported as BCF (out/demo/lidar/)."""

from __future__ import annotations

import json
from pathlib import Path

from . import scene as demo_scene


def step(ctx) -> dict:
    """The corridor's VLP-16 scans localized in its BIM map: RMSE, deviations found, the gap variant."""
    from ..fileio import write_json
    from ..formats.trajectory import read_tum, write_tum
    from ..lidar.bcf import write_bcf
    from ..lidar.map import read_map
    from ..lidar.pipeline import deviations_json, localize, open_sequence
    from ..metrics import evaluate
    from ..progress import no_progress

    scene = demo_scene(ctx, "corridor")
    out = Path(ctx["out"]) / "lidar"
    bim_map = read_map(ctx["bim_map"])
    manifest = json.loads((scene / "manifest.json").read_text(encoding="utf-8"))
    scans, total = open_sequence(scene / "scans.txt")
    result = localize(bim_map, scans, init_path=scene / "scans_init.txt",
                      progress=ctx.get("progress") or no_progress, total=total)
    write_tum(out / "TRAJ.txt", result.trajectory, header="localize-lidar: VLP-16 sensor-to-world, BIM frame")
    write_json(out / "REPORT.json", result.report())
    write_json(out / "DEVIATIONS.json", deviations_json(result.deviations))
    write_bcf(out / "DEVIATIONS.bcfzip", result.deviations, bim_map, result.trajectory)
    ev = evaluate(read_tum(scene / "scans_gt.txt"), result.trajectory)
    moved = [d for d in manifest.get("deviations", []) if d.get("kind") == "moved"]
    clutter = [d for d in manifest.get("deviations", []) if d.get("not_in_bim")]
    found = {e["guid"]: e for e in result.deviations["elements"]}
    moved_txt = ", ".join(
        f"{d.get('name') or d['guid']}: "
        + (f"found, {found[d['guid']]['offset_m']:.2f} m off" if d["guid"] in found else "NOT found")
        for d in moved) or "none in the manifest"
    gap_scans, gap_total = open_sequence(scene / "scans_gap.txt")
    gap = localize(bim_map, gap_scans, init_path=scene / "scans_init.txt", deviations=False, total=gap_total)
    losses = gap.losses()
    ev_gap = evaluate(read_tum(scene / "scans_gt.txt"), gap.trajectory)
    s = result.summary()
    return {
        "scans localized": f"{s['n_localized']}/{s['n_scans']}, median {s['median_time_ms']:.1f} ms per scan",
        "ATE vs ground truth": f"{ev['ate_trans_m']['rmse']:.4f} m RMSE (max {ev['ate_trans_m']['max']:.4f}),"
                              f" {ev['ate_rot_deg']['rmse']:.3f}° RMSE (paper: 0.14-0.17 m, 0.64-2.50°)",
        "moved elements (manifest)": moved_txt,
        "deviating elements reported": len(result.deviations["elements"]),
        "not-in-BIM clusters": f"{len(result.deviations['not_in_bim'])} (manifest: {len(clutter)} clutter "
                               "objects, some touching each other)",
        "gap variant": (f"{len(losses)} loss(es), gap {losses[0]['gap_s']:.1f} s, recovered at scan "
                        f"{losses[0]['recovered_at']} ({losses[0]['recovery']}); ATE max "
                        f"{ev_gap['ate_trans_m']['max']:.3f} m") if losses else "no loss reported",
        "outputs": f"{out}/TRAJ.txt, REPORT.json, DEVIATIONS.json, DEVIATIONS.bcfzip",
    }
