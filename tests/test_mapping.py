"""Object placement from a fixed camera: the paper's CCTV geometry with and without lens distortion,
footprint offsets, skipped boxes, floors from slabs, corrections, solvePnP, tracking and the CLI."""

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from bimloc_addon.camera import Intrinsics
from bimloc_addon.errors import GeometryError, InputError
from bimloc_addon.formats.camera_file import FixedCamera, write_camera_file
from bimloc_addon.formats.detections import DetectionSet, FrameDetections, write_coco
from bimloc_addon.mapping.calibration import pose_from_floor_points, read_points
from bimloc_addon.mapping.correction import cross_validated_error, fit_correction, select_correction
from bimloc_addon.mapping.evaluate import error_table
from bimloc_addon.mapping.floor import PlaneFloor, SlabFloor, load_floor
from bimloc_addon.mapping.footprints import Footprints, read_classes
from bimloc_addon.mapping.pipeline import ObjectPlacer, read_objects_csv
from bimloc_addon.mapping.place import NO_FLOOR, OK, OUTSIDE, ObjectMapper, cylinder_boxes, footprint_boxes
from bimloc_addon.mapping.tracking import IouTracker, gated_assignment, iou_matrix, linear_assignment
from bimloc_addon.transforms import pose_from_yaw_pitch_roll

ROOT = Path(__file__).resolve().parent.parent
PERSON = Footprints()["person"]  # feet 0.34 m across, shoulders 0.44 m at 1.5 m
DISTORTION = (
    -0.18,
    0.06,
    0.0005,
    -0.0004,
    0.0,
)  # barrel distortion of a wide CCTV lens: ~60 px at the corners


def place_objects(*args) -> subprocess.CompletedProcess:
    """Run the ``place-objects`` command in a fresh Python."""
    return subprocess.run(
        [sys.executable, "-m", "bimloc_addon", "place-objects", *args],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )


def cctv_camera(distorted: bool, yaw_deg: float = 20.0):
    """The paper's camera: 1920x1080, HFOV 47 deg, 1.87 m high, pitched down 22 deg."""
    intr = Intrinsics.from_fov(
        1920, 1080, 47.0, model="opencv" if distorted else "none", coeffs=DISTORTION if distorted else ()
    )
    T = pose_from_yaw_pitch_roll(
        [0.5, -0.3, 1.87], math.radians(yaw_deg), math.radians(-22.0), math.radians(0.7)
    )
    return intr, T


def floor_grid(T, yaw_deg: float = 20.0, start_m: float = 3.0):
    """The surveyed grid: 7 x 4 points 60 cm apart on the floor in front of the camera (BIM x, y)."""
    a = math.radians(yaw_deg)
    fwd, left = np.array([math.cos(a), math.sin(a)]), np.array([-math.sin(a), math.cos(a)])
    i, j = np.meshgrid(np.arange(7), np.arange(4), indexing="ij")
    along = start_m + 0.6 * i.ravel()
    across = 0.6 * (j.ravel() - 1.5)
    return T[:3, 3][:2] + along[:, None] * fwd + across[:, None] * left


def people_boxes(intr, T, xy, rng, noise_px=0.5):
    """Boxes of people (the default person footprint) standing at ``xy``, with pixel noise on each edge."""
    boxes = footprint_boxes(intr, T, xy, 0.0, PERSON)
    return boxes + rng.normal(0.0, noise_px, boxes.shape)


