"""Manhattan VPs and VLs: synthetic lines of a known frame, rendered rooms, flags, the BIM's directions,
York Urban ground truth and the detect-vps command."""

import itertools
import json

import numpy as np
import pytest

from bench.bench_vp_detect import perturb, random_room_pose, room_image, vp_errors_deg, yud_images
from bimloc_addon.camera import Intrinsics
from bimloc_addon.cli import main as cli_main
from bimloc_addon.transforms import (
    axis_rotation,
    matrix_to_quat,
    quat_to_matrix,
    rotation_error_rad,
    rotation_from_yaw_pitch_roll,
)
from bimloc_addon.vp import (
    detect_segments,
    estimate_from_pose,
    estimate_prior_free,
    estimate_with_prior,
    rotation_wc_from_manhattan,
)
from bimloc_addon.vp.bim_directions import dominant_directions, predicted_vps
from bimloc_addon.vp.segments import segments_from_endpoints

INTR = Intrinsics(640, 480, 500.0, 500.0, 319.5, 239.5)
MILD = Intrinsics(640, 480, 500.0, 500.0, 319.5, 239.5, "opencv", (-0.05, 0.01, 0.0, 0.0, 0.0))
BARREL = Intrinsics(640, 480, 500.0, 500.0, 319.5, 239.5, "opencv", (-0.28, 0.07, 0.0, 0.0, 0.0))
FISHEYE = Intrinsics(640, 480, 420.0, 420.0, 319.5, 239.5, "fisheye", (0.05, -0.01, 0.0, 0.0))


def random_rotation(rng) -> np.ndarray:
    return quat_to_matrix(rng.normal(size=4))


def manhattan_segments(rng, R_cm, intr=INTR, per_axis=(40, 40, 40), noise_px=0.5, n_outliers=30):
    """Segments of 3D lines along the columns of R_cm (camera frame) 2-10 m ahead, projected with
    ``intr``, endpoints jittered by ``noise_px``; plus random outlier segments. Also returns the true axis
    of each segment (-1 for outliers)."""
    ends, axis = [], []
    for k, count in enumerate(per_axis):
        while sum(a == k for a in axis) < count:
            c = np.array([rng.uniform(-4, 4), rng.uniform(-3, 3), rng.uniform(2, 10)])
            half = R_cm[:, k] * rng.uniform(0.5, 3.0) / 2
            a, b = c - half, c + half
            if min(a[2], b[2]) < 0.5:
                continue
            pa, pb = (intr.K @ a)[:2] / a[2], (intr.K @ b)[:2] / b[2]
            if not all(0 <= p[0] < intr.width and 0 <= p[1] < intr.height for p in (pa, pb)):
                continue
            if np.hypot(*(pb - pa)) < 20:
                continue
            ends.append(np.r_[pa, pb])
            axis.append(k)
    for _ in range(n_outliers):
        p = rng.uniform([0, 0], [intr.width, intr.height])
        ang, length = rng.uniform(0, np.pi), rng.uniform(20, 150)
        ends.append(np.r_[p, p + length * np.array([np.cos(ang), np.sin(ang)])])
        axis.append(-1)
    px = np.array(ends) + rng.normal(scale=noise_px, size=(len(ends), 4))
    return segments_from_endpoints(px, intr), np.array(axis)


def frame_error_deg(R_est, R_true) -> float:
    """Rotation error up to the 24 relabellings of a Manhattan frame (prior-free axes have no names)."""
    best = np.inf
    for p in itertools.permutations(range(3)):
        for s in itertools.product((1.0, -1.0), repeat=3):
            Rp = R_est[:, p] * np.array(s)
            if np.linalg.det(Rp) > 0:
                best = min(best, np.degrees(rotation_error_rad(Rp, R_true)))
    return best


