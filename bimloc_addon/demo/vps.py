"""Demo step: Manhattan VPs of the small synthetic corridor's keyframes from their rough poses, written
as VPS.json per keyframe (out/vps/), with the rotation error against the ground truth."""

from __future__ import annotations

import numpy as np

from . import scene as demo_scene


def step(ctx) -> dict:
    """Manhattan VPs of the corridor's keyframes from their rough poses (VPS.json per keyframe)."""
    import cv2

    from ..bim.model import load_model
    from ..fileio import read_json, write_json
    from ..formats.intrinsics import read_intrinsics
    from ..formats.trajectory import read_tum
    from ..transforms import rotation_error_rad
    from ..vp.bim_directions import dominant_directions
    from ..vp.detect import detect_vps
    from ..vp.manhattan import rotation_wc_from_manhattan

    scene = demo_scene(ctx, "corridor")
    out = ctx["out"] / "vps"
    intr = read_intrinsics(scene / "intrinsics.json")
    gt, rough = read_tum(scene / "poses_gt.txt"), read_tum(scene / "poses_rough.txt")
    v, f, _ = load_model(scene / "model.ifc").combined()
    M = dominant_directions(v, f)
    before, after, ms, quality = [], [], [], {"ok": 0, "weak": 0, "flagged": 0}
    for i, kf in enumerate(read_json(scene / "manifest.json", "scene manifest")["keyframes"]):
        img = cv2.imread(str(scene / kf["rgb"]), cv2.IMREAD_GRAYSCALE)
        vps = detect_vps(img, intr, rough.poses[i][:3, :3], M)
        ms.append(vps["ms"]["lines"] + vps["ms"]["vps"])
        quality[vps["quality"]] += 1
        write_json(out / f"{kf['timestamp']:.6f}.json", vps)
        if vps["quality"] != "flagged":
            R_gt = gt.poses[i][:3, :3]
            R_est = rotation_wc_from_manhattan(np.array(vps["R_cam_from_manhattan"]), M)
            before.append(np.degrees(rotation_error_rad(rough.poses[i][:3, :3], R_gt)))
            after.append(np.degrees(rotation_error_rad(R_est, R_gt)))
    heading = np.degrees(np.arctan2(M[1, 0], M[0, 0]))
    return {"BIM dominant directions": f"heading {heading:.2f}°, vertical tilt "
                                       f"{np.degrees(np.arccos(min(1.0, M[2, 2]))):.3f}°",
            "keyframes ok / weak / flagged": f"{quality['ok']} / {quality['weak']} / {quality['flagged']}",
            "rotation error, rough → VPs (median)": (f"{np.median(before):.2f}° → {np.median(after):.3f}°"
                                                     if after else "no keyframe accepted"),
            "lines + VPs per keyframe (median)": f"{np.median(ms):.1f} ms"}