@pytest.mark.parametrize("distorted", [False, True], ids=["pinhole", "distorted"])
def test_cctv_scene_meets_the_table_thresholds(distorted):
    intr, T = cctv_camera(distorted)
    xy = floor_grid(T)
    rng = np.random.default_rng(7)
    est, front, true, dist = [], [], [], []
    mapper = ObjectMapper(intr, T, PlaneFloor(0.0))
    for _ in range(10):  # ten frames of people on the 28 grid points
        boxes = people_boxes(intr, T, xy, rng)
        pl = mapper.place(boxes, ["person"] * len(xy))
        assert pl.ok.all()
        est.append(pl.positions[:, :2])
        front.append(pl.front[:, :2])
        true.append(xy)
        dist.append(pl.distance_m)
    est, front, true, dist = np.vstack(est), np.vstack(front), np.vstack(true), np.concatenate(dist)
    table = error_table(est, true, dist)
    # 0.5 px box noise is ~5 mm at the far row (7 m: 1 px ~ 1.3 cm along the view): the goal is 2 cm.
    assert table["total"]["mean_x"] < 0.02 and table["total"]["mean_y"] < 0.02
    assert table["far"]["mean_x"] < 0.02 and table["far"]["mean_y"] < 0.02
    assert table["near"]["n"] + table["medium"]["n"] + table["far"]["n"] == len(est)
    # The paper's reference point (box bottom centre on the floor) is half a person's width short.
    naive = error_table(front, true, dist)["total"]
    assert naive["mean_xy"] > 0.15
    # The reported uncertainty covers the real error (radius uncertainty dominates: 0.2 x 0.17 m).
    assert 0.03 < np.nanmean(mapper.place(people_boxes(intr, T, xy, rng), ["person"] * 28).error_m) < 0.1


def test_ignoring_distortion_costs_accuracy():
    """The same boxes mapped with a pinhole model (the paper's virtual camera) are centimetres off."""
    intr, T = cctv_camera(True)
    xy = floor_grid(T)
    boxes = people_boxes(intr, T, xy, np.random.default_rng(0), noise_px=0.0)
    good = ObjectMapper(intr, T).place(boxes, ["person"] * 28)
    wrong = ObjectMapper(intr.pinhole(), T).place(boxes, ["person"] * 28)
    e_good = np.linalg.norm(good.positions[:, :2] - xy, axis=1).mean()
    e_wrong = np.linalg.norm(wrong.positions[:, :2] - xy, axis=1)[wrong.ok].mean()
    assert e_good < 0.002 and e_wrong > 10 * e_good


def test_footprint_per_class_and_classes_file(tmp_path):
    intr, T = cctv_camera(True)
    xy = floor_grid(T)[:5]
    cones = cylinder_boxes(intr, T, xy, 0.0, 0.18, 0.7, top_radius=0.03)  # traffic cones: frustums
    pl = ObjectMapper(intr, T).place(cones, ["traffic cone"] * 5)  # the built-in cone footprint
    assert np.abs(pl.positions[:, :2] - xy).max() < 0.003
    boxes = cylinder_boxes(intr, T, xy, 0.0, 0.4, 0.9)
    (tmp_path / "classes.json").write_text(
        json.dumps(
            {"bin": {"radius_m": 0.4, "height_m": 0.9, "colour": "red"}, "_note": "unknown keys ignored"}
        )
    )
    fp = read_classes(tmp_path / "classes.json")
    assert fp["bin"].top_radius == 0.4 and fp["person"] == PERSON
    pl = ObjectMapper(intr, T, footprints=fp).place(boxes, ["bin"] * 5)
    assert np.abs(pl.positions[:, :2] - xy).max() < 0.003
    # The default footprint (r 0.2 m) for the same boxes puts the centres 0.2 m short along the view.
    wrong = ObjectMapper(intr, T, footprints=Footprints()).place(boxes, ["unknown"] * 5)
    assert np.abs(wrong.positions[:, :2] - xy).max() > 0.1
    (tmp_path / "bad.json").write_text(json.dumps({"cone": {"radius_m": "wide"}}))
    with pytest.raises(InputError, match=r"bad\.json: class 'cone'"):
        read_classes(tmp_path / "bad.json")


def _quad(x0, x1, y0, y1, z):
    """A horizontal rectangle at height z as two triangles (vertices, faces)."""
    v = np.array([[x0, y0, z], [x1, y0, z], [x1, y1, z], [x0, y1, z]], float)
    return v, np.array([[0, 1, 2], [0, 2, 3]])


