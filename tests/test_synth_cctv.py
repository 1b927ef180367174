"""Synthetic CCTV scene: the paper's camera, surveyed floor points, objects and detector boxes agree."""

import csv
import json

import cv2
import numpy as np
import pytest

from bimloc_addon.blender_bridge import blender_tools
from bimloc_addon.formats.camera_file import read_camera_file
from bimloc_addon.formats.detections import read_coco
from bimloc_addon.transforms import yaw_pitch_roll_from_rotation

pytestmark = pytest.mark.blender

TEXT_FILES = (
    "manifest.json",
    "model.ifc",
    "camera.json",
    "rgb.txt",
    "detections_coco.json",
    "objects_gt.csv",
    "floor_points.csv",
)


def _rows(path):
    with open(path, newline="") as fh:
        return list(csv.DictReader(fh))


def test_camera_is_the_papers_and_says_its_fovs_disagree(synth_cctv_small):
    d = synth_cctv_small
    cam = read_camera_file(d / "camera.json")
    yaw, pitch, roll = np.degrees(yaw_pitch_roll_from_rotation(cam.T_wc[:3, :3]))
    assert cam.T_wc[2, 3] == pytest.approx(1.87) and pitch == pytest.approx(-22.0) and abs(roll) < 1e-9
    intr = cam.intrinsics
    assert intr.fx == intr.fy and intr.has_distortion and intr.width / intr.height == pytest.approx(16 / 9)
    assert intr.fov_deg()[0] == pytest.approx(47.0, abs=0.05)
    fov = json.loads((d / "camera.json").read_text())["fov_consistency"]
    assert fov["stated_deg"] == {"hfov": 47.0, "vfov": 27.0, "dfov": 61.0}
    # 2 atan(540 / f) and 2 atan(1101.5 / f) with f = 960 / tan(23.5 deg): not the stated 27 and 61 deg
    assert fov["fov_deg_from_first"]["vfov"] == pytest.approx(27.49, abs=0.01)
    assert fov["fov_deg_from_first"]["dfov"] == pytest.approx(53.03, abs=0.01)
    m = json.loads((d / "manifest.json").read_text())
    assert m["camera"]["fov_consistency"] == fov
    assert sorted(m["files"]) == sorted(p.relative_to(d).as_posix() for p in d.rglob("*") if p.is_file())


def test_floor_points_grid_projects_onto_the_painted_marks(synth_cctv_small):
    d = synth_cctv_small
    cam = read_camera_file(d / "camera.json")
    pts = _rows(d / "floor_points.csv")
    assert len(pts) == 28
    xyz = np.array([[float(p["x"]), float(p["y"]), float(p["z"])] for p in pts])
    uv = np.array([[float(p["u"]), float(p["v"])] for p in pts])
    assert len(np.unique(xyz[:, 0].round(6))) == 7 and len(np.unique(xyz[:, 1].round(6))) == 4
    assert np.allclose(np.diff(np.unique(xyz[:, 0].round(6))), 0.6)
    assert np.allclose(xyz[:, 2], 0.0)
    proj, front = cam.intrinsics.project_world(cam.T_wc, xyz)
    assert front.all() and np.allclose(proj, uv, atol=1e-3)
    assert np.all((uv > 0) & (uv < [cam.intrinsics.width - 1, cam.intrinsics.height - 1]))
    dets = read_coco(d / "detections_coco.json")
    contrast = []
    for frame in dets.frames:
        gray = cv2.cvtColor(cv2.imread(str(d / frame.image)), cv2.COLOR_BGR2GRAY)
        gray = cv2.GaussianBlur(gray, (3, 3), 0.8).astype(np.float64)
        for u, v in uv:
            if any(b[0] - 3 <= u <= b[2] + 3 and b[1] - 3 <= v <= b[3] + 3 for b in frame.boxes):
                continue  # hidden behind a cone or a person
            x, y = int(round(u)), int(round(v))
            ring = np.concatenate([gray[y - 12, x - 12 : x + 13], gray[y + 12, x - 12 : x + 13]])
            contrast.append(ring.mean() - gray[y, x])
    assert len(contrast) >= 40
    assert np.median(contrast) > 15  # the dark mark is where the surveyed point projects


def test_objects_move_and_boxes_contain_their_projections(synth_cctv_small):
    d = synth_cctv_small
    cam = read_camera_file(d / "camera.json")
    m = json.loads((d / "manifest.json").read_text())
    rows = _rows(d / "objects_gt.csv")
    n_frames = m["frames"]["n_frames"]
    assert len(rows) == n_frames * len(m["objects"])
    points = {p["id"]: (float(p["x"]), float(p["y"])) for p in _rows(d / "floor_points.csv")}
    by_obj = {}
    for r in rows:
        by_obj.setdefault(r["object_id"], []).append((float(r["x"]), float(r["y"]), float(r["z"])))
    for obj in m["objects"]:
        track = np.array(by_obj[obj["id"]])
        assert np.allclose(track[0, :2], points[obj["start_point"]])  # standing on a surveyed point at first
        step = np.linalg.norm(np.diff(track[:, :2], axis=0), axis=1)
        if obj["class"] == "person":
            assert np.all(step > 0.3) and np.all(step < 0.75)  # 1.0-1.4 m/s at 2 Hz
        else:
            assert np.allclose(step, 0.0)
    dets = read_coco(d / "detections_coco.json")
    assert {c for f in dets.frames for c in f.classes} == {"person", "traffic cone"}
    track_of = {o["id"]: o["track_id"] for o in m["objects"]}
    for f in dets.frames:
        here = [r for r in rows if int(r["frame"]) == f.frame]
        assert len(f) == len(here)  # every object is in view
        for r in here:
            k = list(f.track_ids).index(track_of[r["object_id"]])
            x0, y0, x1, y1 = f.boxes[k]
            foot, _ = cam.intrinsics.project_world(cam.T_wc, [[float(r["x"]), float(r["y"]), 0.0]])
            u, v = foot[0] + 0.5  # pixel centre -> pixel edge
            assert x0 < u < x1 and y0 < v <= y1 + 1.0
            assert f.classes[k] == r["class"]
            assert 0 <= x0 < x1 <= cam.intrinsics.width and 0 <= y0 < y1 <= cam.intrinsics.height


def test_same_seed_gives_the_same_text_files(synth_cctv_small, tmp_path):
    from bimloc_addon.synth.presets import generate

    generate("cctv", tmp_path, seed=0, small=True, render_views=blender_tools().render_views)
    for name in TEXT_FILES:
        assert (tmp_path / name).read_bytes() == (synth_cctv_small / name).read_bytes(), name
