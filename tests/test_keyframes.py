"""Keyframes from a video and from image folders, associated with a trajectory; sensor extrinsics."""

import numpy as np
import pytest

from bimloc_addon.errors import InputError
from bimloc_addon.formats.extrinsics import Extrinsics, read_extrinsics, write_extrinsics
from bimloc_addon.formats.keyframes import (
    associate_keyframes,
    folder_keyframes,
    list_images,
    sample_every,
    video_keyframes,
)
from bimloc_addon.formats.trajectory import Trajectory
from bimloc_addon.transforms import axis_rotation, make_pose


def body_trajectory(t0=100.0, n=101, dt=0.1):
    ts = t0 + np.arange(n) * dt
    poses = np.array([make_pose(axis_rotation("z", 0.05 * k), [0.5 * k * dt, 0.0, 0.0]) for k in range(n)])
    return Trajectory(ts, poses)  # 0.5 m/s along x


def test_video_sampled_every_second_and_associated(tmp_path):
    import cv2

    path = tmp_path / "walk.avi"
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 10.0, (64, 48))
    assert writer.isOpened()
    for k in range(55):  # 5.5 s at 10 fps
        img = np.full((48, 64, 3), (k * 4) % 256, np.uint8)
        writer.write(img)
    writer.release()
    kfs = video_keyframes(path, tmp_path / "frames", every_s=1.0, start_s=100.0)
    assert [kf.frame_index for kf in kfs] == [0, 10, 20, 30, 40, 50]
    assert all((tmp_path / "frames" / f"walk_{kf.frame_index:06d}.jpg").is_file() for kf in kfs)
    traj = body_trajectory()
    # Camera clock 0.25 s behind the trajectory: every keyframe lands between two poses.
    report = associate_keyframes(kfs, traj, clock_offset_s=0.25)
    assert report["interpolated"] == 6 and report["unmatched"] == 0
    assert report["largest_gap_s"] == pytest.approx(0.05, abs=1e-6)
    assert report["largest_keyframe_interval_s"] == pytest.approx(1.0)
    for kf in kfs:  # the body moves 0.5 m/s along x starting at t = 100 s
        assert kf.pose[0, 3] == pytest.approx(0.5 * (kf.timestamp + 0.25 - 100.0), abs=1e-9)


def test_image_folder_rgb_txt_and_names(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "a" / "rgb.txt").write_text("# timestamp filename\n" + "".join(
        f"{100 + 0.3 * k:.6f} rgb/{k}.png\n" for k in range(12)))
    kfs = folder_keyframes(tmp_path / "a", every_s=1.0)
    assert [kf.frame_index for kf in kfs] == [0, 4, 8]
    (tmp_path / "b").mkdir()
    for t in (100.0, 100.5, 101.0, 101.6, 102.0):
        (tmp_path / "b" / f"{t:.6f}.png").write_bytes(b"")
    assert [round(t, 3) for t, _ in list_images(tmp_path / "b")] == [100.0, 100.5, 101.0, 101.6, 102.0]
    kfs = folder_keyframes(tmp_path / "b", every_s=1.0)
    assert [kf.timestamp for kf in kfs] == [100.0, 101.0, 102.0]
    ext = Extrinsics(camera_to_body=make_pose(axis_rotation("y", np.pi / 2), [0.2, 0.0, 1.0]))
    report = associate_keyframes(kfs, body_trajectory(), camera_to_body=ext.camera_to_body)
    assert report["nearest"] == 3 and report["largest_gap_s"] < 1e-6
    T_wb = body_trajectory().pose_at(101.0)[0]
    assert np.allclose(kfs[1].pose, T_wb @ ext.camera_to_body)
    # Outside the trajectory: no pose, said so in the report.
    late = folder_keyframes(tmp_path / "b")
    for kf in late:
        kf.timestamp += 50.0
    assert associate_keyframes(late, body_trajectory())["unmatched"] == len(late)


def test_bad_image_folders(tmp_path):
    (tmp_path / "rgb.txt").write_text("1.0 a.png\n0.5 b.png\n")
    with pytest.raises(InputError, match="rgb.txt:2: timestamp"):
        list_images(tmp_path)
    (tmp_path / "rgb.txt").write_text("x a.png\n")
    with pytest.raises(InputError, match="rgb.txt:1: non-numeric"):
        list_images(tmp_path)
    (tmp_path / "rgb.txt").unlink()
    (tmp_path / "frame.png").write_bytes(b"")
    with pytest.raises(InputError, match="frame.png: image name is not a timestamp"):
        list_images(tmp_path)
    with pytest.raises(InputError, match="does not exist"):
        video_keyframes(tmp_path / "none.mp4", tmp_path)
    assert sample_every([0, 0.4, 0.99, 1.0, 1.5, 2.1], 1.0) == [0, 3, 5]


def test_extrinsics_roundtrip_and_errors(tmp_path):
    ext = Extrinsics(camera_to_body=make_pose(axis_rotation("x", 0.3), [0.1, 0.2, 0.3]),
                     lidar_to_body=make_pose(axis_rotation("z", 1.0), [0.0, 0.0, 0.5]))
    write_extrinsics(tmp_path / "x.json", ext)
    back = read_extrinsics(tmp_path / "x.json")
    assert np.array_equal(back.camera_to_body, ext.camera_to_body)
    assert np.array_equal(back.lidar_to_body, ext.lidar_to_body)
    traj = body_trajectory(n=5)
    assert np.allclose(back.lidar_trajectory(traj).poses, traj.poses @ ext.lidar_to_body)
    bad = tmp_path / "bad.json"
    for text, match in [('{"camera_to_body": [[1, 0], [0, 1]]}', "4x4"), ('{"other": 1}', "expected"),
                        ('{"lidar_to_body": [[2,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]]}', "not a rigid")]:
        bad.write_text(text)
        with pytest.raises(InputError, match=match):
            read_extrinsics(bad)
    bad.write_text('{"camera_to_body": [[1,0,0,0],[0,1,0,0],[0,0,1,0],[0,0,0,1]], "note": "x"}')
    assert np.array_equal(read_extrinsics(bad).lidar_to_body, np.eye(4))