def test_outside_and_never_meeting_boxes_are_reported_and_skipped():
    intr, T = cctv_camera(False, yaw_deg=0.0)
    xy = np.array([[3.5, 0.0], [4.5, 0.5], [7.5, 0.0]])
    boxes = np.vstack(
        [
            footprint_boxes(intr, T, xy, 0.0, PERSON),
            [2000, 400, 2100, 700],  # right of the image
            [800, 900, 900, 1080],  # bottom edge clipped by the image border
            [900, -300, 950, -100],  # above the image
            [500, 500, 400, 600],  # degenerate (x1 < x0)
        ]
    )
    classes = ["person"] * len(boxes)
    # The model's floor ends 6 m from the camera and there is no fallback: the third person's ray passes it.
    floor = SlabFloor(*_quad(-1.0, 6.0, -4.0, 4.0, 0.0))
    pl = ObjectMapper(intr, T, floor).place(boxes, classes)
    assert list(pl.status) == [OK, OK, NO_FLOOR, OUTSIDE, OUTSIDE, OUTSIDE, OUTSIDE]
    assert np.isnan(pl.positions[2:]).all() and np.abs(pl.positions[:2, :2] - xy[:2]).max() < 1e-3
    placer = ObjectPlacer(ObjectMapper(intr, T, floor))
    res = placer.step(FrameDetections(4, boxes, classes, None, None, 0.16))
    assert len(res.rows) == 2 and [s["index"] for s in res.skipped] == [2, 3, 4, 5, 6]
    assert (
        "never meets the floor" in res.skipped[0]["reason"]
        and "outside the image" in res.skipped[1]["reason"]
    )
    assert {r.track_id for r in res.rows} == {1, 2}


def test_slab_floor_by_raycasting_a_raised_platform():
    """A 15 cm platform: slabs give the right height and position, a plane z = 0 does not."""
    intr, T = cctv_camera(True, yaw_deg=0.0)
    # Floor slab top z = 0 and a platform top z = 0.15 (x 5..7 m).
    (v1, f1), (v2, f2) = _quad(-2, 12, -6, 6, 0.0), _quad(5, 7, -6, 6, 0.15)
    floor = SlabFloor(np.vstack([v1, v2]), np.vstack([f1, f2 + 4]), PlaneFloor(0.0))
    xy = np.array([[6.0, 0.2], [6.3, -0.8], [3.5, 0.0]])
    z = np.array([0.15, 0.15, 0.0])
    boxes = footprint_boxes(intr, T, xy, z, PERSON)
    pl = ObjectMapper(intr, T, floor).place(boxes, ["person"] * 3)
    assert np.abs(pl.positions[:, :2] - xy).max() < 0.005
    assert np.abs(pl.positions[:, 2] - z).max() < 1e-4
    flat = ObjectMapper(intr, T, PlaneFloor(0.0)).place(boxes, ["person"] * 3)
    assert np.abs(flat.positions[:2, :2] - xy[:2]).max() > 0.1  # 15 cm of height error seen at 22 deg


def test_ifc_slab_floor_of_the_cameras_storey(shared_data):
    path = shared_data / "ifc" / "AC20-FZK-Haus.ifc"
    C = np.array([1.0, 1.0, 1.87])
    floor = load_floor(path, C)
    assert "Erdgeschoss" in floor.description and isinstance(floor, SlabFloor)
    intr = Intrinsics.from_fov(640, 360, 47.0)
    T = pose_from_yaw_pitch_roll(C, math.radians(40), math.radians(-22), 0.0)
    xy = np.array([[4.0, 3.0], [6.0, 4.0], [4.5, 4.0]])
    boxes = footprint_boxes(intr, T, xy, 0.0, PERSON)
    pl = ObjectMapper(intr, T, floor).place(boxes, ["person"] * 3)
    assert pl.ok.all() and floor.n_fallback == 0
    assert np.abs(pl.positions[:, :2] - xy).max() < 0.02  # 640 px wide: 1 px ~ 1 cm
    assert np.abs(pl.positions[:, 2]).max() < 1e-3  # the ground-floor slab's top is z = 0


