"""Scan readers: PCD/PLY/KITTI files, folders, ROS1/ROS2 bags (written here with rosbags), and the
errors bad scans give."""

import numpy as np
import pytest

from bimloc_addon.errors import InputError
from bimloc_addon.lidar.scans import (
    Scan,
    bag_topics,
    iter_bag,
    list_scan_folder,
    read_scan_file,
    write_scan_folder,
)


def _cloud(n=500, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-5, 5, (n, 3))


def test_pcd_ply_and_kitti_bin_round_trip(tmp_path):
    import open3d as o3d

    pts = _cloud()
    times = np.linspace(0.0, 0.1, len(pts))
    write_scan_folder(tmp_path / "pcd", [Scan(1.5, pts, "a", times)])
    scan = read_scan_file(tmp_path / "pcd" / "000000.pcd", 1.5)
    assert np.allclose(scan.points, pts, atol=1e-5) and np.allclose(scan.times, times, atol=1e-6)
    write_scan_folder(tmp_path / "bin", [Scan(2.0, pts, "b")], fmt="bin")
    assert np.allclose(read_scan_file(tmp_path / "bin" / "000000.bin").points, pts, atol=1e-5)
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    o3d.io.write_point_cloud(str(tmp_path / "s.ply"), pc)
    assert np.allclose(read_scan_file(tmp_path / "s.ply").points, pts, atol=1e-5)


def test_folder_index_timestamp_names_and_numbered_with_rate(tmp_path):
    pts = _cloud(50)
    write_scan_folder(tmp_path / "idx", [Scan(10.0 + 0.1 * k, pts, "") for k in range(3)])
    text = (tmp_path / "idx" / "scans.txt").read_text()
    (tmp_path / "idx" / "scans.txt").write_text("# comment line\n" + text)
    assert [t for t, _ in list_scan_folder(tmp_path / "idx")] == pytest.approx([10.0, 10.1, 10.2])
    named = tmp_path / "named"
    named.mkdir()
    for t in (1690000000.2, 1690000000.1):
        (named / f"{t:.6f}.bin").write_bytes(np.zeros((4, 4), np.float32).tobytes())
    assert [t for t, _ in list_scan_folder(named)] == pytest.approx([1690000000.1, 1690000000.2])
    numbered = tmp_path / "numbered"
    numbered.mkdir()
    for k in (0, 1, 2):
        (numbered / f"{k:06d}.bin").write_bytes(np.ones((4, 4), np.float32).tobytes())
    assert [t for t, _ in list_scan_folder(numbered, rate_hz=10.0)] == pytest.approx([0.0, 0.1, 0.2])
    with pytest.raises(InputError, match="--rate"):
        list_scan_folder(numbered)


def test_bad_scans_give_errors_that_name_the_file(tmp_path):
    empty = tmp_path / "empty.pcd"
    empty.write_bytes(b"")
    with pytest.raises(InputError, match=r"empty\.pcd.*empty"):
        read_scan_file(empty)
    zero = tmp_path / "zero.pcd"
    zero.write_text("VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 0\nHEIGHT 1\n"
                    "POINTS 0\nDATA ascii\n")
    with pytest.raises(InputError, match=r"zero\.pcd.*POINTS 0"):
        read_scan_file(zero)
    write_scan_folder(tmp_path / "nan", [Scan(0.0, np.full((20, 3), np.nan), "")])
    with pytest.raises(InputError, match=r"000000\.pcd.*NaN"):
        read_scan_file(tmp_path / "nan" / "000000.pcd")
    garbage = tmp_path / "garbage.pcd"
    garbage.write_text("this is not a point cloud\n")
    with pytest.raises(InputError, match=r"garbage\.pcd.*not a PCD"):
        read_scan_file(garbage)
    odd = tmp_path / "odd.bin"
    odd.write_bytes(b"\0" * 30)
    with pytest.raises(InputError, match=r"odd\.bin.*multiple of 16"):
        read_scan_file(odd)
    with pytest.raises(InputError, match=r"\.las.*unknown scan format"):
        (tmp_path / "x.las").write_bytes(b"LASF")
        read_scan_file(tmp_path / "x.las")
    # partly NaN (no-return beams of an organized cloud): dropped and counted
    pts = _cloud(10)
    pts[3] = np.nan
    write_scan_folder(tmp_path / "part", [Scan(0.0, pts, "")])
    scan = read_scan_file(tmp_path / "part" / "000000.pcd")
    assert len(scan) == 9 and scan.n_dropped == 1


