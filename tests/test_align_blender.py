"""Blender: point-pair picks align a cloud and its trajectory to the BIM; ICP refines; evaluation readout."""

import json

import numpy as np
import pytest

from bimloc_addon import align
from bimloc_addon.formats.clouds import PointCloud, write_cloud
from bimloc_addon.formats.trajectory import Trajectory, write_tum
from bimloc_addon.transforms import axis_rotation, look_at, make_pose, rotation_angle

pytestmark = pytest.mark.blender

# The BIM: a 6 x 4 x 3 m room with a pillar (triangles), and a SLAM cloud of it in another frame.
T_TRUE = make_pose(axis_rotation("z", 0.6), [2.0, -1.0, 0.3])  # SLAM -> BIM


def room_mesh():
    boxes = [((0, 0, 0), (6, 4, 3)), ((1.5, 1.0, 0), (1.9, 1.4, 3)), ((4.5, 3.0, 0), (6, 4, 1.0))]
    verts, faces, n = [], [], 0
    quads = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    for lo, hi in boxes:
        v = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])],
                     dtype=float)
        verts.append(v)
        faces.append(np.array([(a, b, c) for a, b, c, d in quads] + [(a, c, d) for a, b, c, d in quads]) + n)
        n += 8
    return np.vstack(verts), np.vstack(faces)


@pytest.fixture
def scene_with_cloud(bpy_scene, addon, tmp_path):
    import bpy

    convert = addon.operators.convert
    v, f = room_mesh()
    bim = bpy.data.objects.new("BIM room", convert.mesh_from_arrays("BIM room", v, f))
    bpy_scene.collection.objects.link(bim)
    pts, _ = align.sample_mesh(v, f, spacing_m=0.04, seed=3)
    slam = align.transform_points(np.linalg.inv(T_TRUE), pts)
    write_cloud(tmp_path / "slam.ply", PointCloud(slam))
    bpy.ops.bimloc.import_cloud(filepath=str(tmp_path / "slam.ply"))
    ts = np.arange(30) * 0.2
    poses = np.array([np.linalg.inv(T_TRUE) @ look_at([1 + 0.1 * k, 2.5, 1.5], [5, 2.0, 1.2])
                      for k in range(30)])
    write_tum(tmp_path / "slam.txt", Trajectory(ts, poses))
    write_tum(tmp_path / "gt.txt", Trajectory(ts, T_TRUE @ poses))
    bpy.ops.bimloc.import_trajectory(filepath=str(tmp_path / "slam.txt"), cloud="slam")
    return bpy_scene, bim, bpy.data.objects["slam"], bpy.data.objects["slam root"]


def _pick(role, p):
    import bpy

    rc = bpy.ops.bimloc.add_pick(role=role, location=[float(x) for x in p], use_location=True)
    assert rc == {"FINISHED"}


def test_pairs_then_icp_align_cloud_and_trajectory(scene_with_cloud, addon, tmp_path):
    import bpy

    scene, bim, cloud, root = scene_with_cloud
    rng = np.random.default_rng(4)
    corners = np.array([[0, 0, 0], [6, 0, 3], [6, 4, 0], [0, 4, 3], [1.5, 1.0, 3.0]], float)
    for c in corners:
        _pick("source", align.transform_points(np.linalg.inv(T_TRUE), c) + rng.normal(scale=0.02, size=3))
        _pick("target", c)
    bpy.context.view_layer.objects.active = cloud
    assert bpy.ops.bimloc.align_pairs() == {"FINISHED"}
    T = np.array(cloud["bimloc_transform"]).reshape(4, 4)
    err = np.linalg.inv(T_TRUE) @ T
    assert np.linalg.norm(err[:3, 3]) < 0.06 and np.degrees(rotation_angle(err[:3, :3])) < 1.5
    assert np.allclose(np.array(root["bimloc_transform"]).reshape(4, 4), T)  # the trajectory moved along
    residuals = [o["bimloc_residual_m"] for o in bpy.data.objects if o.get("bimloc_pick_role") == "source"]
    assert len(residuals) == 5 and max(residuals) < 0.08
    # ICP against the selected BIM object
    bim.select_set(True)
    cloud.select_set(True)
    assert bpy.ops.bimloc.align_icp(voxels="0.1,0.04") == {"FINISHED"}
    T = np.array(cloud["bimloc_transform"]).reshape(4, 4)
    err = np.linalg.inv(T_TRUE) @ T
    assert np.linalg.norm(err[:3, 3]) < 0.01 and np.degrees(rotation_angle(err[:3, :3])) < 0.1
    assert cloud["bimloc_align_fitness"] > 0.9
    # The keyframe cameras now sit at the ground-truth poses in the BIM.
    convert = addon.operators.convert
    cam = next(o for o in root.children if "kf" in o.name)
    k = int(round(cam["bimloc_timestamp"] / 0.2))
    gt = T_TRUE @ (np.linalg.inv(T_TRUE) @ look_at([1 + 0.1 * k, 2.5, 1.5], [5, 2.0, 1.2]))
    assert np.abs(convert.pose_from_blender_matrix(cam.matrix_world, scene)[:3, 3] - gt[:3, 3]).max() < 0.01
    # Evaluate the aligned trajectory against the ground truth: the panel reads scene["bimloc_evaluation"].
    bpy.context.view_layer.objects.active = root
    assert bpy.ops.bimloc.evaluate_trajectory(reference_path=str(tmp_path / "gt.txt")) == {"FINISHED"}
    res = json.loads(scene["bimloc_evaluation"])
    assert res["pairs"] == 30 and res["ate_trans_m"]["rmse"] < 0.01


