"""The detector on the synthetic corridor keyframes (Blender renders with lens distortion), with the
rough pose as prior and the BIM's directions: the rotation against poses_gt.txt."""

import json

import cv2
import numpy as np

from bimloc_addon.bim.model import load_model
from bimloc_addon.formats.intrinsics import read_intrinsics
from bimloc_addon.formats.trajectory import read_tum
from bimloc_addon.transforms import rotation_error_rad
from bimloc_addon.vp import detect_segments, estimate_from_pose, rotation_wc_from_manhattan
from bimloc_addon.vp.bim_directions import dominant_directions


def test_corridor_rotations_from_rough_poses(synth_corridor_small):
    d = synth_corridor_small
    intr = read_intrinsics(d / "intrinsics.json")
    gt, rough = read_tum(d / "poses_gt.txt"), read_tum(d / "poses_rough.txt")
    keyframes = json.loads((d / "manifest.json").read_text())["keyframes"]
    v, f, _ = load_model(d / "model.ifc").combined()
    M = dominant_directions(v, f)
    assert np.degrees(rotation_error_rad(M, np.eye(3))) < 0.05  # the corridor is built along the axes
    accepted, flagged_degenerate = [], 0
    for i, kf in enumerate(keyframes):
        img = cv2.imread(str(d / kf["rgb"]), cv2.IMREAD_GRAYSCALE)
        R_gt, R_rough = gt.poses[i][:3, :3], rough.poses[i][:3, :3]
        res = estimate_from_pose(detect_segments(img, intr), R_rough, M)
        R_est = rotation_wc_from_manhattan(res.R_cam_from_manhattan, M)
        if res.flagged:
            np.testing.assert_allclose(R_est, R_rough, atol=1e-12)  # a flagged frame keeps its pose
            flagged_degenerate += bool(kf.get("degenerate"))
            continue
        err = np.degrees(rotation_error_rad(R_est, R_gt))
        assert err < np.degrees(rotation_error_rad(R_rough, R_gt)), (i, err)  # never worse
        if not kf.get("degenerate"):
            accepted.append(err)
    # measured on seeds 0-2: medians 0.10-0.19°, worst 0.45° (bpy 5.x renders); the correction's goal is
    # 0.2° median. bpy 4.2's Workbench renders these frames differently: there the worst accepted frame
    # measured 3.09° (median 0.14°), still better than its rough pose
    import bpy

    worst = 0.8 if bpy.app.version >= (4, 3, 0) else 3.5
    assert len(accepted) >= len(keyframes) // 3
    assert np.median(accepted) < 0.2 and max(accepted) < worst, accepted
    # the blank-wall and corner frames built to be degenerate are flagged
    n_blank = sum(kf.get("degenerate") in ("blank_wall", "corner") for kf in keyframes)
    assert flagged_degenerate >= n_blank
