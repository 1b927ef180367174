"""Raycast views of a known box: depth, normals and element ids."""

import numpy as np

from bimloc_addon.camera import Intrinsics
from bimloc_addon.meshes import box_mesh as box
from bimloc_addon.render.raycast import MeshScene
from bimloc_addon.transforms import look_at


def test_depth_normal_element_of_a_wall_far_from_origin():
    offset = np.array([500_000.0, 5_000_000.0, 100.0])  # georeferenced coordinates
    v1, f1 = box([4, -5, 0], [4.2, 5, 3])
    v2, f2 = box([-1, -1, -0.2], [10, 1, 0])
    scene = MeshScene(np.vstack([v1, v2]) + offset, np.vstack([f1, f2 + 8]), np.repeat([7, 9], 12))
    intr = Intrinsics(160, 120, 100, 100, 79.5, 59.5)
    T = look_at(offset + [0, 0, 1.5], offset + [1, 0, 1.5])
    view = scene.render(intr, T)
    c = view.depth[59:61, 79:81]
    assert np.allclose(c, 4.0, atol=1e-3)  # z-depth to the wall face at x = 4
    assert view.element[60, 80] == 7 and view.element[119, 80] == 9  # wall ahead, floor at the bottom
    assert np.allclose(view.normal[60, 80], [-1, 0, 0], atol=1e-5)
    assert np.allclose(view.normal[119, 80], [0, 0, 1], atol=1e-5)
    # z-depth is constant across a fronto-parallel wall; the ray range grows off-axis.
    row = view.depth[30, 20:140]
    assert np.ptp(row[view.element[30, 20:140] == 7]) < 1e-3
    assert view.range[30, 20] > view.depth[30, 20]