def test_solvepnp_from_the_surveyed_grid_recovers_the_pose(tmp_path):
    intr, T = cctv_camera(True)
    xy = floor_grid(T)
    world = np.column_stack([xy, np.zeros(len(xy))])
    px, _ = intr.project_world(T, world)
    px += np.random.default_rng(2).normal(0, 0.3, px.shape)
    rows = ["name,u_px,v_px,x,y,z,notes"] + [
        f"p{i},{u},{v},{x},{y},0,ok" for i, ((u, v), (x, y)) in enumerate(zip(px, xy, strict=True))
    ]
    (tmp_path / "points.csv").write_text("\n".join(rows) + "\n")
    pts = read_points(tmp_path / "points.csv")
    T_est, rms = pose_from_floor_points(intr, pts.pixels, pts.world)
    assert rms < 0.6
    assert np.abs(T_est[:3, 3] - T[:3, 3]).max() < 0.01
    assert np.degrees(np.arccos(np.clip((np.trace(T_est[:3, :3].T @ T[:3, :3]) - 1) / 2, -1, 1))) < 0.1
    with pytest.raises(GeometryError, match="collinear"):
        pose_from_floor_points(intr, px[::4], world[::4])  # one line of the grid
    with pytest.raises(InputError, match="at least 4"):
        pose_from_floor_points(intr, px[:3], world[:3])
    (tmp_path / "bad.csv").write_text("u_px,v_px,x,y,z\n1,2,3,4,5\n1,2,x,4,5\n")
    with pytest.raises(InputError, match=r"bad\.csv:3"):
        read_points(tmp_path / "bad.csv")


def test_corrections_on_residuals_that_are_not_linear():
    """Estimates with a scale error, a bow (quadratic in range) and noise: each model's held-out error is
    reported; the best one is chosen by it, and its training error flatters it."""
    rng = np.random.default_rng(4)
    true = np.column_stack([rng.uniform(2, 8, 40), rng.uniform(-2, 2, 40)])
    est = true.copy()
    est[:, 0] = 1.04 * true[:, 0] - 0.1 + 0.01 * (true[:, 0] - 5) ** 2
    est[:, 1] = 0.97 * true[:, 1] + 0.05 + 0.004 * true[:, 0] * true[:, 1]
    est += rng.normal(0, 0.01, est.shape)
    c = select_correction(est, true)
    assert set(c.cv_error_m) == {"none", "linear", "homography"}
    assert c.model != "none" and c.cv_error_m[c.model] == min(c.cv_error_m.values())
    assert c.cv_error_m["none"] > 3 * c.cv_error_m[c.model]
    assert c.fit_error_m <= c.cv_error_m[c.model]
    lin = fit_correction("linear", est, true)
    assert 0.9 < lin.params["r2_x"] <= 1 and 0.9 < lin.params["r2_y"] <= 1
    assert lin.params["a_x"] == pytest.approx(1 / 1.04, abs=0.03)
    # Residuals left by the best model are those of the bow and noise, not zero.
    assert 0.005 < c.cv_error_m[c.model] < 0.05
    # On exact data with no systematic error, the identity is kept.
    same = select_correction(true + rng.normal(0, 0.002, true.shape), true)
    assert same.cv_error_m["none"] <= 1.2 * min(same.cv_error_m.values())
    assert np.isfinite(cross_validated_error("homography", est, true, folds=5))


def test_homography_absorbs_a_wrong_camera_tilt():
    intr, T = cctv_camera(True)
    T_wrong = pose_from_yaw_pitch_roll(T[:3, 3], math.radians(20.0), math.radians(-21.0), math.radians(0.7))
    xy = floor_grid(T)
    px, _ = intr.project_world(T, np.column_stack([xy, np.zeros(28)]))
    est = ObjectMapper(intr, T_wrong).floor_points(px)[:, :2]
    assert np.linalg.norm(est - xy, axis=1).mean() > 0.1
    c = select_correction(est, xy)
    assert c.model == "homography" and c.cv_error_m["homography"] < 0.002


def test_linear_assignment_matches_scipy():
    from scipy.optimize import linear_sum_assignment

    rng = np.random.default_rng(5)
    for shape in [(1, 1), (3, 3), (4, 7), (7, 4), (12, 12), (30, 25)]:
        cost = rng.uniform(0, 1, shape)
        pairs = linear_assignment(cost)
        r, c = linear_sum_assignment(cost)
        assert len(pairs) == min(shape)
        assert sum(cost[i, j] for i, j in pairs) == pytest.approx(cost[r, c].sum(), abs=1e-9)