def _pointcloud2(typestore, pts, times, stamp_ns):
    PointCloud2 = typestore.types["sensor_msgs/msg/PointCloud2"]
    PointField = typestore.types["sensor_msgs/msg/PointField"]
    Header = typestore.types["std_msgs/msg/Header"]
    Time = typestore.types["builtin_interfaces/msg/Time"]
    rec = np.zeros(len(pts), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("intensity", "<f4"),
                                    ("t", "<u4")])
    rec["x"], rec["y"], rec["z"] = pts.T
    rec["t"] = (times * 1e9).astype(np.uint32)  # Ouster-style ns offsets in a 't' field
    fields = [PointField(name=n, offset=o, datatype=d, count=1)
              for n, o, d in (("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 12, 7), ("t", 16, 6))]
    stamp = Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9)
    ros1 = "seq" in Header.__dataclass_fields__
    header = Header(seq=0, stamp=stamp, frame_id="velo") if ros1 else Header(stamp=stamp, frame_id="velo")
    return PointCloud2(header=header, height=1, width=len(pts), fields=fields, is_bigendian=False,
                       point_step=20, row_step=20 * len(pts), data=np.frombuffer(rec.tobytes(), np.uint8),
                       is_dense=True)


@pytest.mark.parametrize("ros", [1, 2])
def test_ros_bags_round_trip_and_missing_topic(tmp_path, ros):
    from rosbags.typesys import Stores, get_typestore

    pts = _cloud(300)
    times = np.linspace(0.0, 0.099, len(pts))
    if ros == 2:
        from rosbags.rosbag2 import Writer

        store = get_typestore(Stores.ROS2_HUMBLE)
        path = tmp_path / "bag2"
        writer, serialize = Writer(path, version=9), store.serialize_cdr
    else:
        from rosbags.rosbag1 import Writer

        store = get_typestore(Stores.ROS1_NOETIC)
        path = tmp_path / "scans.bag"
        writer, serialize = Writer(path), store.serialize_ros1
    msgtype = "sensor_msgs/msg/PointCloud2"
    with writer:
        conn = writer.add_connection("/velodyne_points", msgtype, typestore=store)
        other = writer.add_connection("/chatter", "std_msgs/msg/String", typestore=store)
        for k in range(3):
            stamp = 1_700_000_000_000_000_000 + k * 100_000_000
            writer.write(conn, stamp, serialize(_pointcloud2(store, pts + k, times, stamp), msgtype))
        writer.write(other, 1_700_000_000_000_000_000,
                     serialize(store.types["std_msgs/msg/String"](data="hi"), "std_msgs/msg/String"))
    assert bag_topics(path)["/velodyne_points"] == msgtype
    scans = list(iter_bag(path))  # the only PointCloud2 topic
    assert len(scans) == 3
    assert scans[1].timestamp == pytest.approx(1_700_000_000.1)
    assert np.allclose(scans[2].points, pts + 2, atol=1e-5)
    assert np.allclose(scans[0].times, times, atol=1e-6)
    with pytest.raises(InputError, match=r"no topic '/points'.*velodyne_points"):
        list(iter_bag(path, "/points"))
    with pytest.raises(InputError, match="not sensor_msgs/msg/PointCloud2"):
        list(iter_bag(path, "/chatter"))


def test_real_organized_pcd_with_no_returns(shared_data):
    """PCL's office1.pcd: a binary_compressed, organized 640 x 480 Kinect cloud whose no-return pixels
    are NaN: they are dropped and counted, the rest is read."""
    scan = read_scan_file(shared_data / "pointclouds" / "office1.pcd")
    assert len(scan) + scan.n_dropped == 640 * 480
    assert scan.n_dropped > 0 and np.isfinite(scan.points).all()
    assert 1.0 < np.median(scan.points[:, 2]) < 6.0  # a room seen by a depth camera, metres
