"""Trajectory formats: every reader round-trips its writer; bad files name the file and line."""

import numpy as np
import pytest

from bimloc_addon.errors import InputError
from bimloc_addon.formats import trajectory as tf
from bimloc_addon.transforms import make_pose, nearest_rotation

RNG = np.random.default_rng(5)


def random_trajectory(n=12, t0=1.3e9):
    ts = t0 + np.cumsum(RNG.uniform(0.03, 0.1, n))
    poses = np.array([make_pose(nearest_rotation(RNG.normal(size=(3, 3))), RNG.normal(size=3) * 5)
                      for _ in ts])
    return tf.Trajectory(ts, poses)


def assert_same(a, b, t_tol=1e-6, p_tol=1e-8):
    assert len(a) == len(b)
    assert np.abs(a.timestamps - b.timestamps).max() <= t_tol
    assert np.abs(a.poses - b.poses).max() <= p_tol


def test_tum_kitti_euroc_roundtrip(tmp_path):
    traj = random_trajectory()
    tf.write_tum(tmp_path / "t.txt", traj)
    assert_same(tf.read_tum(tmp_path / "t.txt"), traj)
    tf.write_kitti(tmp_path / "k.txt", traj, times_path=tmp_path / "times.txt")
    assert_same(tf.read_kitti(tmp_path / "k.txt", tmp_path / "times.txt"), traj, p_tol=1e-10)
    assert np.array_equal(tf.read_kitti(tmp_path / "k.txt").timestamps, np.arange(len(traj)))
    tf.write_euroc(tmp_path / "e.csv", traj)
    # Nanoseconds parsed as floats like evo: ~1e-7 s at 1.3e9 s.
    assert_same(tf.read_euroc(tmp_path / "e.csv"), traj, t_tol=1e-6)
    for path, fmt in [("t.txt", "tum"), ("k.txt", "kitti"), ("e.csv", "euroc")]:
        assert tf.detect_format(tmp_path / path) == fmt


def test_euroc_columns_are_w_first(tmp_path):
    path = tmp_path / "gt.csv"
    q = np.array([0.1, -0.2, 0.3, 0.9])
    q /= np.linalg.norm(q)  # x y z w
    path.write_text(f"{tf.EUROC_HEADER}, v_x, v_y, v_z, bw_x, bw_y, bw_z, ba_x, ba_y, ba_z\n"
                    f"1403636579758555392,4.688,-1.786,0.783,{q[3]},{q[0]},{q[1]},{q[2]},0,0,0,0,0,0,0,0,0\n")
    traj = tf.read_euroc(path)
    assert traj.timestamps[0] == pytest.approx(1403636579.758555392, abs=1e-6)
    from bimloc_addon.transforms import quat_to_matrix

    assert np.allclose(traj.poses[0][:3, :3], quat_to_matrix(q))
    assert np.allclose(traj.positions[0], [4.688, -1.786, 0.783])


@pytest.mark.parametrize("fmt", [0, 1, 2, 10, 11])
def test_rtabmap_poses_roundtrip(tmp_path, fmt):
    traj = random_trajectory()
    path = tmp_path / f"poses{fmt}.txt"
    tf.write_rtabmap_poses(path, traj, fmt)
    times = traj.timestamps if fmt in (0, 2) else None
    back = tf.read_rtabmap_poses(path, fmt, times=times)
    assert_same(back, traj, p_tol=1e-8)


def test_rtabmap_frames_match_rtabmap_conversions(tmp_path):
    """Format 2 (KITTI) stores the pose in optical axes: a body moving along its x (forward) moves along
    the file's z; format 1 also turns the world (motion capture frame)."""
    T = make_pose(np.eye(3), [1.0, 0.0, 0.0])
    traj = tf.Trajectory(np.array([0.0]), T[None])
    tf.write_rtabmap_poses(tmp_path / "k.txt", traj, 2)
    row = np.array(open(tmp_path / "k.txt").read().split(), dtype=float)
    M = row.reshape(3, 4)
    assert np.allclose(M[:, 3], [0, 0, 1]) and np.allclose(M[:, :3], np.eye(3))
    # The default for 12 columns is raw (format 0, no change of frame).
    assert np.allclose(tf.read_rtabmap_poses(tmp_path / "k.txt").positions[0], [0, 0, 1])


