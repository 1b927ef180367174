"""Refinement pieces on a real IFC (IfcOpenHouse, 1,098 triangles) with fast-raycast keyframes at poses
placed inside it: low-contrast line detection, the one-pass visibility and its frustum culling, the
two-way edge score, and the direct refinement end to end (bench/bench_refine_models.py builds the same
keyframes for the five dev IFCs)."""

import numpy as np
import pytest

from bench.bench_refine_models import edge_coverage, errors, interior_poses, intrinsics, look, perturb
from bimloc_addon.bim.model import load_model
from bimloc_addon.render.shade import shaded_image
from bimloc_addon.transforms import make_pose
from bimloc_addon.vp.refine import Refiner
from bimloc_addon.vp.segments import contrast_gain, detect_segments
from bimloc_addon.vp.translation import line_maps, segment_samples, two_way_cost


@pytest.fixture(scope="module")
def house(shared_data):
    refiner = Refiner.from_model(load_model(shared_data / "ifc" / "IfcOpenHouse_IFC4.ifc"), intrinsics())
    refiner.measure_agreement = False
    poses = interior_poses(refiner.scene, 4, seed=3)
    assert len(poses) == 4, "the placer found no free space inside the house"
    rng = np.random.default_rng(5)
    frames = []
    for T in poses:
        shaded = shaded_image(refiner.scene.render(refiner.pin, T, outputs=("normal",)))
        frames.append((T, perturb(T, rng), {lk: look(shaded, lk, rng) for lk in ("as-is", "pale")}))
    return refiner, frames


def test_low_contrast_keyframes_get_their_edges(house):
    refiner, frames = house
    for T, _, imgs in frames:
        pale = imgs["pale"]
        assert contrast_gain(pale) > 2.0  # a fifth of the contrast: detected as low contrast
        plain = detect_segments(pale, refiner.pin, contrast="none")
        auto = detect_segments(pale, refiner.pin)
        assert len(auto) >= max(8, 2 * len(plain)), (len(plain), len(auto))
        assert edge_coverage(refiner, auto, T) > edge_coverage(refiner, plain, T)


def test_contrast_stretch_leaves_york_urban_photos_alone(shared_data):
    import cv2

    photos = sorted((shared_data / "vanishing_points").rglob("*.jpg"))
    if not photos:
        pytest.skip("no York Urban photos in the shared data")
    gains = [contrast_gain(cv2.imread(str(p), cv2.IMREAD_GRAYSCALE)) for p in photos]
    assert gains == [1.0] * len(photos)


def test_one_visibility_pass_agrees_with_the_full_buffer(house):
    refiner, frames = house
    edges = refiner.edges
    for T, _, _ in frames:
        full = edges.view_edges(refiner.pin, T, refiner.scene.render(refiner.pin, T, stride=1), step_px=4.0)
        fast = edges.visible_edges(refiner.pin, T)
        key = {tuple(p) for p in np.round(full.px).astype(int)}
        got = {tuple(p) for p in np.round(fast.px).astype(int)}
        assert len(key - got) <= 0.03 * len(key)
        assert len(got - key) <= 0.25 * len(key)
        # culling keeps every edge the full buffer sees
        assert set(np.unique(full.edge_index)) <= set(edges.cull(refiner.pin, T).tolist())


def test_cull_drops_what_is_behind_the_camera(house):
    refiner, frames = house
    T = frames[0][0]
    kept = refiner.edges.cull(refiner.pin, T)
    turned = make_pose(T[:3, :3] @ np.diag([-1.0, 1.0, -1.0]), T[:3, 3])  # the same spot, looking back
    back = refiner.edges.cull(refiner.pin, turned)
    assert 0 < len(kept) < len(refiner.edges.edges_world)
    assert len(np.intersect1d(kept, back)) < 0.8 * min(len(kept), len(back))


def test_two_way_edge_score_is_lowest_at_the_true_pose(house):
    refiner, frames = house
    from bimloc_addon.vp.manhattan import estimate_from_pose

    for T, _, imgs in frames:
        segs = detect_segments(imgs["as-is"], refiner.pin)
        key = estimate_from_pose(segs, T[:3, :3], refiner.M)
        maps, samples = line_maps(segs, key.assignment), segment_samples(segs, key.assignment)
        pe = refiner.visible_edges(T)
        at_truth = two_way_cost(maps, samples, refiner.edge_axes, pe, refiner.pin, T)[0]
        for axis in range(3):
            moved = T.copy()
            moved[axis, 3] += 0.15
            assert at_truth < two_way_cost(maps, samples, refiner.edge_axes, pe, refiner.pin, moved)[0]


def test_direct_refinement_on_a_real_model(house):
    refiner, frames = house
    rows = []
    for T, T_rough, imgs in frames:
        for lk, img in imgs.items():
            res = refiner.refine(img, T_rough)
            rows.append((*errors(T, T_rough), *errors(T, res.T_refined), res.flagged, lk == "pale"))
    rows = np.array(rows)
    # never worse than rough (0.05 deg / 1 cm slack), most frames refined, rotation errors cut in both
    # looks; translation (pale frames: often kept rough, see BENCHMARKS.md) cut on the as-is frames
    assert np.all(rows[:, 2] <= rows[:, 0] + 0.05) and np.all(rows[:, 3] <= rows[:, 1] + 0.01)
    refined = rows[rows[:, 4] == 0]
    assert len(refined) >= 6
    assert np.median(refined[:, 2]) < 0.5 < np.median(refined[:, 0])
    plain = refined[refined[:, 5] == 0]
    assert np.median(plain[:, 3]) < 0.5 * np.median(plain[:, 1])