def test_degenerate_picks_refused_scene_unchanged(scene_with_cloud):
    import bpy

    scene, bim, cloud, root = scene_with_cloud
    for x in (0.0, 1.0, 2.0):
        _pick("source", [x, 0, 0])
        _pick("target", [x, 1, 0])
    bpy.context.view_layer.objects.active = cloud
    before = list(cloud["bimloc_transform"])
    with pytest.raises(RuntimeError, match="collinear"):
        bpy.ops.bimloc.align_pairs()
    assert list(cloud["bimloc_transform"]) == before


@pytest.mark.slow
def test_align_without_picks_shows_rivals_and_one_click_chooses(bpy_scene, addon, tmp_path):
    """Two identical rooms: the operator aligns, says it is ambiguous, the panel lists the rival
    alignments with a Use button each, and Use puts the cloud and trajectory where that one says."""
    import bpy

    from tests.test_align_global import two_rooms, walk_and_frame
    from tests.test_panels import _draw

    convert = addon.operators.convert
    b = two_rooms(6.0)
    for cls in ("IfcWall", "IfcSlab", "IfcColumn"):
        sel = b.face_class == cls
        used = np.unique(b.faces[sel])
        remap = np.full(len(b.vertices), -1)
        remap[used] = np.arange(len(used))
        obj = bpy.data.objects.new(cls, convert.mesh_from_arrays(cls, b.vertices[used], remap[b.faces[sel]]))
        obj["ifc_class"] = cls
        bpy_scene.collection.objects.link(obj)
        obj.select_set(True)
    walk, T, src, sensor = walk_and_frame(b, 4)
    write_cloud(tmp_path / "walk.ply", PointCloud(src))
    write_tum(tmp_path / "walk.txt", Trajectory(np.arange(len(sensor), dtype=float),
                                                np.array([make_pose(np.eye(3), p) for p in sensor])))
    bpy.ops.bimloc.import_cloud(filepath=str(tmp_path / "walk.ply"))
    bpy.ops.bimloc.import_trajectory(filepath=str(tmp_path / "walk.txt"), cloud="walk")
    cloud, root = bpy.data.objects["walk"], bpy.data.objects["walk root"]
    for obj in bpy_scene.objects:
        obj.select_set(obj.get("ifc_class") is not None or obj is cloud)
    bpy.context.view_layer.objects.active = cloud
    assert bpy.ops.bimloc.align_global() == {"FINISHED"}
    a = json.loads(bpy_scene["bimloc_alignment"])
    assert a["ambiguous"] and len(a["hypotheses"]) >= 2
    log = _draw(addon.panels.sidebar.BIMLOC_PT_align, bpy.context)
    assert sum(1 for kind, name in log if kind == "operator" and name == "bimloc.align_hypothesis") == \
        len(a["hypotheses"])
    assert any(kind == "label" and text.startswith("AMBIGUOUS") for kind, text in log)
    centre = walk.points.mean(axis=0)

    def err():
        M = np.array(cloud["bimloc_transform"]).reshape(4, 4)
        return np.linalg.norm(align.transform_points(M @ T, centre[None])[0] - centre)

    errs = []
    for k in range(len(a["hypotheses"])):
        assert bpy.ops.bimloc.align_hypothesis(index=k) == {"FINISHED"}
        assert np.allclose(np.array(root["bimloc_transform"]), np.array(cloud["bimloc_transform"]))
        errs.append(err())
    good = int(np.argmin(errs))
    assert errs[good] < 0.05 and max(errs) > 4.0  # one is right, a rival is the other room
    assert bpy.ops.bimloc.align_hypothesis(index=good) == {"FINISHED"} and err() < 0.05
    assert json.loads(bpy_scene["bimloc_alignment"])["chosen"] == good
    with pytest.raises(RuntimeError, match="no alignment #99"):
        bpy.ops.bimloc.align_hypothesis(index=98)


def test_icp_with_a_broken_cloud_file_reports_and_changes_nothing(scene_with_cloud, tmp_path):
    """The cloud file behind the active cloud was replaced by a PLY whose header claims 400 M points:
    ICP reports the file and the header problem; the cloud's transform and the scene stay as they were."""
    import bpy

    scene, bim, cloud, root = scene_with_cloud
    broken = tmp_path / "slam.ply"
    broken.write_bytes(b"ply\nformat binary_little_endian 1.0\nelement vertex 400000000\n"
                       b"property float x\nproperty float y\nproperty float z\nend_header\n" + b"\0" * 12)
    bim.select_set(True)
    bpy.context.view_layer.objects.active = cloud
    before = list(cloud["bimloc_transform"])
    names = sorted(o.name for o in bpy.data.objects)
    with pytest.raises(RuntimeError, match=r"slam\.ply") as info:
        bpy.ops.bimloc.align_icp(voxels="0.1,0.04")
    assert "Traceback" not in str(info.value)
    assert list(cloud["bimloc_transform"]) == before
    assert sorted(o.name for o in bpy.data.objects) == names