# Endpoint noise sigma (px) on segments of ~40-300 px turns a line by ~2 sigma / L rad; with ~40
# segments per direction the frame is known to ~0.2 deg per px of noise (median; measured 0.19 deg/px
# over 40 frames). The bounds below allow twice that, and the estimator's own 1-sigma must explain the
# error (the median |error| of a 3-D rotation with isotropic sigma is 1.54 sigma).
@pytest.mark.parametrize("noise_px", [0.25, 1.0])
def test_synthetic_frame_error_follows_noise(noise_px):
    rng = np.random.default_rng(int(noise_px * 100))
    free, local, ratio = [], [], []
    for _ in range(12):
        R = random_rotation(rng)
        segs, _ = manhattan_segments(rng, R, noise_px=noise_px)
        res = estimate_prior_free(segs)
        assert res.quality == "ok", res.flag_reason
        free.append(frame_error_deg(res.R_cam_from_manhattan, R))
        res = estimate_with_prior(segs, perturb(R, rng))
        assert res.quality == "ok", res.flag_reason
        local.append(np.degrees(rotation_error_rad(res.R_cam_from_manhattan, R)))
        ratio.append(local[-1] / res.rotation_sigma_deg)
    bound = 0.4 * noise_px + 0.02
    assert np.median(free) < bound and np.median(local) < bound, (free, local)
    assert max(free) < 4 * bound and max(local) < 4 * bound
    assert 0.5 < np.median(ratio) < 3.5


def test_assignment_and_outliers():
    rng = np.random.default_rng(5)
    R = random_rotation(rng)
    segs, truth = manhattan_segments(rng, R, noise_px=0.5)
    res = estimate_with_prior(segs, perturb(R, rng))
    inl = truth >= 0
    assert np.mean(res.assignment[inl] == truth[inl]) > 0.85
    # a random segment passes within the final kernel of some VP only by chance
    assert np.mean(res.assignment[~inl] >= 0) < 0.35
    assert [vp.n_segments for vp in res.vps] == [int(np.sum(res.assignment == k)) for k in range(3)]
    for vp in res.vps:
        assert vp.dir_cam[2] >= 0 and abs(np.linalg.norm(vp.dir_cam) - 1) < 1e-12
        assert 0 < vp.confidence < 1 and vp.sigma_deg < 0.5


def test_vanishing_lines_and_pixels():
    R_wc = rotation_from_yaw_pitch_roll(np.radians(30), np.radians(-5), np.radians(4))
    vps, vls = predicted_vps(R_wc, np.eye(3), INTR)
    for k, vl in enumerate(vls):
        assert abs(vl.a**2 + vl.b**2 - 1) < 1e-12
        for j in vl.axes:
            if vps[j].px is not None:
                assert abs(vl.a * vps[j].px[0] + vl.b * vps[j].px[1] + vl.c) < 1e-6
        assert k not in vl.axes
    # the horizon (the VL of the vertical) turns against the roll: slope = -tan(roll)
    assert vls[2].slope == pytest.approx(-np.tan(np.radians(4)), abs=1e-9)
    # the vertical VP of a camera pitched 5° is 5700 px away (< 10 widths: finite); at 2° it is at infinity
    assert vps[2].px is not None and 5000 < np.hypot(*(vps[2].px - [INTR.cx, INTR.cy])) < 6400
    R_level = rotation_from_yaw_pitch_roll(np.radians(30), np.radians(-2), 0.0)
    assert predicted_vps(R_level, np.eye(3), INTR)[0][2].px is None


def test_detector_matches_analytic_vps_with_a_rotated_building():
    """Lines of a building turned 17° about Z, seen from a rough pose: estimate_from_pose with the
    building's directions returns the camera rotation, and VPs agree with the analytic ones."""
    M = axis_rotation("z", np.radians(17.0))
    R_wc = rotation_from_yaw_pitch_roll(np.radians(50), np.radians(-8), np.radians(2))
    rng = np.random.default_rng(11)
    segs, _ = manhattan_segments(rng, R_wc.T @ M, noise_px=0.3)
    res = estimate_from_pose(segs, perturb(R_wc, rng), M)
    R_est = rotation_wc_from_manhattan(res.R_cam_from_manhattan, M)
    assert np.degrees(rotation_error_rad(R_est, R_wc)) < 0.15
    vps, vls = predicted_vps(R_wc, M, INTR)
    for a, b in zip(res.vps, vps, strict=True):
        assert np.degrees(np.arccos(min(1.0, abs(a.dir_cam @ b.dir_cam)))) < 0.15
    assert abs(np.degrees(np.arctan(res.vls[2].slope) - np.arctan(vls[2].slope))) < 0.15


