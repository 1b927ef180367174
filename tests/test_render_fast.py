"""Fast BIM views: the adaptive (stride 2) raycast equals casting every pixel, edges, projected feature
edges with occlusion, closest points, and render-keyframes' files."""

import cv2
import numpy as np

from bimloc_addon.camera import Intrinsics
from bimloc_addon.meshes import box_mesh as box
from bimloc_addon.render.edges import EdgeModel, edge_image, feature_edges
from bimloc_addon.render.raycast import MeshScene
from bimloc_addon.transforms import look_at

INTR = Intrinsics(320, 240, 250.0, 250.0, 159.5, 119.5)


def scene_of(boxes):
    V, F, E = [], [], []
    for i, (lo, hi) in enumerate(boxes):
        v, f = box(lo, hi)
        V.append(v)
        F.append(f + 8 * i)
        E.append(np.full(12, i))
    return MeshScene(np.vstack(V), np.vstack(F), np.concatenate(E))


# a room (floor, back wall, side wall) and a pillar in front of the back wall
ROOM = [
    ([-1, -3, -0.2], [8, 3, 0]),
    ([6, -3, 0], [6.2, 3, 3]),
    ([-1, 2.8, 0], [8, 3, 3]),
    ([3, -0.3, 0], [3.3, 0.0, 2.5]),
]
T_VIEW = look_at([0.0, 0.0, 1.4], [6.0, 0.5, 1.2])


def test_adaptive_stride_matches_every_pixel():
    scene = scene_of(ROOM)
    full = scene.render(INTR, T_VIEW, stride=1)
    fast = scene.render(INTR, T_VIEW)
    assert fast.n_rays < 0.5 * full.n_rays
    assert np.array_equal(fast.hit, full.hit)
    assert (fast.element != full.element).mean() < 0.002  # slivers thinner than the stride only
    both = fast.hit & full.hit & (fast.plane == full.plane)
    assert np.abs(fast.depth - full.depth)[both].max() < 1e-4  # exact plane fill (float32)
    assert np.allclose(fast.normal[both], full.normal[both], atol=1e-6)


def test_edge_image_marks_the_pillar_outline():
    scene = scene_of(ROOM)
    view = scene.render(INTR, T_VIEW)
    edges = edge_image(view)
    assert 0.005 < (edges > 0).mean() < 0.1
    # every boundary between the pillar (element 3) and the wall behind is an edge
    pillar = view.element == 3
    boundary = pillar ^ cv2.erode(pillar.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    assert (edges[boundary] > 0).mean() > 0.6


def test_feature_edges_of_a_box_are_its_twelve_edges():
    v, f = box([0, 0, 0], [1, 2, 3])
    e = feature_edges(v, f)
    assert len(e) == 12
    lengths = np.sort(np.linalg.norm(e[:, 1] - e[:, 0], axis=1))
    assert np.allclose(lengths, [1] * 4 + [2] * 4 + [3] * 4)


def test_projected_edges_hide_behind_the_pillar():
    scene = scene_of(ROOM)
    model = EdgeModel(scene)
    view = scene.render(INTR, T_VIEW)
    pe = model.view_edges(INTR, T_VIEW, view)
    assert len(pe) > 50
    # visible samples are not behind the surface the depth buffer shows (silhouettes may see nothing)
    P = (pe.points_world - T_VIEW[:3, 3]) @ T_VIEW[:3, :3]
    u, v = np.round(pe.px).astype(int).T
    buffer = np.where(view.hit[v, u], view.depth[v, u], np.inf)
    assert np.all(P[:, 2] <= buffer * 1.02 + 0.02)
    # the back wall's bottom edge (x = 6, z = 0) is cut where the pillar hides it
    on_back = (np.abs(pe.points_world[:, 0] - 6.0) < 1e-6) & (np.abs(pe.points_world[:, 2]) < 1e-6)
    ys = pe.points_world[on_back, 1]
    assert len(ys) and not np.any((ys > -0.25) & (ys < -0.05))
    raster = pe.raster((INTR.height, INTR.width))
    assert raster.max() == 255


def test_closest_points_on_the_wall():
    scene = scene_of(ROOM)
    q, n = scene.closest_points(np.array([[5.5, 1.0, 1.0]]))
    assert np.allclose(q, [[6.0, 1.0, 1.0]], atol=1e-5) and np.allclose(np.abs(n[0]), [1, 0, 0])


def test_fast_keyframe_files(tmp_path):
    from bimloc_addon.render.keyframes import write_fast_keyframe

    scene = scene_of(ROOM)
    files = write_fast_keyframe(scene, EdgeModel(scene), INTR, T_VIEW, tmp_path, "12.500000")
    depth = cv2.imread(str(tmp_path / files["depth"]), cv2.IMREAD_UNCHANGED)
    ref = scene.render(INTR, T_VIEW)
    assert depth.dtype == np.uint16
    assert np.abs(depth.astype(float) - ref.depth * 1000)[ref.hit].max() <= 0.5
    element = cv2.imread(str(tmp_path / files["element"]), cv2.IMREAD_UNCHANGED)
    assert np.array_equal(element.astype(int) - 1, ref.element)
    normal = cv2.imread(str(tmp_path / files["normal"]))[..., ::-1] / 127.5 - 1.0
    assert np.allclose(normal[ref.hit], ref.normal[ref.hit], atol=0.01)


def test_ray_visibility_agrees_with_the_depth_buffer():
    scene = scene_of(ROOM)
    model = EdgeModel(scene)
    by_buffer = model.view_edges(INTR, T_VIEW, scene.render(INTR, T_VIEW))
    by_rays = model.view_edges(INTR, T_VIEW)
    # they differ only within a pixel of silhouettes and on faces seen edge-on (the pillar's y = 0 face)
    assert abs(len(by_rays) - len(by_buffer)) <= 0.1 * len(by_buffer)
    a = {tuple(np.round(p, 3)) for p in by_buffer.points_world}
    b = {tuple(np.round(p, 3)) for p in by_rays.points_world}
    assert len(a & b) >= 0.9 * len(a)
