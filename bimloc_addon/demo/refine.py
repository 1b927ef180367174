"""Demo step: the small synthetic corridor's rough keyframe poses refined against its BIM (direct method,
with depth), with the paper's figures and the ground-truth errors before and after."""

from __future__ import annotations

import numpy as np

from . import scene as demo_scene


def step(ctx) -> dict:
    """The corridor's rough keyframe poses refined against the BIM (direct method, with depth)."""
    from ..formats.trajectory import read_tum
    from ..progress import no_progress
    from ..transforms import rotation_error_rad
    from ..vp.refine_run import prepare, write_outputs

    scene = demo_scene(ctx, "corridor")
    out = ctx["out"] / "refine"
    progress = ctx.get("progress") or no_progress
    run = prepare(scene / "model.ifc", scene, scene / "poses_rough.txt", scene / "intrinsics.json", "direct",
                  depth_dir=scene, progress=progress)
    run.run(progress)
    _, report = write_outputs(run, out / "refined.txt", out / "report.json", out / "colmap")
    gt = read_tum(scene / "poses_gt.txt")
    rot, tr = [], []
    for r in run.results:
        if r.flagged or r.partial:
            continue
        G, _ = gt.pose_at(r.timestamp)
        rot.append([np.degrees(rotation_error_rad(G[:3, :3], T[:3, :3])) for T in (r.T_rough, r.T_refined)])
        tr.append([np.linalg.norm(G[:3, 3] - T[:3, 3]) for T in (r.T_rough, r.T_refined)])
    s = report["summary"]
    rot, tr = np.array(rot), np.array(tr)
    return {
        "keyframes refined / partial / flagged": f"{s['n_refined']} / {s['n_partial']} / {s['n_flagged']}",
        "Δd, Δθ cut (paper 93%, 92%)": f"{s['delta_d_reduction_pct']:.1f}%, "
                                       f"{s['delta_theta_reduction_pct']:.1f}%",
        "median rotation error rough -> refined": f"{np.median(rot[:, 0]):.2f}° -> "
                                                  f"{np.median(rot[:, 1]):.3f}°",
        "median position error rough -> refined": f"{100 * np.median(tr[:, 0]):.1f} cm -> "
                                                  f"{100 * np.median(tr[:, 1]):.1f} cm",
        "median time per keyframe": f"{s['median_ms_per_keyframe']:.0f} ms",
    }
