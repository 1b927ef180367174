"""Translation from depth by per-direction plane offsets (``vp.depth_planes``) in a box corridor, with
depth rendered from an as-built world the BIM lacks parts of: crates on the floor, a person-sized post and a
suspended ceiling 0.3 m below the BIM's."""

import numpy as np
import pytest

from bimloc_addon.meshes import box_mesh
from bimloc_addon.render.raycast import MeshScene
from bimloc_addon.transforms import pose_from_yaw_pitch_roll
from bimloc_addon.vp.depth_planes import align_planes, depth_points_normals
from tests.test_refine import INTR, corridor_scene


def as_built(bim: MeshScene, extra_boxes) -> MeshScene:
    V, F = [bim.vertices], [bim.faces]
    n = len(bim.vertices)
    for lo, hi in extra_boxes:
        v, f = box_mesh(lo, hi)
        V.append(v)
        F.append(f + n)
        n += len(v)
    return MeshScene(np.vstack(V), np.vstack(F))


CLUTTER = [([4.0, -1.1, 0.0], [4.8, -0.5, 0.7]),  # crates against the left wall
           ([6.5, 0.6, 0.0], [7.1, 1.1, 0.9]),
           ([5.2, 0.1, 0.0], [5.5, 0.4, 1.8]),  # a person
           ([-1.0, -1.2, 2.28], [30.0, 1.2, 2.3])]  # a suspended ceiling, 0.3 m below the BIM's


@pytest.fixture(scope="module")
def scenes():
    bim = corridor_scene()
    return bim, as_built(bim, CLUTTER)


@pytest.mark.parametrize("offset", [(0.2, -0.15, 0.05), (-0.25, 0.1, -0.08), (0.1, 0.25, 0.0)])
def test_plane_offsets_recover_the_translation_despite_clutter_and_ceiling(scenes, offset):
    bim, world = scenes
    T_gt = pose_from_yaw_pitch_roll([2.0, 0.1, 1.5], np.radians(20), np.radians(-8), 0.0)
    depth_mm = np.round(world.render(INTR, T_gt).depth * 1000).astype(np.uint16)
    pts, nrm = depth_points_normals(depth_mm, INTR)
    assert len(pts) > 2000 and np.allclose(np.linalg.norm(nrm, axis=1), 1.0)
    T_rough = T_gt.copy()
    T_rough[:3, 3] += offset
    M = np.eye(3)
    fit = align_planes(bim, M, pts, nrm, T_rough, INTR.scaled(0.25))
    err = fit.T_wc[:3, 3] - T_gt[:3, 3]
    # the walls fix the plan position to millimetres
    assert np.all(np.abs(err[:2]) < 0.01), (err, fit.axes)
    assert fit.axes[0]["used"] and fit.axes[1]["used"]
    # the height: the floor fixes it; the ceiling points would fit the BIM's ceiling 0.3 m lower, never
    # both, so the answer is the floor's or the rough height, never worse than rough
    assert abs(err[2]) <= abs(offset[2]) + 0.005, (err, fit.axes)


def test_a_blank_wall_fixes_one_direction_only(scenes):
    bim, _ = scenes
    T_gt = pose_from_yaw_pitch_roll([3.5, 0.8, 1.5], np.radians(90), 0.0, 0.0)  # facing the side wall
    depth_mm = np.round(bim.render(INTR, T_gt).depth * 1000).astype(np.uint16)
    T_rough = T_gt.copy()
    T_rough[:3, 3] += (0.15, 0.12, 0.0)
    fit = align_planes(bim, np.eye(3), *depth_points_normals(depth_mm, INTR), T_rough, INTR.scaled(0.25))
    err = fit.T_wc[:3, 3] - T_gt[:3, 3]
    assert abs(err[1]) < 0.01  # the wall's normal direction is fixed
    assert not fit.axes[0]["used"] and abs(err[0] - 0.15) < 1e-9  # along the wall: nothing to see, kept