def test_tracks_keep_identities_when_boxes_overlap():
    # Two people side by side move right. The best single pair (track B, box 0) is not part of the best
    # matching: greedy IoU would take it and leave track A unmatched (a new identity);
    # the assignment keeps both.
    prev = np.array([[0, 0, 100, 300], [60, 0, 160, 300]], float)
    moved = np.array([[40, 0, 140, 300], [100, 0, 200, 300]], float)
    iou = iou_matrix(prev, moved)
    assert iou[1, 0] > max(iou[0, 0], iou[1, 1]) and iou[0, 1] == 0
    tracker = IouTracker(iou_min=0.3)
    ids0, _ = tracker.update(0, 0.0, prev, ["person"] * 2, np.array([[1, 0, 0], [2, 0, 0]], float))
    ids1, _ = tracker.update(1, 0.04, moved, ["person"] * 2, np.array([[1.1, 0, 0], [2.1, 0, 0]]))
    assert list(ids1) == list(ids0) and len(tracker.tracks) == 2
    assert gated_assignment(np.array([[0.05]]), 0.1) == []
    # Another class never continues a track.
    ids2, _ = tracker.update(2, 0.08, moved, ["chair", "person"], np.array([[1.1, 0, 0], [2.1, 0, 0]]))
    assert ids2[0] not in ids1 and ids2[1] == ids1[1]


def test_tracker_smooths_noisy_positions():
    rng = np.random.default_rng(6)
    truth = np.column_stack([np.linspace(2, 6, 100), np.full(100, 1.0), np.zeros(100)])
    meas = truth + np.r_[0.03, 0.03, 0][None, :] * rng.normal(size=truth.shape)
    raw, smooth = IouTracker(), IouTracker(alpha=0.3, beta=0.03)
    out_raw, out_s = [], []
    for f in range(100):
        box = np.array([[100 + f, 100, 150 + f, 300]], float)
        ids, p = raw.update(f, f * 0.1, box, ["person"], meas[f : f + 1])
        out_raw.append(p[0])
        ids_s, q = smooth.update(f, f * 0.1, box, ["person"], meas[f : f + 1])
        out_s.append(q[0])
        assert ids[0] == ids_s[0] == 1
    e_raw = np.linalg.norm(np.array(out_raw)[20:, :2] - truth[20:, :2], axis=1).mean()
    e_s = np.linalg.norm(np.array(out_s)[20:, :2] - truth[20:, :2], axis=1).mean()
    assert e_raw == pytest.approx(np.linalg.norm(meas[20:, :2] - truth[20:, :2], axis=1).mean())
    assert e_s < 0.75 * e_raw


def test_place_objects_cli_writes_objects_csv(tmp_path):
    intr, T = cctv_camera(True)
    cam = tmp_path / "camera.json"
    write_camera_file(cam, FixedCamera(intr, T))
    rng = np.random.default_rng(8)
    frames, truth = [], []
    for f in range(6):
        xy = floor_grid(T)[[3, 10, 25]] + [0.05 * f, 0.0]
        truth.append(xy)
        boxes = np.vstack([people_boxes(intr, T, xy, rng, 0.3), [[2500, 10, 2600, 100]]])
        frames.append(FrameDetections(f, boxes, ["person"] * 4, None, None, 0.2 * f))
    write_coco(tmp_path / "det.json", DetectionSet(frames, 1920, 1080))
    out = place_objects(
        "--camera",
        str(cam),
        "--detections",
        str(tmp_path / "det.json"),
        "--out",
        str(tmp_path / "objects.csv"),
    )
    assert out.returncode == 0, out.stderr
    assert "skipped frame 0 box 3" in out.stdout
    header = (tmp_path / "objects.csv").read_text().splitlines()[0]
    assert header == "frame,timestamp,track_id,class,x,y,z,error_m"
    rows = read_objects_csv(tmp_path / "objects.csv")
    assert len(rows) == 18 and {r.track_id for r in rows} == {1, 2, 3}
    est = np.array([r.xyz[:2] for r in rows]).reshape(6, 3, 2)
    assert np.abs(est - np.array(truth)).max() < 0.03
    report = json.loads((tmp_path / "objects.json").read_text())
    assert len(report["skipped"]) == 6 and report["n_skipped"] == 6 and len(report["tracks"]) == 3
    # Without a pose in the camera file, the surveyed points give it.
    d = json.loads(cam.read_text())
    del d["T_wc"], d["position"]
    cam.write_text(json.dumps(d))
    xy = floor_grid(T)
    px, _ = intr.project_world(T, np.column_stack([xy, np.zeros(28)]))
    (tmp_path / "pts.csv").write_text(
        "u_px,v_px,x,y,z\n" + "".join(f"{u},{v},{x},{y},0\n" for (u, v), (x, y) in zip(px, xy, strict=True))
    )
    out = place_objects(
        "--camera",
        str(cam),
        "--detections",
        str(tmp_path / "det.json"),
        "--out",
        str(tmp_path / "o2.csv"),
        "--calibration",
        str(tmp_path / "pts.csv"),
    )
    assert out.returncode == 0, out.stderr
    assert "solvePnP on 28 surveyed points" in out.stdout
    out = place_objects(
        "--camera", str(cam), "--detections", str(tmp_path / "det.json"), "--out", str(tmp_path / "o3.csv")
    )
    assert out.returncode == 1 and "no camera pose" in out.stderr and "Traceback" not in out.stderr