def test_flags():
    rng = np.random.default_rng(2)
    R = random_rotation(rng)
    prior = perturb(R, rng)
    blank, _ = manhattan_segments(rng, R, per_axis=(2, 2, 0), n_outliers=1)
    res = estimate_with_prior(blank, prior)
    assert res.flagged and "too few line segments" in res.flag_reason
    np.testing.assert_array_equal(res.R_cam_from_manhattan, prior)  # the pose is kept
    wall, _ = manhattan_segments(rng, R, per_axis=(40, 0, 0), n_outliers=5)
    res = estimate_with_prior(wall, prior)
    assert res.flagged and res.flag_code == "one_direction" and "rotation not determined" in res.flag_reason
    clutter, _ = manhattan_segments(rng, R, per_axis=(2, 2, 2), n_outliers=150)
    res = estimate_prior_free(clutter)
    assert res.flagged, (res.quality, [vp.n_segments for vp in res.vps])
    two, _ = manhattan_segments(rng, R, per_axis=(40, 40, 0), n_outliers=10)
    res = estimate_with_prior(two, prior)
    assert res.quality == "weak" and np.degrees(rotation_error_rad(res.R_cam_from_manhattan, R)) < 0.3
    good, _ = manhattan_segments(rng, R)
    assert estimate_with_prior(good, axis_rotation("x", np.radians(40)) @ R).flagged  # no lock 40° away


@pytest.mark.parametrize("intr", [INTR, MILD, BARREL, FISHEYE], ids=["pinhole", "mild", "barrel", "fisheye"])
def test_rendered_rooms_from_a_rough_prior(intr):
    """LSD on rendered (and distorted) tiled rooms, prior 2-5° off: the rotation to ≤ 0.2° median (the
    correction's goal); measured 0.02-0.12° (fisheye 0.03-0.06°, undistorted as an image: 46 px bend)."""
    rng = np.random.default_rng(4)
    errors = []
    for i in range(6):
        T_wc = random_room_pose(rng)
        img = room_image(intr, T_wc, tile_m=(0.5, 4.0)[i % 2], seed=i)
        res = estimate_from_pose(detect_segments(img, intr), perturb(T_wc[:3, :3], rng))
        assert not res.flagged, res.flag_reason
        errors.append(np.degrees(rotation_error_rad(res.R_cam_from_manhattan.T, T_wc[:3, :3])))
    assert np.median(errors) < 0.2 and max(errors) < 0.5, errors


