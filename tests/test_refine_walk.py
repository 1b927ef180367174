"""``refine --method direct`` on a walk through a real IFC (``synth --preset walk`` of House.ifc, Blender
Workbench renders, furniture, people, a moved wall and a suspended ceiling in the rendered world, the
manifest's degenerate keyframes): no refined pose worse than rough, and where a keyframe is fully
refined its rotation is right. (Most keyframes of these walks are still flagged: BENCHMARKS.md, "Refine
on real models".)"""

import json

import numpy as np
import pytest

from bimloc_addon.blender_bridge import blender_tools
from bimloc_addon.cli import main
from bimloc_addon.formats.trajectory import read_tum
from bimloc_addon.transforms import rotation_error_rad


@pytest.mark.blender
@pytest.mark.slow
def test_direct_refinement_on_a_walk_through_house(shared_data, tmp_path):
    from bimloc_addon.synth.walk_preset import write_walk

    walk = tmp_path / "walk"
    manifest = write_walk(shared_data / "ifc" / "House.ifc", walk, seed=0, engine="workbench",
                          as_built=["moved-wall", "furniture", "people", "missing-floor", "ceiling"],
                          keyframes=8, scans=0, gap_s=None, render_views=blender_tools().render_views)
    assert main(["refine", "--model", str(walk / "model.ifc"), "--frames", str(walk), "--poses",
                 str(walk / "poses_rough.txt"), "--intrinsics", str(walk / "intrinsics.json"),
                 "--out", str(tmp_path / "refined.txt"), "--report", str(tmp_path / "report.json")]) == 0
    report = json.loads((tmp_path / "report.json").read_text())
    stamps = np.array([k["timestamp"] for k in manifest["keyframes"]])

    def degenerate(t):  # the manifest's keyframe at this time (within 1 ms: files round stamps)
        i = int(np.argmin(np.abs(stamps - t)))
        assert abs(stamps[i] - t) < 1e-3
        return bool(manifest["keyframes"][i]["degenerate"])

    gt = read_tum(walk / "poses_gt.txt")
    rows = []
    for f in report["frames"]:
        G, _ = gt.pose_at(f["timestamp"])
        e = []
        for key in ("pose_rough", "pose_refined"):
            T = np.array(f[key])
            e += [np.degrees(rotation_error_rad(G[:3, :3], T[:3, :3])), np.linalg.norm(G[:3, 3] - T[:3, 3])]
        full = not f["flagged"] and not f["partial"]
        rows.append((*e, full, degenerate(f["timestamp"])))
    rows = np.array(rows, dtype=float)
    r0, t0, r1, t1, full, degen = rows.T
    assert len(rows) == 8
    # zero refined poses worse than rough (0.05 deg / 1 cm slack), degenerate or not
    assert np.all(r1 <= r0 + 0.05) and np.all(t1 <= t0 + 0.01), rows
    ok = (full == 1) & (degen == 0)
    assert ok.sum() >= 1
    # every fully refined frame: from >= 2 deg to under 1 deg. The 0.5 deg is a p90 over all walks
    # (bench refine_walks, not met); the worst fully refined frame of this walk measured 0.52 deg on bpy 5.3
    # and 0.86 deg on bpy 4.2 (its Workbench renders differ).
    assert np.all(r1[ok] < 1.0) and np.all(r0[ok] > 2.0)
    assert np.all(t1[ok] <= t0[ok] + 0.01)
