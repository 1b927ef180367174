"""Blender: clouds and trajectories imported as datablocks (points with colours, path, cameras, animation)."""

import numpy as np
import pytest

from bimloc_addon.formats.clouds import PointCloud, write_cloud
from bimloc_addon.formats.trajectory import Trajectory, write_kitti, write_tum
from bimloc_addon.transforms import look_at

pytestmark = pytest.mark.blender


def test_import_cloud_decimates_and_references_file(bpy_scene, addon, tmp_path):
    import bpy

    rng = np.random.default_rng(0)
    pts = rng.uniform(0, 5, (20000, 3))
    colors = np.zeros((20000, 3))
    colors[:, 0] = 1.0
    write_cloud(tmp_path / "room.ply", PointCloud(pts, colors))
    rc = bpy.ops.bimloc.import_cloud(filepath=str(tmp_path / "room.ply"), max_display_points=5000,
                                     point_radius=0.03)
    assert rc == {"FINISHED"}
    obj = bpy.data.objects["room"]
    points_mod = next(m for m in obj.modifiers if m.type == "NODES")  # inputs moved in Blender 5.1
    assert addon.operators.convert.modifier_input(points_mod, "Radius") == pytest.approx(0.03)
    assert obj["bimloc_points_total"] == 20000 and obj["bimloc_points_shown"] == 5000
    assert len(obj.data.vertices) == 5000
    assert obj["bimloc_cloud_path"] == str((tmp_path / "room.ply").resolve())
    assert not obj.data.is_editmode and bpy.data.meshes["room"].library is None
    col = np.empty(5000 * 4, dtype=np.float32)
    obj.data.color_attributes["Col"].data.foreach_get("color_srgb", col)
    assert np.allclose(col.reshape(-1, 4)[:, :3], [1, 0, 0], atol=1 / 255)
    # The modifier turns vertices into points (what the viewport and Cycles draw).
    evaluated = obj.evaluated_get(bpy.context.evaluated_depsgraph_get())
    if hasattr(evaluated, "evaluated_geometry"):  # Blender 4.3+
        assert len(evaluated.evaluated_geometry().pointcloud.points) == 5000
    else:  # 4.2 LTS exposes no evaluated geometry components to Python: check the node that does it
        nodes = next(m for m in obj.modifiers if m.type == "NODES").node_group.nodes
        assert any(n.bl_idname == "GeometryNodeMeshToPoints" for n in nodes)
    assert np.array(obj["bimloc_transform"]).reshape(4, 4).tolist() == np.eye(4).tolist()


def test_georeferenced_las_gets_false_origin(bpy_scene, addon, shared_data):
    import bpy

    from bimloc_addon.formats.clouds import read_cloud

    path = shared_data / "pointclouds" / "simple.las"
    assert bpy.ops.bimloc.import_cloud(filepath=str(path)) == {"FINISHED"}
    obj = bpy.data.objects["simple"]
    origin = addon.operators.convert.false_origin(bpy_scene)
    assert np.abs(origin[:2]).min() > 1e5
    full = read_cloud(path).points
    co = addon.operators.convert.mesh_world_vertices(obj, bpy_scene)
    assert np.abs(np.sort(co[:, 0]) - np.sort(full[:, 0])).max() < 1e-3  # mm, despite float32


def test_bad_cloud_leaves_scene_unchanged(bpy_scene, tmp_path):
    import bpy

    (tmp_path / "bad.xyz").write_text("1 2 3\n4 5\n")
    n = len(bpy.data.objects)
    with pytest.raises(RuntimeError, match="bad.xyz:2"):
        bpy.ops.bimloc.import_cloud(filepath=str(tmp_path / "bad.xyz"))
    assert len(bpy.data.objects) == n


def _walk(n=50):
    ts = 10.0 + np.arange(n) * 0.1
    poses = np.array([look_at([0.1 * k, 0.0, 1.5], [0.1 * k + 5.0, 1.0, 1.5]) for k in range(n)])
    return Trajectory(ts, poses)


