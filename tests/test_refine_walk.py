"""``refine --method direct`` on a walk through a real IFC (``synth --preset walk`` of House.ifc, Blender
Workbench renders, furniture, people, a moved wall and a suspended ceiling in the rendered world, the
manifest's degenerate keyframes), from the keyframes alone and with the walk's depth images: no refined
pose worse than rough, most non-degenerate keyframes fully refined with their rotation right, and with
depth their translation too (BENCHMARKS.md, "Refine on real models", has the figures of all walks)."""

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
    gt = read_tum(walk / "poses_gt.txt")
    stamps = np.array([k["timestamp"] for k in manifest["keyframes"]])

    def degenerate(t):  # the manifest's keyframe at this time (within 1 ms: files round stamps)
        i = int(np.argmin(np.abs(stamps - t)))
        assert abs(stamps[i] - t) < 1e-3
        return bool(manifest["keyframes"][i]["degenerate"])

    def refine(*extra):
        report_path = tmp_path / f"report{len(extra)}.json"
        assert main(["refine", "--model", str(walk / "model.ifc"), "--frames", str(walk), "--poses",
                     str(walk / "poses_rough.txt"), "--intrinsics", str(walk / "intrinsics.json"),
                     "--out", str(tmp_path / "refined.txt"), "--report", str(report_path), *extra]) == 0
        rows = []
        for f in json.loads(report_path.read_text())["frames"]:
            G, _ = gt.pose_at(f["timestamp"])
            e = []
            for T in (np.array(f["pose_rough"]), np.array(f["pose_refined"])):
                e += [np.degrees(rotation_error_rad(G[:3, :3], T[:3, :3])),
                      np.linalg.norm(G[:3, 3] - T[:3, 3])]
            rows.append((*e, not f["flagged"] and not f["partial"], degenerate(f["timestamp"])))
        return np.array(rows, dtype=float).T

    for extra in ((), ("--depth", str(walk))):
        r0, t0, r1, t1, full, degen = refine(*extra)
        assert len(r0) == 8
        # zero refined poses worse than rough (0.05 deg / 1 cm slack), degenerate or not
        assert np.all(r1 <= r0 + 0.05) and np.all(t1 <= t0 + 0.01), (extra, r1, t1)
        ok = (full == 1) & (degen == 0)
        assert ok.sum() >= 0.6 * (degen == 0).sum(), (extra, full, degen)
        # every fully refined frame: from >= 2 deg to under 1 deg (the 0.5 deg is a p90 over all
        # walks, in the bench; bpy 4.2's Workbench renders differ from 5.x's and measure worse)
        assert np.all(r1[ok] < 1.0) and np.all(r0[ok] > 2.0)
    print("depth: translation of the fully refined frames (cm)", np.round(100 * t1[ok], 1))
    # with depth, the translation of fully refined frames from 10-30 cm to a few centimetres
    assert np.median(t1[ok]) < 0.05 and np.median(t0[ok]) > 0.1, (t0[ok], t1[ok])
