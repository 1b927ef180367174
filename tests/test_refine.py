"""Pose refinement on a box corridor with ground truth: keyframes are shaded raycast views at the true
pose, rough poses are 2-5 deg / 0.1-0.3 m off (several seeds), degenerate views are built on purpose."""

import numpy as np
import pytest

from bimloc_addon.camera import Intrinsics
from bimloc_addon.meshes import box_mesh as box
from bimloc_addon.render.raycast import MeshScene
from bimloc_addon.render.shade import shaded_image
from bimloc_addon.transforms import pose_from_yaw_pitch_roll, rotation_error_rad, rotvec_to_matrix
from bimloc_addon.vp.refine import Refiner
from bimloc_addon.vp.translation import depth_points

INTR = Intrinsics(640, 480, 525.0, 525.0, 319.5, 239.5)


def corridor_scene() -> MeshScene:
    """A 30 m corridor (2.4 m wide, 2.6 m high) with door frames on both sides, skirting and an end wall."""
    boxes = [
        ([-1, -1.2, -0.2], [30, 1.2, 0]),
        ([-1, -1.2, 2.6], [30, 1.2, 2.8]),
        ([-1, -1.4, 0], [30, -1.2, 2.6]),
        ([-1, 1.2, 0], [30, 1.4, 2.6]),
        ([30, -1.4, 0], [30.2, 1.4, 2.6]),
        ([-1, -1.2, 0], [30, -1.17, 0.1]),
        ([-1, 1.17, 0], [30, 1.2, 0.1]),
    ]
    for x in np.arange(2, 28, 3.1):
        for y0, y1, dx in ((-1.2, -1.1, 0.0), (1.1, 1.2, 1.3)):
            boxes += [
                ([x + dx, y0, 0], [x + dx + 0.08, y1, 2.1]),
                ([x + dx + 0.9, y0, 0], [x + dx + 0.98, y1, 2.1]),
                ([x + dx, y0, 2.02], [x + dx + 0.98, y1, 2.1]),
            ]
    V, F, E = [], [], []
    for i, (lo, hi) in enumerate(boxes):
        v, f = box(lo, hi)
        V.append(v)
        F.append(f + 8 * i)
        E.append(np.full(12, i))
    return MeshScene(np.vstack(V), np.vstack(F), np.concatenate(E))


@pytest.fixture(scope="module")
def refiner():
    return Refiner(corridor_scene(), INTR)


def perturb(T_gt, rng):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    T = T_gt.copy()
    T[:3, :3] = rotvec_to_matrix(axis * np.radians(rng.uniform(2, 5))) @ T_gt[:3, :3]
    dt = rng.normal(size=3)
    T[:3, 3] += dt / np.linalg.norm(dt) * rng.uniform(0.1, 0.3)
    return T


def corridor_pose(i, rng):
    return pose_from_yaw_pitch_roll(
        [1 + 1.7 * i, rng.uniform(-0.6, 0.6), rng.uniform(1.3, 1.7)],
        np.radians(rng.uniform(-35, 35)),
        np.radians(rng.uniform(-10, 5)),
        np.radians(rng.uniform(-3, 3)),
    )


def errors(T_gt, T):
    return np.degrees(rotation_error_rad(T_gt[:3, :3], T[:3, :3])), float(
        np.linalg.norm(T_gt[:3, 3] - T[:3, 3])
    )


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_direct_reaches_ground_truth_from_rough_poses(refiner, seed):
    rng = np.random.default_rng(seed)
    rot, tr, dd, dth = [], [], [], []
    for i in range(8):
        T_gt = corridor_pose(i, rng)
        img = shaded_image(refiner.scene.render(INTR, T_gt))
        T_r = perturb(T_gt, rng)
        res = refiner.refine(img, T_r, float(i))
        assert not res.flagged, res.reason
        r, t = errors(T_gt, res.T_refined)
        r0, t0 = errors(T_gt, T_r)
        rot.append(r)
        tr.append(t)
        b, a = res.agreement_before, res.agreement_after
        dd.append((b["delta_d_px"], a["delta_d_px"]))
        dth.append((b["delta_theta_deg"], a["delta_theta_deg"]))
        assert r < r0 and t < t0 + 0.02  # never worse than rough (translation within 2 cm)
    # synthetic keyframes are exact: rotation to ~0.1 deg, translation to centimetres
    assert np.median(rot) < 0.2 and np.median(tr) < 0.03, (rot, tr)
    # repeated door frames make some edge fits ambiguous: those frames keep their rough translation
    assert np.percentile(rot, 90) < 0.4 and np.percentile(tr, 90) < 0.15, (rot, tr)
    d = np.array([x for x in dd if None not in x])
    assert 1 - d[:, 1].mean() / d[:, 0].mean() > 0.9
    th = np.array([x for x in dth if None not in x])
    assert 1 - th[:, 1].mean() / th[:, 0].mean() > 0.9


