"""The refine and render-keyframes operators through bpy.ops on the duplex model (shared data), with
keyframes raycast at known poses and rough poses a few degrees / decimetres off; COLMAP round trip."""

import json

import cv2
import numpy as np
import pytest

from bimloc_addon.camera import Intrinsics
from bimloc_addon.formats.colmap import read_colmap_camera, read_colmap_images
from bimloc_addon.formats.intrinsics import write_intrinsics
from bimloc_addon.formats.trajectory import Trajectory, read_tum, write_tum
from bimloc_addon.transforms import look_at, rotvec_to_matrix

pytestmark = pytest.mark.blender
INTR = Intrinsics(640, 480, 500.0, 500.0, 319.5, 239.5)


@pytest.fixture(scope="module")
def duplex_sequence(shared_data, tmp_path_factory):
    from bimloc_addon.bim.model import load_model
    from bimloc_addon.render.raycast import MeshScene
    from bimloc_addon.render.shade import shaded_image

    model_path = shared_data / "ifc" / "duplex.ifc"
    v, f, e = load_model(model_path).combined()
    scene = MeshScene(v, f, e)
    c = v.mean(axis=0)
    out = tmp_path_factory.mktemp("duplex_seq")
    frames = out / "frames"
    frames.mkdir()
    ts = np.array([0.0, 0.5, 1.0, 1.5])
    gt, rough = [], []
    rng = np.random.default_rng(3)
    for i, t in enumerate(ts):
        T = look_at(c + [0.0, -3.0 + 0.15 * i, 0.0], c + [1.0, 0.15 * i, -0.05 * i])
        cv2.imwrite(str(frames / f"{t:.6f}.png"), shaded_image(scene.render(INTR, T)))
        Tr = T.copy()
        Tr[:3, :3] = rotvec_to_matrix(rng.normal(size=3) * 0.03) @ T[:3, :3]
        Tr[:3, 3] += rng.normal(size=3) * 0.08
        gt.append(T)
        rough.append(Tr)
    (frames / "rgb.txt").write_text("# timestamp filename\n" + "\n".join(
        f"{t:.6f} {t:.6f}.png" for t in ts) + "\n")
    write_tum(out / "rough.txt", Trajectory(ts, np.array(rough)))
    write_intrinsics(out / "K.json", INTR)
    return {"model": model_path, "dir": out, "frames": frames, "gt": np.array(gt), "ts": ts}


def test_refine_poses_operator_builds_refined_cameras(bpy_scene, duplex_sequence, tmp_path):
    import bpy

    seq = duplex_sequence
    out = tmp_path / "refined"
    r = bpy.ops.bimloc.refine_poses(model_path=str(seq["model"]), frames_dir=str(seq["frames"]),
                                    poses_path=str(seq["dir"] / "rough.txt"),
                                    intrinsics_path=str(seq["dir"] / "K.json"), out_dir=str(out))
    assert r == {"FINISHED"}
    refined = bpy.data.collections["Refined"]
    assert "Rough" in bpy.data.collections
    cams = sorted((o for o in refined.objects if o.type == "CAMERA"), key=lambda o: o["bimloc_frame"])
    assert len(cams) == 4
    for cam in cams:
        slots = {bg.image.get("bimloc_slot") for bg in cam.data.background_images}
        assert slots == {"bimloc_photo", "bimloc_vp"}
        assert cam.data.show_background_images
    report = json.loads((out / "report.json").read_text())
    assert len(report["frames"]) == 4
    for key in ("delta_d_px_before", "delta_vp_deg_after", "delta_theta_deg_before", "ms", "flagged"):
        assert key in report["frames"][0]
    refined_traj = read_tum(out / "refined.txt")
    assert len(refined_traj) == 4
    # COLMAP round trip: same camera, same poses
    cam = read_colmap_camera(out / "colmap")
    assert (cam.width, cam.height) == (640, 480) and abs(cam.cx - INTR.cx) < 1e-9
    images = read_colmap_images(out / "colmap")
    for (_, T), T_ref in zip(images, refined_traj.poses, strict=True):
        assert np.allclose(T, T_ref, atol=1e-7)
    # the refined poses are not worse than the rough ones
    rough = read_tum(seq["dir"] / "rough.txt")
    err_r = np.linalg.norm(rough.positions - seq["gt"][:, :3, 3], axis=1)
    err_f = np.linalg.norm(refined_traj.positions - seq["gt"][:, :3, 3], axis=1)
    assert np.median(err_f) <= np.median(err_r) + 0.01


def test_refine_poses_reports_bad_input_and_leaves_scene(bpy_scene, tmp_path):
    import bpy

    with pytest.raises(RuntimeError, match="does not exist"):  # bpy.ops raises on an ERROR report
        bpy.ops.bimloc.refine_poses(model_path=str(tmp_path / "missing.ifc"), frames_dir=str(tmp_path),
                                    poses_path=str(tmp_path / "none.txt"),
                                    intrinsics_path=str(tmp_path / "k.json"))
    assert "Refined" not in bpy.data.collections


def test_render_keyframes_operator_fast(bpy_scene, duplex_sequence, tmp_path):
    import bpy

    seq = duplex_sequence
    r = bpy.ops.bimloc.render_keyframes(model_path=str(seq["model"]),
                                        poses_path=str(seq["dir"] / "rough.txt"),
                                        intrinsics_path=str(seq["dir"] / "K.json"), out_dir=str(tmp_path),
                                        engine="fast")
    assert r == {"FINISHED"}
    stem = f"{seq['ts'][0]:.6f}"
    depth = cv2.imread(str(tmp_path / f"{stem}_depth.png"), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16 and depth.shape == (480, 640) and (depth > 0).mean() > 0.9
    for suffix in ("", "_normal", "_element", "_edges"):
        assert (tmp_path / f"{stem}{suffix}.png").is_file()
    edges = cv2.imread(str(tmp_path / f"{stem}_edges.png"), cv2.IMREAD_GRAYSCALE)
    assert 0.001 < (edges > 0).mean() < 0.2