def test_import_trajectory_builds_collection(bpy_scene, addon, tmp_path):
    import bpy

    traj = _walk()
    write_tum(tmp_path / "walk.txt", traj)
    assert bpy.ops.bimloc.import_trajectory(filepath=str(tmp_path / "walk.txt"), keyframe_every_s=1.0) == {
        "FINISHED"}
    coll = bpy.data.collections["Trajectory walk"]
    cams = [o for o in coll.objects if o.type == "CAMERA" and "kf" in o.name]
    assert len(cams) == 5  # 4.9 s every 1 s
    convert = addon.operators.convert
    for cam in cams:
        k = int(round((cam["bimloc_timestamp"] - 10.0) / 0.1))
        pose = convert.pose_from_blender_matrix(cam.matrix_world, bpy_scene)
        assert np.abs(pose - traj.poses[k]).max() < 1e-5
    curve = bpy.data.objects["walk path"]
    assert len(curve.data.splines[0].points) == 50
    anim = bpy.data.objects["walk camera"]
    fps = bpy_scene.render.fps / bpy_scene.render.fps_base
    frame = 1 + round(2.0 * fps)  # t = 12.0 s
    bpy_scene.frame_set(frame)
    got = convert.pose_from_blender_matrix(anim.matrix_world, bpy_scene)
    assert np.abs(got[:3, 3] - traj.pose_at(10.0 + (frame - 1) / fps)[0][:3, 3]).max() < 0.02


def test_kitti_with_times_and_extrinsics(bpy_scene, tmp_path):
    import bpy

    from bimloc_addon.formats.extrinsics import Extrinsics, write_extrinsics
    from bimloc_addon.transforms import make_pose

    traj = _walk(20)
    write_kitti(tmp_path / "k.txt", traj, times_path=tmp_path / "times.txt")
    write_extrinsics(tmp_path / "x.json", Extrinsics(camera_to_body=make_pose(np.eye(3), [0, 0, 0.5])))
    assert bpy.ops.bimloc.import_trajectory(filepath=str(tmp_path / "k.txt"), format="kitti",
                                            times_path=str(tmp_path / "times.txt"),
                                            extrinsics_path=str(tmp_path / "x.json"),
                                            keyframe_every_s=0.0) == {"FINISHED"}
    cams = [o for o in bpy.data.collections["Trajectory k"].objects if "kf" in o.name]
    assert len(cams) == 20
    first = min(cams, key=lambda o: o["bimloc_timestamp"])
    expected = (traj.poses[0] @ make_pose(np.eye(3), [0, 0, 0.5]))[:3, 3]
    assert np.allclose(np.array(first.matrix_world.translation), expected, atol=1e-5)


def test_points_render_with_their_colours(bpy_scene, tmp_path):
    """Cycles draws the Mesh-to-Points output with the colour attribute (emission: scans are pre-lit)."""
    import bpy
    import cv2

    rng = np.random.default_rng(1)
    pts = np.column_stack([rng.uniform(-1, 1, (40000, 2)), np.zeros(40000)])
    colors = np.tile([0.0, 0.0, 1.0], (40000, 1))
    write_cloud(tmp_path / "blue.ply", PointCloud(pts, colors))
    bpy.ops.bimloc.import_cloud(filepath=str(tmp_path / "blue.ply"), point_radius=0.02)
    scene = bpy_scene
    cam = bpy.data.objects.new("cam", bpy.data.cameras.new("cam"))
    scene.collection.objects.link(cam)
    cam.location = (0.0, 0.0, 3.0)  # looking down -Z at the points
    r = scene.render
    saved = (r.engine, r.resolution_x, r.resolution_y, r.resolution_percentage, r.filepath,
             scene.view_settings.view_transform, scene.cycles.samples)
    try:
        scene.camera = cam
        r.engine, scene.cycles.samples = "CYCLES", 1
        r.resolution_x, r.resolution_y, r.resolution_percentage = 48, 32, 100
        scene.view_settings.view_transform = "Standard"
        r.filepath = str(tmp_path / "r.png")
        bpy.ops.render.render(write_still=True)
    finally:
        (r.engine, r.resolution_x, r.resolution_y, r.resolution_percentage, r.filepath,
         scene.view_settings.view_transform, scene.cycles.samples) = saved
    bgr = cv2.imread(str(tmp_path / "r.png"))[12:20, 20:28].reshape(-1, 3).mean(axis=0)
    assert bgr[0] > 200 and bgr[1] < 60 and bgr[2] < 60, bgr