def test_depth_icp_recovers_translation(refiner):
    rng = np.random.default_rng(7)
    T_gt = corridor_pose(3, rng)
    view = refiner.scene.render(INTR, T_gt)
    depth_mm = np.round(view.depth * 1000).astype(np.uint16)
    assert len(depth_points(depth_mm, INTR)) > 1000
    T_r = perturb(T_gt, rng)
    res = refiner.refine(shaded_image(view), T_r, depth=depth_mm)
    assert res.stages["translation"]["chosen"].startswith("depth_icp")
    assert errors(T_gt, res.T_refined)[1] < 0.03


def test_a_turn_beyond_the_expected_rough_error_needs_the_bim_s_backing(refiner):
    rng = np.random.default_rng(5)
    T_gt = corridor_pose(4, rng)
    img = shaded_image(refiner.scene.render(INTR, T_gt))
    T_r = perturb(T_gt, rng)
    turn = np.degrees(rotation_error_rad(T_gt[:3, :3], T_r[:3, :3]))
    stages = []
    for expected in (6.0, 0.5):
        refiner.expected_rotation_error_deg = expected
        try:
            res = refiner.refine(img, T_r)
        finally:
            refiner.expected_rotation_error_deg = 6.0
        stages.append(res.stages["rotation"])
        assert not res.flagged and errors(T_gt, res.T_refined)[0] < 0.3
    # within the expected error the turn is taken on the VPs' word; beyond it (here 2-5 deg > 0.5) the
    # BIM's edges must explain the lines better than at the rough rotation, and in this corridor they do
    assert 2 < turn < 5.5 and stages[0]["accepted"] and "bim_cost_before_px" not in stages[0]
    assert stages[1]["accepted"] and stages[1]["bim_cost_after_px"] < stages[1]["bim_cost_before_px"]


def _patch_and_clutter(refiner, seed):
    """A corridor view cut to a 200 x 180 px patch, six bright random lines over it; and its rough pose."""
    import cv2

    rng = np.random.default_rng(seed)
    T_gt = corridor_pose(2 + seed % 5, rng)
    img = shaded_image(refiner.scene.render(INTR, T_gt))
    mask = np.zeros_like(img)
    x0, y0 = rng.integers(0, 440), rng.integers(0, 300)
    mask[y0:y0 + 180, x0:x0 + 200] = 1
    img = (img * mask).astype(np.uint8)
    for _ in range(6):
        p, q = rng.integers(0, [640, 480], size=2), rng.integers(0, [640, 480], size=2)
        cv2.line(img, (int(p[0]), int(p[1])), (int(q[0]), int(q[1])), 255, 3)
    return img, T_gt, perturb(T_gt, rng)


@pytest.mark.parametrize("seed", [4, 25])
def test_a_rotation_on_thin_support_that_leaves_the_lines_unexplained_is_not_taken(refiner, seed,
                                                                                    monkeypatch):
    from bimloc_addon.vp import refine

    img, T_gt, T_r = _patch_and_clutter(refiner, seed)
    res = refiner.refine(img, T_r)
    assert res.flagged and "second direction on" in res.reason and np.array_equal(res.T_refined, T_r)
    monkeypatch.setattr(refine, "THIN_MAX_COST", 1.0)  # taken anyway, it turns the camera further off
    taken = refiner.refine(img, T_r)
    assert not taken.flagged and errors(T_gt, taken.T_refined)[0] > errors(T_gt, T_r)[0] + 0.5


