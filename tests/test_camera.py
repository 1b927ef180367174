"""Camera model: projection, distortion, FOVs, angle convention, files."""

import math

import numpy as np
import pytest

from bimloc_addon.camera import Intrinsics, fov_consistency, intersect_rays_plane, pixel_rays_world
from bimloc_addon.errors import InputError
from bimloc_addon.formats.intrinsics import intrinsics_to_dict, read_intrinsics, write_intrinsics
from bimloc_addon.formats.trajectory import Trajectory, read_tum, write_tum
from bimloc_addon.transforms import (
    interpolate_pose,
    look_at,
    make_pose,
    matrix_to_quat,
    pose_from_yaw_pitch_roll,
    quat_to_matrix,
    rotation_error_rad,
    rotvec_to_matrix,
    yaw_pitch_roll_from_rotation,
)

RNG = np.random.default_rng(7)


def random_rotation(rng):
    return rotvec_to_matrix(rng.normal(size=3))


@pytest.mark.parametrize("model,coeffs", [
    ("none", ()),
    ("opencv", (-0.28, 0.09, 0.0008, -0.0005, -0.012)),
    ("fisheye", (0.05, -0.01, 0.002, -0.0003)),
])
def test_project_matches_cv2_and_inverts(model, coeffs):
    import cv2

    intr = Intrinsics(640, 480, 600.0, 590.0, 318.2, 243.7, model, coeffs)
    P = np.column_stack([RNG.uniform(-0.5, 0.5, 500), RNG.uniform(-0.4, 0.4, 500), RNG.uniform(1, 5, 500)])
    px, ok = intr.project(P)
    assert ok.all()
    if model == "fisheye":
        ref = cv2.fisheye.projectPoints(P.reshape(-1, 1, 3), np.zeros(3), np.zeros(3), intr.K, intr.dist)[0]
    else:
        ref = cv2.projectPoints(P, np.zeros(3), np.zeros(3), intr.K, intr.dist if coeffs else None)[0]
    assert np.abs(px - ref.reshape(-1, 2)).max() < 1e-6
    rays = intr.rays(px)
    cos = np.sum(rays * (P / np.linalg.norm(P, axis=1, keepdims=True)), axis=1)
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 1e-4
    back = intr.back_project(px, P[:, 2])
    assert np.abs(back - P).max() < 1e-5


def test_project_world_and_ray_plane():
    intr = Intrinsics(800, 600, 700, 700, 400, 300)
    T = look_at([1.0, 2.0, 3.0], [4.0, 5.0, 0.0])
    pts = np.column_stack([RNG.uniform(2, 6, 50), RNG.uniform(3, 7, 50), np.zeros(50)])
    px, ok = intr.project_world(T, pts)
    assert ok.all()
    o, d = pixel_rays_world(intr, T, px)
    hit, t = intersect_rays_plane(o, d, [0, 0, 0], [0, 0, 1])
    assert np.abs(hit - pts).max() < 1e-9
    _, t_par = intersect_rays_plane([[0, 0, 1]], [[1, 0, 0]], [0, 0, 0], [0, 0, 1])
    assert np.isnan(t_par).all()


