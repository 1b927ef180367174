"""Blender: keyframe cameras from a video, posed from an (aligned) trajectory, with the photo behind."""

import json

import numpy as np
import pytest

from bimloc_addon.formats.trajectory import Trajectory, write_tum
from bimloc_addon.transforms import axis_rotation, look_at, make_pose

pytestmark = pytest.mark.blender


def test_video_keyframes_follow_the_aligned_trajectory(bpy_scene, addon, tmp_path):
    import bpy
    import cv2

    ts = 50.0 + np.arange(60) * 0.1
    poses = np.array([look_at([0.2 * k, 0.0, 1.5], [0.2 * k + 5, 1.0, 1.5]) for k in range(60)])
    write_tum(tmp_path / "walk.txt", Trajectory(ts, poses))
    assert bpy.ops.bimloc.import_trajectory(filepath=str(tmp_path / "walk.txt")) == {"FINISHED"}
    root = bpy.data.objects["walk root"]
    T = make_pose(axis_rotation("z", 0.3), [5.0, 2.0, 0.0])
    addon.operators.import_cloud.set_transform(root, T, bpy_scene)
    video = tmp_path / "walk.avi"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (64, 48))
    for k in range(45):
        writer.write(np.full((48, 64, 3), 3 * k, np.uint8))
    writer.release()
    bpy.context.view_layer.objects.active = root
    # Video time 0 is trajectory time 50.05 s: between two poses, so interpolated.
    rc = bpy.ops.bimloc.import_keyframes(source=str(video), every_s=1.0, clock_offset_s=50.05)
    assert rc == {"FINISHED"}
    report = json.loads(root["bimloc_keyframe_report"])
    assert report["cameras"] == 5 and report["interpolated"] == 5
    assert report["largest_gap_s"] == pytest.approx(0.05, abs=1e-6)
    convert = addon.operators.convert
    for cam in (o for o in root.children if "photo" in o.name):
        t = cam["bimloc_timestamp"] + 50.05
        x = 0.2 * (t - 50.0) / 0.1
        expected = T @ look_at([x, 0.0, 1.5], [x + 5, 1.0, 1.5])
        got = convert.pose_from_blender_matrix(cam.matrix_world, bpy_scene)
        assert np.abs(got[:3, 3] - expected[:3, 3]).max() < 1e-4
        assert cam.data.background_images[0].image.filepath.endswith(".jpg")