def test_scene_evaluation_paper_vs_ours_on_the_geometric_cctv_scene(tmp_path):
    from bimloc_addon.mapping.evaluate import evaluate_scene
    from bimloc_addon.mapping.geometric_scene import write_geometric_cctv

    write_geometric_cctv(tmp_path, seed=3, n_frames=12)
    ev = evaluate_scene(tmp_path)
    t = ev["tables"]
    ours, paper = t["ours, no correction"], t["paper, no correction"]
    assert ours["total"]["n"] == 72 and all(ours[z]["n"] > 0 for z in ("near", "medium", "far"))
    assert ours["total"]["mean_x"] < 0.02 and ours["total"]["mean_y"] < 0.02
    # The paper's method is a person's base radius short along the view (the camera looks along +X here)
    # and its linear regression absorbs most of that offset, as in the paper.
    assert paper["total"]["mean_x"] > 0.15
    assert t["paper + linear regression"]["total"]["mean_x"] < 0.05
    assert ev["chosen"]["model"] in ("none", "linear", "homography") and "none" in ev["chosen"]["cv_error_m"]


@pytest.mark.blender  # the fixture renders the scene with the bpy module
def test_synthetic_cctv_scene_meets_the_table_thresholds(synth_cctv_small):
    """The rendered synth scene (session fixture from tests/conftest.py)."""
    folder = Path(synth_cctv_small)
    from bimloc_addon.mapping.evaluate import evaluate_scene

    tables = evaluate_scene(folder)["tables"]
    ours, paper = tables["ours, no correction"], tables["paper, no correction"]
    # Rendered scene: distorted lens, people (feet 0.34 m, shoulders 0.44 m) and cones, boxes from their
    # meshes, people cut by the image borders. The goal: <= 2 cm mean on both axes without a regression.
    assert ours["total"]["n"] >= 12
    assert ours["total"]["mean_x"] < 0.02 and ours["total"]["mean_y"] < 0.02
    assert all(ours[z]["mean_x"] < 0.03 and ours[z]["mean_y"] < 0.03 for z in ("near", "medium", "far"))
    assert paper["total"]["mean_x"] > 0.1  # the box's front edge, not the object's centre


def test_place_objects_with_the_hog_detector_on_frames(tmp_path):
    import cv2

    intr, T = cctv_camera(False)
    write_camera_file(tmp_path / "camera.json", FixedCamera(intr.scaled(1 / 3), T))
    (tmp_path / "frames").mkdir()
    for k in range(3):
        cv2.imwrite(str(tmp_path / "frames" / f"{k:03d}.png"), np.full((360, 640, 3), 90, np.uint8))
    out = place_objects(
        "--camera",
        str(tmp_path / "camera.json"),
        "--detections",
        "hog",
        "--video",
        str(tmp_path / "frames"),
        "--out",
        str(tmp_path / "o.csv"),
    )
    assert out.returncode == 0, out.stderr
    assert json.loads((tmp_path / "o.json").read_text())["n_frames"] == 3
    out = place_objects(
        "--camera", str(tmp_path / "camera.json"), "--detections", "hog", "--out", str(tmp_path / "o.csv")
    )
    assert out.returncode == 1 and "--video" in out.stderr