def test_rtabmap_database_optimized_and_odometry(tmp_path):
    odom = random_trajectory(6, t0=100.0)
    opt = odom.transformed(world=make_pose(nearest_rotation(RNG.normal(size=(3, 3))), [1, 2, 3]))
    db = tmp_path / "rtabmap.db"
    tf.write_rtabmap_db(db, odom, optimized=opt)
    got = tf.read_rtabmap_db(db)
    assert np.allclose(got.timestamps, odom.timestamps)
    assert np.abs(got.poses - opt.poses).max() < 1e-5  # float32 blobs
    assert np.abs(tf.read_rtabmap_db(db, optimized=False).poses - odom.poses).max() < 1e-5
    assert tf.detect_format(db) == "rtabmap-db"
    assert len(tf.read_trajectory(db)) == 6
    tf.write_rtabmap_db(tmp_path / "odom.db", odom)
    assert np.abs(tf.read_rtabmap_db(tmp_path / "odom.db").poses - odom.poses).max() < 1e-5
    (tmp_path / "junk.db").write_text("not a database")
    with pytest.raises(InputError, match="junk.db"):
        tf.read_rtabmap_db(tmp_path / "junk.db")


BAD = [
    ("tum", "1 2 3\n", ":1: expected 8 columns"),
    ("tum", "# c\n1 0 0 0 0 0 0 x\n", ":2: non-numeric"),
    ("tum", "2 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n", ":2: timestamp .* not after"),
    ("tum", "1 0 0 0 0 0 0 1\n1 0 0 0 0 0 0 1\n", ":2: timestamp"),
    ("tum", "1 nan 0 0 0 0 0 1\n", ":1: NaN"),
    ("tum", "\n", "no poses"),
    ("kitti", "1 0 0 0 0 1 0 0 0 0 1 0\n1 0 0 0 0 1 0 0 0 0 1\n", ":2: expected 12 columns"),
    ("kitti", "1 0 0 0 0 1 0 0 0 0 1 inf\n", ":1: NaN or infinite"),
    ("kitti", "2 0 0 0 0 1 0 0 0 0 1 0\n", ":1: .*not a rotation"),
    ("euroc", "#h\n1,0,0,0,1,0,0\n", ":2: expected"),
    ("euroc", "1,0,0,0,1,0,0,0\n1,0,0,0,1,0,0,0\n", ":2: timestamp"),
    ("euroc", "1,0,0,0,1,0,a,0\n", ":1: non-numeric"),
    ("rtabmap", "1 0 0 0 0 0 0 1 1\n2 0 0 0 0 0 0 1 x\n", ":2: non-numeric"),
]


@pytest.mark.parametrize("fmt,text,match", BAD)
def test_bad_files_name_file_and_line(tmp_path, fmt, text, match):
    path = tmp_path / "bad.txt"
    path.write_text(text)
    with pytest.raises(InputError, match=match) as info:
        tf.read_trajectory(path, fmt)
    assert "bad.txt" in str(info.value)


def test_kitti_times_mismatch_and_missing(tmp_path):
    traj = random_trajectory(4)
    tf.write_kitti(tmp_path / "k.txt", traj)
    (tmp_path / "times.txt").write_text("0\n1\n")
    with pytest.raises(InputError, match="4 poses but 2 timestamps"):
        tf.read_kitti(tmp_path / "k.txt", tmp_path / "times.txt")
    with pytest.raises(InputError, match="does not exist"):
        tf.read_trajectory(tmp_path / "missing.txt")


def test_shared_trajectories_read(shared_data):
    d = shared_data / "trajectories"
    gt = tf.read_trajectory(d / "freiburg1_xyz-groundtruth.txt")
    assert len(gt) == 3000 and tf.detect_format(d / "KITTI_00_gt.txt") == "kitti"
    k = tf.read_kitti(d / "KITTI_00_gt.txt", d / "KITTI_00_gt_times.txt")
    assert len(k) == 4541 and k.timestamps[1] > k.timestamps[0]


def test_transformed_applies_similarity_and_extrinsic():
    traj = random_trajectory(5)
    S = make_pose(nearest_rotation(RNG.normal(size=(3, 3))), [1, 2, 3])
    S[:3, :3] *= 2.5
    X = make_pose(nearest_rotation(RNG.normal(size=(3, 3))), [0.1, 0.0, 0.2])
    out = traj.transformed(world=S, sensor=X)
    for T, U in zip(traj.poses, out.poses, strict=True):
        assert np.allclose(U[:3, 3], S[:3, :3] @ (T @ X)[:3, 3] + S[:3, 3])
        assert np.allclose(U[:3, :3], S[:3, :3] / 2.5 @ (T @ X)[:3, :3])
