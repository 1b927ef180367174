"""Blender: the fixed camera with its frame as background, batch-mapped tracks as keyframed objects, and
the live operator's step moving objects in a running scene."""

import math

import cv2
import numpy as np
import pytest

from bimloc_addon.camera import Intrinsics
from bimloc_addon.formats.camera_file import FixedCamera, write_camera_file
from bimloc_addon.formats.detections import DetectionSet, FrameDetections, write_coco
from bimloc_addon.mapping.footprints import Footprints
from bimloc_addon.mapping.place import footprint_boxes
from bimloc_addon.transforms import pose_from_yaw_pitch_roll

pytestmark = pytest.mark.blender

N_FRAMES = 5
PERSON = Footprints()["person"]


@pytest.fixture
def footage(tmp_path):
    """A distorted CCTV camera, 5 frames of two walking people (COCO boxes) and the frames as images."""
    intr = Intrinsics.from_fov(960, 540, 47.0, model="opencv", coeffs=(-0.15, 0.04, 0, 0, 0))
    T = pose_from_yaw_pitch_roll([0.0, 0.0, 1.87], 0.0, math.radians(-22), 0.0)
    write_camera_file(tmp_path / "camera.json", FixedCamera(intr, T, "cctv"))
    (tmp_path / "frames").mkdir()
    frames, truth = [], []
    for f in range(N_FRAMES):
        xy = np.array([[3.0 + 0.2 * f, -0.5], [5.0, 0.8 - 0.1 * f]])
        truth.append(xy)
        frames.append(
            FrameDetections(
                f, footprint_boxes(intr, T, xy, 0.0, PERSON), ["person", "person"], None, None, 0.1 * f
            )
        )
        cv2.imwrite(str(tmp_path / "frames" / f"{f:04d}.png"), np.full((540, 960, 3), 30 * f, np.uint8))
    write_coco(tmp_path / "det.json", DetectionSet(frames, 960, 540))
    return tmp_path, T, np.array(truth)


def _configure(scene, folder, **extra):
    s = scene.bimloc_objects
    s.camera_path = str(folder / "camera.json")
    s.detections = str(folder / "det.json")
    s.frames_path = str(folder / "frames")
    s.smoothing = 1.0
    s.output_path = str(folder / "objects.csv")
    for k, v in extra.items():
        setattr(s, k, v)
    return s


def test_setup_fixed_camera_with_frame_background(bpy_scene, addon, footage):
    import bpy

    folder, T, _ = footage
    _configure(bpy_scene, folder)
    assert bpy.ops.bimloc.setup_fixed_camera() == {"FINISHED"}
    cam = bpy_scene.camera
    assert cam.name == "cctv" and bpy_scene.render.resolution_x == 960
    pose = addon.operators.convert.pose_from_blender_matrix(cam.matrix_world, bpy_scene)
    assert np.abs(pose - T).max() < 1e-5
    bg = cam.data.background_images[0]
    assert bg.image is not None and bg.image.filepath.endswith("0000.png")
    # The numbered frames play as a sequence that follows the scene frame.
    assert bg.image.source == "SEQUENCE" and bg.image_user.frame_duration == N_FRAMES
    assert bg.image_user.frame_start == bpy_scene.frame_start


def test_map_objects_keyframes_every_track(bpy_scene, footage):
    import bpy

    folder, _, truth = footage
    _configure(bpy_scene, folder)
    n_before = len(bpy.data.objects)
    assert bpy.ops.bimloc.map_objects() == {"FINISHED"}
    objs = [o for o in bpy.data.collections["Detected Objects"].objects]
    assert len(objs) == 2 and len(bpy.data.objects) == n_before + 2
    assert all(o.animation_data is not None and o.animation_data.action is not None for o in objs)
    start = bpy_scene.frame_start
    for f in range(N_FRAMES):  # the keyframes replay every frame's positions
        bpy_scene.frame_set(start + f)
        got = sorted(tuple(o.matrix_world.translation)[:2] for o in objs)
        want = sorted(map(tuple, truth[f]))
        assert np.abs(np.array(got) - np.array(want)).max() < 0.01
    assert (folder / "objects.csv").read_text().startswith("frame,timestamp,track_id,class,x,y,z,error_m")


def test_map_objects_bad_input_leaves_scene_unchanged(bpy_scene, footage):
    import bpy

    folder, _, _ = footage
    _configure(bpy_scene, folder, detections=str(folder / "missing.json"))
    n = len(bpy.data.objects)
    with pytest.raises(RuntimeError, match="missing.json"):
        bpy.ops.bimloc.map_objects()
    assert len(bpy.data.objects) == n and "Detected Objects" not in bpy_scene.collection.children