def test_mot_frame_one_is_the_first_video_frame(tmp_path):
    import cv2

    from bimloc_addon.formats.detections import read_mot, write_mot
    from bimloc_addon.mapping.frames import open_frames
    from bimloc_addon.mapping.session import LiveSession

    intr, T = cctv_camera(False)
    xy = floor_grid(T)[:2]
    boxes = footprint_boxes(intr, T, xy, 0.0, PERSON)
    frames = [FrameDetections(f, boxes, ["person"] * 2, None, np.array([7, 8]), None) for f in (1, 2, 3)]
    write_mot(tmp_path / "gt.txt", DetectionSet(frames))
    (tmp_path / "frames").mkdir()
    for k in range(3):
        cv2.imwrite(str(tmp_path / "frames" / f"{k:04d}.png"), np.zeros((108, 192, 3), np.uint8))
    session = LiveSession(
        ObjectPlacer(ObjectMapper(intr, T)), open_frames(tmp_path / "frames"), read_mot(tmp_path / "gt.txt")
    )
    log = session.run()
    assert session.first_frame == 1 and log.n_frames == 3
    assert [r.frame for r in log.rows] == [1, 1, 2, 2, 3, 3] and {r.track_id for r in log.rows} == {7, 8}


def _two_storey_ifc(path):
    """An IFC4 model in metres: storeys at 0 m and 3 m, each with a 0.2 m floor slab (top at the storey)."""
    import ifcopenshell.api.aggregate
    import ifcopenshell.api.context
    import ifcopenshell.api.geometry
    import ifcopenshell.api.project
    import ifcopenshell.api.root
    import ifcopenshell.api.spatial
    import ifcopenshell.api.unit

    api = ifcopenshell.api
    f = api.project.create_file(version="IFC4")
    project = api.root.create_entity(f, ifc_class="IfcProject", name="Two storeys")
    api.unit.assign_unit(f, units=[api.unit.add_si_unit(f, unit_type="LENGTHUNIT")])
    model = api.context.add_context(f, context_type="Model")
    body = api.context.add_context(
        f, context_type="Model", context_identifier="Body", target_view="MODEL_VIEW", parent=model
    )
    site = api.root.create_entity(f, ifc_class="IfcSite", name="Site")
    api.aggregate.assign_object(f, products=[site], relating_object=project)
    building = api.root.create_entity(f, ifc_class="IfcBuilding", name="Building")
    api.aggregate.assign_object(f, products=[building], relating_object=site)
    for name, elevation in (("Ground", 0.0), ("First", 3.0)):
        storey = api.root.create_entity(f, ifc_class="IfcBuildingStorey", name=name)
        storey.Elevation = elevation
        api.aggregate.assign_object(f, products=[storey], relating_object=building)
        slab = api.root.create_entity(f, ifc_class="IfcSlab", name=f"{name} floor")
        outline = [(-2.0, -5.0), (12.0, -5.0), (12.0, 5.0), (-2.0, 5.0)]
        rep = api.geometry.add_slab_representation(f, context=body, depth=0.2, polyline=outline)
        api.geometry.assign_representation(f, product=slab, representation=rep)
        placement = np.eye(4)
        placement[2, 3] = elevation - 0.2
        api.geometry.edit_object_placement(f, product=slab, matrix=placement)
        api.spatial.assign_container(f, products=[slab], relating_structure=storey)
    f.write(str(path))


@pytest.mark.parametrize("storey_z", [0.0, 3.0], ids=["ground", "first"])
def test_ifc_floor_is_the_slab_of_the_cameras_storey(tmp_path, storey_z):
    _two_storey_ifc(tmp_path / "two.ifc")
    intr = Intrinsics.from_fov(960, 540, 47.0, model="opencv", coeffs=DISTORTION)
    T = pose_from_yaw_pitch_roll([0.0, 0.0, storey_z + 1.87], 0.0, math.radians(-22.0), 0.0)
    floor = load_floor(tmp_path / "two.ifc", T[:3, 3])
    assert ("First" if storey_z else "Ground") in floor.description
    xy = np.array([[3.5, -0.5], [5.0, 0.8], [7.0, 0.0]])
    boxes = footprint_boxes(intr, T, xy, storey_z, PERSON)
    pl = ObjectMapper(intr, T, floor).place(boxes, ["person"] * 3)
    assert pl.ok.all() and floor.n_fallback == 0
    assert np.abs(pl.positions[:, 2] - storey_z).max() < 1e-3
    assert np.abs(pl.positions[:, :2] - xy).max() < 0.005


