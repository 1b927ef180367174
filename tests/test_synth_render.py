"""render_views (operators/blender_render.py): Blender renders engine meshes where the camera model says,
and removes every datablock it made."""

import cv2
import numpy as np
import pytest

from bimloc_addon.camera import Intrinsics
from bimloc_addon.synth.world import box_mesh
from bimloc_addon.transforms import look_at

pytestmark = pytest.mark.blender


def _counts(bpy):
    kinds = ("objects", "meshes", "materials", "images", "cameras", "lights", "worlds", "scenes")
    return {k: len(getattr(bpy.data, k)) for k in kinds}


@pytest.mark.parametrize("engine", ["workbench", "cycles"])
def test_render_views_draws_a_box_where_the_camera_model_projects_it(addon, tmp_path, engine):
    import importlib

    import bpy

    render = importlib.import_module(addon.__name__ + ".operators.blender_render")
    offset = np.array([600_000.0, 5_300_000.0, 400.0])  # georeferenced coordinates: a false origin is needed
    v_wall, f_wall = box_mesh(offset + [5.0, -5.0, -3.0], offset + [5.2, 5.0, 3.0])
    v_box, f_box = box_mesh(offset + [4.0, 0.2, -0.4], offset + [4.3, 0.8, 0.4])
    meshes = [
        {"name": "wall", "vertices": v_wall, "faces": f_wall, "rgba": (0.9, 0.9, 0.9, 1.0)},
        {"name": "box", "vertices": v_box, "faces": f_box, "rgba": (0.05, 0.05, 0.05, 1.0)},
    ]
    intr = Intrinsics(160, 120, 120.0, 120.0, 83.3, 57.1)
    T = look_at(offset, offset + [1.0, 0.0, 0.0])
    before = _counts(bpy)
    paths = render.render_views(
        meshes,
        intr,
        [T],
        [tmp_path / "view.png"],
        engine=engine,
        samples=4,
        lights=[{"position": offset + [1.0, 0.0, 2.0], "power_w": 500.0}],
        ambient=0.5,
    )
    assert _counts(bpy) == before
    img = cv2.cvtColor(cv2.imread(paths[0]), cv2.COLOR_BGR2GRAY).astype(float)
    corners = np.array([[4.0, y, z] for y in (0.2, 0.8) for z in (-0.4, 0.4)]) + offset
    uv, _ = intr.project_world(T, corners)
    u0, v0 = uv.min(axis=0)
    u1, v1 = uv.max(axis=0)
    dark = (img < 0.5 * np.median(img)).astype(np.uint8)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(dark)
    biggest = 1 + np.argmax(stats[1:, cv2.CC_STAT_AREA])  # the box, not single noisy pixels
    ys, xs = np.nonzero(labels == biggest)
    # Thresholding anti-aliased edge pixels decides each edge to within a pixel; the centre is finer.
    assert abs(xs.min() - u0) <= 1.5 and abs(xs.max() - u1) <= 1.5
    assert abs(ys.min() - v0) <= 1.5 and abs(ys.max() - v1) <= 1.5
    assert abs((xs.min() + xs.max()) / 2 - (u0 + u1) / 2) <= 0.6
    assert abs((ys.min() + ys.max()) / 2 - (v0 + v1) / 2) <= 0.6