@pytest.mark.parametrize("what", ["blank wall", "black frame"])
def test_degenerate_frames_are_flagged_and_kept(refiner, what):
    rng = np.random.default_rng(11)
    if what == "blank wall":  # 0.4 m from the side wall between doors, looking at it
        T_gt = pose_from_yaw_pitch_roll([3.5, 0.8, 1.5], np.radians(90), 0.0, 0.0)
        img = shaded_image(refiner.scene.render(INTR, T_gt))
    else:
        T_gt = corridor_pose(2, rng)
        img = np.zeros((480, 640), np.uint8)
    T_r = perturb(T_gt, rng)
    res = refiner.refine(img, T_r)
    assert res.flagged and res.reason
    assert np.array_equal(res.T_refined, T_r)


def test_seed_method_reduces_vp_errors(refiner):
    rng = np.random.default_rng(5)
    before, after = [], []
    for i in range(3):
        T_gt = corridor_pose(i + 2, rng)
        img = shaded_image(refiner.scene.render(INTR, T_gt))
        T_r = perturb(T_gt, rng)
        res = refiner.refine(img, T_r, method="seed")
        assert res.steps >= 1
        before.append(res.agreement_before["delta_vp_deg"])
        after.append(res.agreement_after["delta_vp_deg"])
    # the paper stops once the VPs agree to 3% of the image width (~2.1 deg at fx = 525 px)
    tol_deg = np.degrees(np.arctan(0.03 * INTR.width / INTR.fx))
    assert np.mean(after) < np.mean(before) and max(after) < tol_deg + 0.5, (before, after)


def test_sequence_association_and_outputs(refiner, tmp_path):
    """Keyframes by timestamp name: one on a pose, one between two poses (interpolated), one far from
    any pose (skipped); REFINED.txt keeps every rough pose, corrected where a keyframe lies."""
    import cv2

    from bimloc_addon.formats.trajectory import Trajectory, read_tum
    from bimloc_addon.vp.refine_run import RefineRun, list_frames, write_outputs

    rng = np.random.default_rng(21)
    ts = np.array([10.0, 10.2, 10.4, 10.6, 20.0])
    gt = np.array([corridor_pose(i, rng) for i in range(len(ts))])
    for k in (1, 2):  # the interpolated keyframe at 10.3 sits between two close poses
        gt[k] = gt[1].copy()
        gt[k][:3, 3] += [0.05 * (k - 1), 0.0, 0.0]
    rough = np.array([perturb(T, rng) for T in gt])
    rough[2] = rough[1].copy()
    rough[2][:3, 3] += [0.05, 0.0, 0.0]
    frames = tmp_path / "frames"
    frames.mkdir()
    for t, T in ((10.0, gt[0]), (10.3, gt[1]), (15.0, gt[3])):
        cv2.imwrite(str(frames / f"{t:.6f}.png"), shaded_image(refiner.scene.render(INTR, T)))
    run = RefineRun(refiner, list_frames(frames), Trajectory(ts, rough))
    assert run.total == 2 and len(run.skipped) == 1 and run.skipped[0]["timestamp"] == 15.0
    run.run()
    traj, report = write_outputs(run, tmp_path / "refined.txt", tmp_path / "report.json", tmp_path / "colmap")
    out = read_tum(tmp_path / "refined.txt")
    assert np.array_equal(out.timestamps, ts)
    assert errors(gt[0], out.poses[0])[1] < 0.05  # the keyframe on a pose
    for k in (1, 2):  # both neighbours of the interpolated keyframe get its correction
        assert errors(gt[k], out.poses[k])[0] < 0.5 < errors(gt[k], rough[k])[0]
    for k in (3, 4):  # no keyframe: unchanged
        assert np.allclose(out.poses[k], rough[k], atol=1e-9)
    assert report["summary"]["n_skipped"] == 1 and [f["association"] for f in report["frames"]] == [
        "nearest",
        "interpolated",
    ]
