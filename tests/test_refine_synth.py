"""``refine`` end to end on the synthetic corridor (Blender-rendered, distorted keyframes of the as-built
model, rough poses 2-5 deg / 0.1-0.3 m off): ground-truth errors, the paper's figures, flags on the frames
built degenerate, REFINED.txt keeping every pose, and the seed method."""

import json

import numpy as np
import pytest

from bimloc_addon.cli import main
from bimloc_addon.formats.trajectory import read_tum
from bimloc_addon.transforms import rotation_error_rad


def gt_errors(gt, report):
    rows = []
    for f in report["frames"]:
        G, _ = gt.pose_at(f["timestamp"])
        out = []
        for key in ("pose_rough", "pose_refined"):
            T = np.array(f[key])
            out += [np.degrees(rotation_error_rad(G[:3, :3], T[:3, :3])), np.linalg.norm(G[:3, 3] - T[:3, 3])]
        rows.append(out)
    return np.array(rows)


@pytest.fixture(scope="module")
def refined(synth_corridor_small, tmp_path_factory):
    s = synth_corridor_small
    out = tmp_path_factory.mktemp("refine_synth")
    args = [
        "--model",
        str(s / "model.ifc"),
        "--frames",
        str(s),
        "--poses",
        str(s / "poses_rough.txt"),
        "--intrinsics",
        str(s / "intrinsics.json"),
    ]
    assert (
        main(["refine", *args, "--out", str(out / "direct.txt"), "--report", str(out / "direct.json")]) == 0
    )
    assert (
        main(
            [
                "refine",
                *args,
                "--depth",
                str(s),
                "--out",
                str(out / "depth.txt"),
                "--report",
                str(out / "depth.json"),
            ]
        )
        == 0
    )
    return s, out


@pytest.mark.parametrize("variant", ["direct", "depth"])
def test_ground_truth_errors_and_paper_figures(refined, variant):
    s, out = refined
    report = json.loads((out / f"{variant}.json").read_text())
    gt = read_tum(s / "poses_gt.txt")
    e = gt_errors(gt, report)
    full = np.array([not f["flagged"] and not f["partial"] for f in report["frames"]])
    assert full.sum() >= 4
    r0, t0, r1, t1 = e[full].T
    # rough 2-5 deg / 10-30 cm; goal 0.2 deg / 3 cm medians (margin for one small sequence)
    assert np.median(r1) < 0.3 and np.median(t1) < 0.04, (r1, t1)
    assert np.all(r1 < r0) and np.all(t1 < t0 + 0.01)
    summary = report["summary"]
    assert summary["delta_d_reduction_pct"] > 90 and summary["delta_theta_reduction_pct"] > 90
    # nothing that moved got worse than its rough pose
    moved = ~np.array([f["flagged"] for f in report["frames"]])
    assert np.all(e[moved, 2] <= e[moved, 0] + 0.05) and np.all(e[moved, 3] <= e[moved, 1] + 0.01)
    refined_traj, rough = read_tum(out / f"{variant}.txt"), read_tum(s / "poses_rough.txt")
    assert np.array_equal(refined_traj.timestamps, rough.timestamps)


def test_flags_are_earned_on_degenerate_frames(refined):
    s, out = refined
    report = json.loads((out / "direct.json").read_text())
    manifest = json.loads((s / "manifest.json").read_text())
    built = {round(k["timestamp"], 3) for k in manifest["keyframes"] if k.get("degenerate")}
    flagged = [f for f in report["frames"] if f["flagged"]]
    for f in flagged:
        assert f["reason"]
        assert np.array_equal(np.array(f["pose_refined"]), np.array(f["pose_rough"]))
    # blank walls and corners are flagged; extra flags only where the view is near-degenerate too
    blank = {
        round(k["timestamp"], 3)
        for k in manifest["keyframes"]
        if k.get("degenerate") in ("blank_wall", "corner")
    }
    assert blank <= {round(f["timestamp"], 3) for f in flagged}
    assert len(flagged) <= len(built) + max(1, round(0.1 * len(report["frames"])))


def test_seed_method_in_process(synth_corridor_small, tmp_path):
    s = synth_corridor_small
    assert (
        main(
            [
                "refine",
                "--model",
                str(s / "model.ifc"),
                "--frames",
                str(s),
                "--poses",
                str(s / "poses_rough.txt"),
                "--intrinsics",
                str(s / "intrinsics.json"),
                "--method",
                "seed",
                "--out",
                str(tmp_path / "seed.txt"),
                "--report",
                str(tmp_path / "seed.json"),
            ]
        )
        == 0
    )
    report = json.loads((tmp_path / "seed.json").read_text())
    refined = [f for f in report["frames"] if not f["flagged"]]
    assert refined and all(f["steps"] >= 1 for f in refined)
    assert report["summary"]["delta_vp_reduction_pct"] > 30


@pytest.mark.parametrize("engine", ["fast", "workbench"])
def test_render_keyframes_cli(synth_corridor_small, tmp_path, engine):
    import cv2

    from bimloc_addon.formats.trajectory import Trajectory, write_tum

    s = synth_corridor_small
    gt = read_tum(s / "poses_gt.txt")
    write_tum(tmp_path / "two.txt", Trajectory(gt.timestamps[3:5], gt.poses[3:5]))
    out = tmp_path / engine
    assert (
        main(
            [
                "render-keyframes",
                "--model",
                str(s / "model.ifc"),
                "--poses",
                str(tmp_path / "two.txt"),
                "--intrinsics",
                str(s / "intrinsics.json"),
                "--out",
                str(out),
                "--engine",
                engine,
            ]
        )
        == 0
    )
    listing = json.loads((out / "keyframes.json").read_text())
    assert len(listing["frames"]) == 2
    img = cv2.imread(str(out / f"{gt.timestamps[3]:.6f}.png"))
    assert img.shape[:2] == (480, 640) and img.std() > 5
    if engine == "fast":
        depth = cv2.imread(str(out / f"{gt.timestamps[3]:.6f}_depth.png"), cv2.IMREAD_UNCHANGED)
        measured = cv2.imread(str(s / "depth" / f"{gt.timestamps[3]:.6f}.png"), cv2.IMREAD_UNCHANGED)
        both = (depth > 0) & (measured > 0)
        # same scene (bar the as-built deviations), pinhole vs distorted and noisy: medians agree
        assert abs(np.median(depth[both]) - np.median(measured[both])) < 150