def test_live_step_updates_objects_in_a_running_scene(bpy_scene, addon, footage):
    import bpy

    folder, _, truth = footage
    _configure(bpy_scene, folder)
    assert bpy.ops.bimloc.live_objects() == {"FINISHED"}  # no window: the session waits for steps
    live = addon.operators.live_objects.live_session(bpy_scene)
    assert live is not None
    assert live.step()  # frame 0 arrives: two objects appear at their places
    objs = list(bpy.data.collections["Detected Objects"].objects)
    assert len(objs) == 2
    first = {o["bimloc_track_id"]: np.array(o.location) for o in objs}
    assert bpy.ops.bimloc.live_objects_step() == {"FINISHED"}  # frame 1 through the operator
    moved = {o["bimloc_track_id"]: np.array(o.location) for o in objs}
    step = np.linalg.norm(np.array([moved[k] - first[k] for k in first])[:, :2], axis=1)
    assert np.allclose(sorted(step), [0.1, 0.2], atol=0.01)  # one walks 0.2 m per frame, the other 0.1 m
    assert bpy_scene.frame_current == bpy_scene.frame_start + 1
    while live.step():
        pass
    assert live_session_gone(addon, bpy_scene)
    got = sorted(tuple(np.array(o.location)[:2]) for o in objs)
    assert np.abs(np.array(got) - np.array(sorted(map(tuple, truth[-1])))).max() < 0.01
    assert (folder / "objects.csv").is_file()
    assert bpy_scene.bimloc_steps.objects.state == "DONE"


def live_session_gone(addon, scene) -> bool:
    return addon.operators.live_objects.live_session(scene) is None


def test_tracks_show_the_asset_the_user_picked(bpy_scene, addon, footage):
    import bpy

    folder, _, _ = footage
    v, f = addon.operators.objects.cylinder_arrays(0.3, 1.0, 8)
    asset = bpy.data.objects.new("Mannequin", addon.operators.convert.mesh_from_arrays("mannequin", v, f))
    _configure(bpy_scene, folder, asset=asset, output_path="")
    assert bpy.ops.bimloc.map_objects() == {"FINISHED"}
    objs = list(bpy.data.collections["Detected Objects"].objects)
    assert len(objs) == 2 and all(o.data == asset.data for o in objs)
    assert {o["bimloc_class"] for o in objs} == {"person"} and not (folder / "objects.csv").exists()


def test_fixed_camera_pose_from_points_picked_in_the_bim(bpy_scene, addon, footage):
    """No pose in CAMERA.json: empties placed on surveyed BIM points, each with the pixel clicked in the
    image (u_px, v_px), give it by solvePnP."""
    import json

    import bpy

    folder, T, _ = footage
    d = json.loads((folder / "camera.json").read_text())
    del d["T_wc"], d["position"]
    (folder / "camera.json").write_text(json.dumps(d))
    from bimloc_addon.formats.camera_file import read_camera_file

    intr = read_camera_file(folder / "camera.json").intrinsics
    coll = bpy.data.collections.new("Survey Points")
    bpy_scene.collection.children.link(coll)
    for k, (x, y) in enumerate([(3, -1), (3, 1), (5, -1.2), (5, 1.2), (7, 0), (4, 0)]):
        px, _ = intr.project_world(T, np.array([[x, y, 0.0]]))
        empty = bpy.data.objects.new(f"P{k}", None)
        empty.location = (x, y, 0.0)
        empty["u_px"], empty["v_px"] = float(px[0, 0]), float(px[0, 1])
        coll.objects.link(empty)
    _configure(bpy_scene, folder)
    assert bpy.ops.bimloc.setup_fixed_camera() == {"FINISHED"}
    pose = addon.operators.convert.pose_from_blender_matrix(bpy_scene.camera.matrix_world, bpy_scene)
    assert np.abs(pose[:3, 3] - T[:3, 3]).max() < 1e-3


def test_live_objects_with_broken_detections_reports_and_adds_nothing(bpy_scene, addon, footage):
    """Detections that are not UTF-8 JSON: the live operator reports the file, starts no session and
    adds nothing to the scene."""
    import bpy

    folder, _, _ = footage
    (folder / "bad.json").write_bytes(b'{"images": [\xff\xfe]}')
    _configure(bpy_scene, folder, detections=str(folder / "bad.json"))
    n = len(bpy.data.objects)
    with pytest.raises(RuntimeError, match=r"bad\.json") as info:
        bpy.ops.bimloc.live_objects()
    assert "Traceback" not in str(info.value)
    assert len(bpy.data.objects) == n and "Detected Objects" not in bpy_scene.collection.children
    assert addon.operators.live_objects.live_session(bpy_scene) is None