def test_distortion_remap_roundtrip():
    import cv2

    intr = Intrinsics(320, 240, 250, 250, 160, 120, "opencv", (-0.3, 0.1, 0, 0, 0))
    wide = intr.covering_pinhole()
    assert wide.width > intr.width and wide.height > intr.height
    # A checkerboard in the wide pinhole view; remapped pixels must land where project() puts them.
    pinhole_img = ((np.indices((wide.height, wide.width)).sum(0) // 8) % 2 * 255).astype(np.uint8)
    mx, my = intr.distortion_remap(wide)
    out = cv2.remap(pinhole_img, mx, my, cv2.INTER_LINEAR)
    assert out.shape == (intr.height, intr.width)
    P = np.array([[0.3, -0.2, 1.0]])
    u_dist = intr.project(P)[0][0]
    u_pin = wide.project(P)[0][0]
    sampled = np.array([mx[int(round(u_dist[1])), int(round(u_dist[0]))],
                        my[int(round(u_dist[1])), int(round(u_dist[0]))]])
    assert np.abs(sampled - u_pin).max() < 1.5  # rounding to the nearest output pixel


def test_fov_construction_and_paper_camera():
    intr = Intrinsics.from_fov(1920, 1080, hfov_deg=47.0)
    h, v, d = intr.fov_deg()
    assert h == pytest.approx(47.0, abs=1e-9)
    assert intr.fx == pytest.approx(960 / math.tan(math.radians(23.5)))
    rep = fov_consistency(1920, 1080, 47.0, 27.0, 61.0)
    assert rep["fov_deg_from_first"]["vfov"] == pytest.approx(27.49, abs=0.01)  # close to the stated 27
    assert rep["fov_deg_from_first"]["dfov"] == pytest.approx(53.03, abs=0.01)  # far from the stated 61
    assert 15 < rep["focal_spread_pct"] < 20
    v_only = Intrinsics.from_fov(1920, 1080, vfov_deg=27.0)
    assert v_only.fov_deg()[1] == pytest.approx(27.0)
    d_only = Intrinsics.from_fov(640, 480, dfov_deg=90.0)
    assert d_only.fov_deg()[2] == pytest.approx(90.0)


def test_realsense_and_scaling():
    rs = Intrinsics.realsense_d435i_color()
    assert (rs.width, rs.height) == (640, 480)
    h, v, _ = rs.fov_deg()
    assert 54 < h < 56 and 41 < v < 43
    half = rs.scaled(0.5)
    P = np.array([[0.2, 0.1, 2.0]])
    full_px = rs.project(P)[0][0]
    half_px = half.project(P)[0][0]
    assert np.allclose((half_px + 0.5) * 2 - 0.5, full_px)


def test_yaw_pitch_roll_convention():
    T = pose_from_yaw_pitch_roll([0, 0, 1.87], 0.0, 0.0, 0.0)
    assert np.allclose(T[:3, 2], [1, 0, 0]) and np.allclose(T[:3, 0], [0, -1, 0])
    assert np.allclose(T[:3, 1], [0, 0, -1])  # image down = world down
    T = pose_from_yaw_pitch_roll([0, 0, 0], math.radians(90), 0, 0)
    assert np.allclose(T[:3, 2], [0, 1, 0])
    T = pose_from_yaw_pitch_roll([0, 0, 0], 0, math.radians(-22), 0)
    assert T[2, 2] == pytest.approx(-math.sin(math.radians(22)))  # looking down
    # Positive roll: the camera's x axis turns towards its (downward) y axis.
    T = pose_from_yaw_pitch_roll([0, 0, 0], 0, 0, math.radians(10))
    assert T[2, 0] < 0
    for _ in range(20):
        y, p, r = RNG.uniform(-3, 3), RNG.uniform(-1.4, 1.4), RNG.uniform(-3, 3)
        T = pose_from_yaw_pitch_roll([0, 0, 0], y, p, r)
        y2, p2, r2 = yaw_pitch_roll_from_rotation(T[:3, :3])
        T2 = pose_from_yaw_pitch_roll([0, 0, 0], y2, p2, r2)
        assert rotation_error_rad(T[:3, :3], T2[:3, :3]) < 1e-9


def test_quaternions_and_interpolation():
    for _ in range(50):
        R = random_rotation(RNG)
        assert np.allclose(quat_to_matrix(matrix_to_quat(R)), R, atol=1e-12)
    T0 = make_pose(np.eye(3), [0, 0, 0])
    T1 = make_pose(rotvec_to_matrix([0, 0, 1.0]), [2, 0, 0])
    Tm = interpolate_pose(T0, T1, 0.25)
    assert np.allclose(Tm[:3, 3], [0.5, 0, 0])
    assert rotation_error_rad(Tm[:3, :3], rotvec_to_matrix([0, 0, 0.25])) < 1e-9


def test_intrinsics_files_roundtrip(tmp_path):
    intr = Intrinsics(1280, 720, 900.5, 901.25, 640.1, 359.7, "fisheye", (0.1, -0.02, 0.003, -0.0004))
    path = tmp_path / "k.json"
    write_intrinsics(path, intr, note="unknown keys are kept out of the way")
    assert read_intrinsics(path) == intr
    d = intrinsics_to_dict(intr) | {"camera_notes": {"mount": "tripod"}}
    path.write_text(__import__("json").dumps(d))
    assert read_intrinsics(path) == intr


def test_ros_and_opencv_yaml(tmp_path):
    import cv2

    ros = tmp_path / "camera_info.yaml"
    ros.write_text("""image_width: 640
image_height: 480
camera_name: d435i
camera_matrix:
  rows: 3
  cols: 3
  data: [615.1, 0, 321.5, 0, 616.2, 240.5, 0, 0, 1]
distortion_model: plumb_bob
distortion_coefficients:
  rows: 1
  cols: 5
  data: [0.1, -0.2, 0.001, 0.002, 0.0]
""")
    intr = read_intrinsics(ros)
    assert (intr.fx, intr.fy, intr.cx, intr.cy) == (615.1, 616.2, 321.5, 240.5)
    assert intr.model == "opencv" and intr.coeffs == (0.1, -0.2, 0.001, 0.002, 0.0)
    ocv = tmp_path / "calib.yaml"
    fs = cv2.FileStorage(str(ocv), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", 800)
    fs.write("image_height", 600)
    fs.write("camera_matrix", np.array([[700.0, 0, 401], [0, 702, 299], [0, 0, 1]]))
    fs.write("distortion_coefficients", np.array([[-0.2, 0.05, 0, 0, 0.001]]))
    fs.release()
    intr = read_intrinsics(ocv)
    assert (intr.width, intr.fx, intr.cy, intr.coeffs[0]) == (800, 700.0, 299.0, -0.2)


@pytest.mark.parametrize("content,match", [
    ('{"width": 640}', "width"),
    ('{"width": 640, "height": 480, "fx": 1}', "fx, fy, cx, cy"),
    ('{"width": 640, "height": 480, "fx": 500, "fy": 500, "cx": 1, "cy": 1,\n'
     ' "distortion": {"model": "kb8"}}', "distortion model"),
    ('{"width": 640,\n "height": }', ":2: not valid JSON"),
])
def test_bad_intrinsics_name_the_file(tmp_path, content, match):
    path = tmp_path / "bad.json"
    path.write_text(content)
    with pytest.raises(InputError, match=match) as info:
        read_intrinsics(path)
    assert "bad.json" in str(info.value)
    with pytest.raises(InputError, match="does not exist"):
        read_intrinsics(tmp_path / "missing.json")


def test_tum_roundtrip_and_errors(tmp_path):
    ts = np.arange(10) * 0.1 + 1e9
    poses = np.array([make_pose(random_rotation(RNG), RNG.normal(size=3)) for _ in ts])
    path = tmp_path / "t.txt"
    write_tum(path, Trajectory(ts, poses), header="test")
    back = read_tum(path)
    assert np.allclose(back.timestamps, ts, atol=1e-6)
    assert np.abs(back.poses - poses).max() < 1e-8
    pose, how = back.pose_at(ts[3] + 0.05)
    assert how == "interpolated"
    assert back.pose_at(ts[3] + 0.01)[1] == "nearest"
    assert back.pose_at(ts[-1] + 1.0) == (None, None)
    bad = tmp_path / "bad.txt"
    for text, match in [("1 2 3\n", ":1: expected 8 columns"), ("# c\n1 0 0 0 0 0 0 x\n", ":2: non-numeric"),
                        ("1 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n", ":2: timestamp"),
                        ("1 nan 0 0 0 0 0 1\n", ":1: NaN"), ("\n", "no poses")]:
        bad.write_text(text)
        with pytest.raises(InputError, match=match):
            read_tum(bad)
