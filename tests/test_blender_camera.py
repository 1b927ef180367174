"""The Blender boundary: a Blender camera built from Intrinsics + pose projects like the engine."""

import numpy as np
import pytest

from bimloc_addon.camera import Intrinsics
from bimloc_addon.transforms import look_at

pytestmark = pytest.mark.blender

CASES = [
    Intrinsics(640, 480, 615.0, 615.0, 319.5, 239.5),  # centred
    Intrinsics(640, 480, 600.0, 640.0, 290.0, 260.0),  # fy > fx, principal point off centre
    Intrinsics(1920, 1080, 2207.8, 2150.0, 1000.0, 500.0),  # fx > fy, landscape
    Intrinsics(480, 800, 700.0, 690.0, 250.0, 380.0),  # portrait
]


@pytest.mark.parametrize("intr", CASES, ids=["centred", "fy>fx", "landscape", "portrait"])
def test_blender_camera_projects_like_engine(bpy_scene, addon, intr):
    from bpy_extras.object_utils import world_to_camera_view
    from mathutils import Vector

    convert = addon.operators.convert
    scene = bpy_scene
    T = look_at([2.0, -3.0, 1.6], [5.0, 4.0, 1.2])
    cam = convert.new_camera_object("Cam", intr, T, scene, scene.collection)
    scene.camera = cam
    rng = np.random.default_rng(3)
    # Points spread over the whole image at 1-8 m depth.
    px = np.column_stack([rng.uniform(0, intr.width - 1, 200), rng.uniform(0, intr.height - 1, 200)])
    pts = intr.back_project(px, rng.uniform(1, 8, 200)) @ T[:3, :3].T + T[:3, 3]
    engine_px, ok = intr.project_world(T, pts)
    assert ok.all() and np.abs(engine_px - px).max() < 1e-6
    blender_px = []
    for p in pts:
        ndc = world_to_camera_view(scene, cam, Vector(p.tolist()))
        blender_px.append((ndc.x * intr.width - 0.5, (1.0 - ndc.y) * intr.height - 0.5))
    err = np.abs(np.array(blender_px) - engine_px).max()
    assert err < 0.01, f"max difference {err:.4f} px"
    back = convert.intrinsics_from_camera(cam.data, scene)
    for name in ("fx", "fy", "cx", "cy"):
        assert getattr(back, name) == pytest.approx(getattr(intr, name), abs=1e-3)
    pose = convert.pose_from_blender_matrix(cam.matrix_world, scene)
    assert np.abs(pose - T).max() < 1e-6


def test_false_origin_keeps_precision(bpy_scene, addon):
    convert = addon.operators.convert
    origin = np.array([458_123.25, 5_438_901.5, 112.0])
    convert.set_false_origin(bpy_scene, origin)
    T = look_at(origin + [1.234567, 2.345678, 1.5], origin + [5.0, 2.0, 1.5])
    intr = Intrinsics(640, 480, 600, 600, 320, 240)
    cam = convert.new_camera_object("Geo", intr, T, bpy_scene, bpy_scene.collection)
    assert np.abs(np.array(cam.matrix_world.translation) - (T[:3, 3] - origin)).max() < 1e-6
    back = convert.pose_from_blender_matrix(cam.matrix_world, bpy_scene)
    assert np.abs(back[:3, 3] - T[:3, 3]).max() < 1e-6


def test_add_camera_operator(bpy_scene, tmp_path):
    import bpy

    from bimloc_addon.formats.intrinsics import write_intrinsics

    path = tmp_path / "k.json"
    write_intrinsics(path, Intrinsics(800, 600, 650, 650, 400, 300))
    assert bpy.ops.bimloc.add_camera(intrinsics_path=str(path), location=(1, 2, 3)) == {"FINISHED"}
    cam = bpy_scene.camera
    assert tuple(round(v, 6) for v in cam.matrix_world.translation) == (1, 2, 3)
    assert bpy_scene.render.resolution_x == 800
    # Default rotation: a level camera looking along +X; Blender's camera looks down its -Z.
    assert np.allclose(np.array(cam.matrix_world)[:3, 2], [-1, 0, 0], atol=1e-6)
    n_objects = len(bpy.data.objects)
    with pytest.raises(RuntimeError, match="does not exist"):
        bpy.ops.bimloc.add_camera(intrinsics_path=str(tmp_path / "nope.json"))
    assert len(bpy.data.objects) == n_objects
