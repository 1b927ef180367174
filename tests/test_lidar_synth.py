"""LiDAR localization on the synth corridor (``synth --preset corridor --small``): its VLP-16 scans come
from the AS-BUILT world (a column moved 0.7 m, clutter); the map is sampled from its IFC here."""

import json

import numpy as np
import pytest

from bimloc_addon.formats.trajectory import read_tum
from bimloc_addon.lidar.map import map_from_model
from bimloc_addon.lidar.pipeline import localize, open_sequence
from bimloc_addon.metrics import evaluate

pytestmark = pytest.mark.slow  # the session fixture renders the scene with bpy


@pytest.fixture(scope="module")
def scene(synth_corridor_small):
    folder = synth_corridor_small
    manifest = json.loads((folder / "manifest.json").read_text())
    return folder, manifest, map_from_model(folder / "model.ifc", density_pts_m2=100.0)


def test_synth_corridor_accuracy_moved_column_and_clutter(scene):
    folder, manifest, bim_map = scene
    scans, total = open_sequence(folder / "scans.txt")
    res = localize(bim_map, scans, init_path=folder / "scans_init.txt", total=total)
    assert res.summary()["n_lost"] == 0
    ev = evaluate(read_tum(folder / "scans_gt.txt"), res.trajectory)
    assert ev["ate_trans_m"]["rmse"] < 0.03 and ev["ate_rot_deg"]["rmse"] < 0.3
    moved = [d for d in manifest["deviations"] if d["kind"] == "moved"]
    found = res.deviations["elements"]
    assert [e["guid"] for e in found] == [d["guid"] for d in moved]
    assert found[0]["offset_m"] == pytest.approx(moved[0]["distance_m"], abs=0.05)
    assert np.allclose(found[0]["offset"], moved[0]["offset_m"], atol=0.05)
    clutter = [d for d in manifest["deviations"] if d.get("not_in_bim")]
    assert res.deviations["not_in_bim"]
    for c in res.deviations["not_in_bim"]:  # every not-in-BIM cluster is one of the clutter objects
        gaps = [np.linalg.norm(np.subtract(c["centroid"][:2], d["center_m"][:2])) - 0.5 * max(d["size_m"][:2])
                for d in clutter]
        assert min(gaps) < 0.3


def test_synth_corridor_gap_is_reported_and_recovered(scene):
    folder, manifest, bim_map = scene
    scans, total = open_sequence(folder / "scans_gap.txt")
    res = localize(bim_map, scans, init_path=folder / "scans_init.txt", deviations=False, total=total)
    losses = res.losses()
    gap = manifest["lidar"]["gap_variant"]["gap_s"] if "lidar" in manifest else 2.0
    assert len(losses) == 1 and losses[0]["gap_s"] == pytest.approx(gap, abs=0.15)
    assert losses[0]["recovered_at"] is not None
    ev = evaluate(read_tum(folder / "scans_gt.txt"), res.trajectory)
    assert ev["ate_trans_m"]["max"] < 0.06