def test_background_reader_gives_the_same_results_and_never_blocks(tmp_path):
    import time

    import cv2

    from bimloc_addon.mapping.frames import open_frames
    from bimloc_addon.mapping.session import NOT_READY, LiveSession

    intr, T = cctv_camera(False)
    xy = floor_grid(T)[:3]
    (tmp_path / "frames").mkdir()
    for k in range(6):
        cv2.imwrite(str(tmp_path / "frames" / f"{k:04d}.png"), np.zeros((54, 96, 3), np.uint8))
    frames = [
        FrameDetections(
            k, footprint_boxes(intr, T, xy + [0.1 * k, 0], 0.0, PERSON), ["person"] * 3, None, None, None
        )
        for k in range(6)
    ]
    dets = DetectionSet(frames, 1920, 1080)

    def slow_detector(image, index, ts):  # a detector that takes 50 ms per frame
        time.sleep(0.05)
        return dets.frames[index]

    fg = LiveSession(ObjectPlacer(ObjectMapper(intr, T)), detections=dets).run()
    bg = LiveSession(
        ObjectPlacer(ObjectMapper(intr, T)),
        open_frames(tmp_path / "frames"),
        detector=slow_detector,
        background=True,
    )
    assert bg.step(block=False) is NOT_READY  # the first detection is still running: the caller goes on
    results = []
    while (r := bg.step(block=False)) is not None:
        if r is not NOT_READY:
            results.append(r)
        time.sleep(0.005)
    assert len(results) == 6 and bg.log.n_frames == 6
    assert np.allclose([r.xyz for r in bg.log.rows], [r.xyz for r in fg.rows])
    assert [r.track_id for r in bg.log.rows] == [r.track_id for r in fg.rows]
    # Stopping ends the reader; errors in the reader reach the caller.
    stopped = LiveSession(
        ObjectPlacer(ObjectMapper(intr, T)),
        open_frames(tmp_path / "frames"),
        detector=slow_detector,
        background=True,
        queue_size=1,
    )
    stopped.stop()
    assert not stopped._thread.is_alive()

    def broken(image, index, ts):
        raise InputError(f"frame {index}: the model failed")

    bad = LiveSession(
        ObjectPlacer(ObjectMapper(intr, T)),
        open_frames(tmp_path / "frames"),
        detector=broken,
        background=True,
    )
    with pytest.raises(InputError, match="frame 0: the model failed"):
        bad.step()


@pytest.mark.parametrize("distorted", [False, True], ids=["pinhole", "distorted"])
def test_boxes_cut_by_the_side_borders_still_place_their_objects(distorted):
    """A person half out of the picture: the box's other side and bottom still give the position."""
    intr, T = cctv_camera(distorted, yaw_deg=0.0)
    # At 3.5, 4.5 and 6 m: the people whose boxes reach 30 % of their width past the left / right border.
    xy = []
    for x in (3.5, 4.5, 6.0):
        ys = np.linspace(-4.0, 4.0, 1601)
        b = footprint_boxes(intr, T, np.column_stack([np.full_like(ys, x), ys]), 0.0, PERSON, samples=90)
        w = b[:, 2] - b[:, 0]
        xy.append((x, ys[np.argmin(np.abs(b[:, 0] + 0.3 * w))]))
        xy.append((x, ys[np.argmin(np.abs(b[:, 2] - intr.width - 0.3 * w))]))
    xy = np.array(xy)
    full = footprint_boxes(intr, T, xy, 0.0, PERSON)
    cut = full.copy()
    cut[:, [0, 2]] = np.clip(cut[:, [0, 2]], 0.0, intr.width)
    assert ((cut[:, 0] == 0) | (cut[:, 2] == intr.width)).all() and not np.allclose(cut, full)
    pl = ObjectMapper(intr, T).place(cut, ["person"] * len(xy))
    assert pl.ok.all()
    assert np.abs(pl.positions[:, :2] - xy).max() < 0.005
    # The cut moved the boxes' centres by 15 % of their widths (tens of pixels).
    assert (np.abs(0.5 * (cut[:, 0] + cut[:, 2]) - 0.5 * (full[:, 0] + full[:, 2])) > 20).all()
    # Cut on both sides: nothing to fit, reported as outside.
    both = ObjectMapper(intr, T).place([[0.0, 100.0, intr.width, 700.0]], ["person"])
    assert list(both.status) == [OUTSIDE]