def _boxes(rng, n=20):
    verts, faces = [], []
    quad = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1], [2, 3, 7], [2, 7, 6],
                     [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    for i in range(n):
        lo = rng.uniform(-10, 10, 3)
        hi = lo + rng.uniform([1, 1, 0.2], [12, 12, 3])
        verts.append(np.array(list(itertools.product(*zip(lo, hi, strict=True)))))
        faces.append(quad + 8 * i)
    return np.vstack(verts), np.vstack(faces)


@pytest.mark.parametrize("yaw_deg", [0.0, 17.0, 44.0, -30.0, 89.0])
def test_dominant_directions_of_a_turned_building(yaw_deg):
    V, F = _boxes(np.random.default_rng(0))
    Rz = axis_rotation("z", np.radians(yaw_deg))
    # a pitched roof (30°, a tenth of the area) must not tilt the frame
    roof_v = np.array([[0, 0, 10], [20, 0, 10], [0, 5, 12.9], [20, 5, 12.9]], float)
    V = np.vstack([V, roof_v])
    F = np.vstack([F, len(V) - 4 + np.array([[0, 1, 3], [0, 3, 2]])])
    M = dominant_directions(V @ Rz.T, F)
    expected_heading = (yaw_deg + 45.0) % 90.0 - 45.0  # first column: heading in [-45, 45)
    assert np.degrees(np.arctan2(M[1, 0], M[0, 0])) == pytest.approx(expected_heading, abs=0.01)
    assert M[2, 2] > 0.99999 and np.linalg.det(M) == pytest.approx(1.0)


def test_dominant_directions_of_a_real_ifc(shared_data):
    from bimloc_addon.bim.model import load_model

    v, f, _ = load_model(shared_data / "ifc" / "IfcOpenHouse_IFC4.ifc").combined()
    M = dominant_directions(v, f)  # a house with a pitched roof, walls along the IFC axes
    assert np.degrees(rotation_error_rad(M, np.eye(3))) < 0.1


def test_york_urban_prior_free(shared_data):
    """Prior-free VPs from our LSD segments on the 10 York Urban photos: measured per-VP median 0.52°
    (hand-labelled segments through the same estimator: 0.44°); bound with margin."""
    root = shared_data / "vanishing_points" / "yud_dev"
    intr = Intrinsics(640, 480, 674.918, 674.918, 307.551, 251.454)
    ours, hand = [], []
    for _name, img, gt, _gt_o, lines in yud_images(root):
        res = estimate_prior_free(detect_segments(img, intr))
        assert not res.flagged, res.flag_reason
        ours += vp_errors_deg(res.R_cam_from_manhattan, gt).tolist()
        hand += vp_errors_deg(estimate_prior_free(segments_from_endpoints(lines, intr)).R_cam_from_manhattan,
                              gt).tolist()
    assert len(ours) == 30
    assert np.median(ours) < 1.0 and np.percentile(ours, 90) < 4.0
    assert np.median(hand) < 1.0


def test_detect_vps_command(shared_data, tmp_path):
    img = shared_data / "vanishing_points" / "yud_dev" / "P1020177" / "P1020177.jpg"
    k = tmp_path / "K.json"
    k.write_text(json.dumps({"width": 640, "height": 480, "fx": 674.918, "fy": 674.918, "cx": 307.551,
                             "cy": 251.454, "note": "York Urban"}))
    out = tmp_path / "vps.json"
    assert cli_main(["detect-vps", str(img), "--intrinsics", str(k), "--out", str(out)]) == 0
    data = json.loads(out.read_text())
    assert {"vps", "vls", "n_segments", "ms"} <= set(data)
    assert len(data["vps"]) == 3 and len(data["vls"]) == 3
    assert [set(vp) for vp in data["vps"]] == [{"dir_cam", "px", "confidence", "n_segments"}] * 3
    assert [set(vl) for vl in data["vls"]] == [{"a", "b", "c"}] * 3
    conf = [vp["confidence"] for vp in data["vps"]]
    assert conf == sorted(conf, reverse=True)
    assert set(data["ms"]) == {"lines", "vps"} and data["n_segments"] > 100
    # vls[k] passes through the two finite VPs other than vps[k]
    for k_, vl in enumerate(data["vls"]):
        for j, vp in enumerate(data["vps"]):
            if j != k_ and vp["px"] is not None:
                u, v = vp["px"]
                assert abs(vl["a"] * u + vl["b"] * v + vl["c"]) < 1e-6 * max(1.0, abs(u) + abs(v))
    # with a prior pose (camera-to-world) and the prior Manhattan frame: the local search
    R_cm = np.array(data["R_cam_from_manhattan"])
    M = axis_rotation("z", np.radians(10.0))
    R_wc = M @ R_cm.T
    q = matrix_to_quat(perturb(R_wc, np.random.default_rng(0)))
    m_file = tmp_path / "M.json"
    m_file.write_text(json.dumps({"R": M.tolist()}))
    out2 = tmp_path / "vps2.json"
    pose = "1 2 3 " + " ".join(str(x) for x in q)
    assert cli_main(["detect-vps", str(img), "--intrinsics", str(k), "--prior-pose", pose,
                     "--prior-manhattan", str(m_file), "--out", str(out2)]) == 0
    data2 = json.loads(out2.read_text())
    assert data2["quality"] != "flagged"
    got = np.array([vp["dir_cam"] for vp in data2["vps"]])
    ref = np.array([vp["dir_cam"] for vp in data["vps"]])
    assert np.all(np.abs(got @ ref.T).max(axis=1) > np.cos(np.radians(0.5)))
    # --model: the directions of an IFC whose walls run along its axes (M = I within 0.1°)
    pose0 = "0 0 0 " + " ".join(map(str, matrix_to_quat(perturb(R_cm.T, np.random.default_rng(1)))))
    assert cli_main(["detect-vps", str(img), "--intrinsics", str(k), "--prior-pose", pose0,
                     "--model", str(shared_data / "ifc" / "IfcOpenHouse_IFC4.ifc"), "--out", str(out2)]) == 0
    got = np.array([vp["dir_cam"] for vp in json.loads(out2.read_text())["vps"]])
    assert np.all(np.abs(got @ ref.T).max(axis=1) > np.cos(np.radians(0.5)))
    # bad input: one line, exit 1
    assert cli_main(["detect-vps", str(img), "--intrinsics", str(k), "--prior-pose", "1 2 3",
                     "--out", str(out2)]) == 1
    m_file.write_text("[[1, 0], [0, 1]]")
    assert cli_main(["detect-vps", str(img), "--intrinsics", str(k), "--prior-pose", pose,
                     "--prior-manhattan", str(m_file), "--out", str(out2)]) == 1


def test_vps_from_a_rendered_bim_view_match_the_analytic_ones():
    """A corridor turned 23° about Z, raycast and shaded: the detector on the BIM view agrees with
    VP = K R d from the directions estimated from the same mesh."""
    from bimloc_addon.render.raycast import MeshScene
    from bimloc_addon.render.shade import shaded_image
    from bimloc_addon.transforms import make_pose

    quad = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1], [2, 3, 7], [2, 7, 6],
                     [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    boxes = [((-1, -2, -0.2), (30, 2, 0)), ((-1, -2, 3), (30, 2, 3.2)), ((-1, -2.2, 0), (30, -2, 3)),
             ((-1, 2, 0), (30, 2.2, 3)), ((30, -2, 0), (30.2, 2, 3))]
    boxes += [((x, -2, 0), (x + 0.3, -1.7, 3)) for x in range(2, 30, 4)]  # pilasters
    boxes += [((x, 1.7, 2.2), (x + 1.0, 2.0, 2.4)) for x in range(3, 30, 5)]  # lintels
    verts = np.vstack([np.array(list(itertools.product(*zip(lo, hi, strict=True))), float)
                       for lo, hi in boxes])
    faces = np.vstack([quad + 8 * i for i in range(len(boxes))])
    turn = axis_rotation("z", np.radians(23.0))
    scene = MeshScene(verts @ turn.T, faces, np.repeat(np.arange(len(boxes)), 12))
    M = dominant_directions(scene.vertices, scene.faces)
    assert np.degrees(rotation_error_rad(M, turn)) < 0.05
    rng = np.random.default_rng(3)
    errors = []
    for i in range(3):
        yaw, pitch, roll = np.radians([rng.uniform(-30, 30), rng.uniform(-8, 2), rng.uniform(-4, 4)])
        R_wc = turn @ rotation_from_yaw_pitch_roll(yaw, pitch, roll)
        T_wc = make_pose(R_wc, turn @ np.array([1.0 + 3 * i, rng.uniform(-0.8, 0.8), 1.5]))
        img = shaded_image(scene.render(INTR, T_wc, outputs=("normal",)))
        res = estimate_from_pose(detect_segments(img, INTR), perturb(R_wc, rng), M)
        assert not res.flagged, res.flag_reason
        vps, _ = predicted_vps(R_wc, M, INTR)
        errors += [np.degrees(np.arccos(min(1.0, abs(a.dir_cam @ b.dir_cam))))
                   for a, b in zip(res.vps, vps, strict=True)]
    assert np.median(errors) < 0.1 and max(errors) < 0.3, errors
