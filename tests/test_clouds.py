"""Point cloud formats: round trips, the real files in shared/data/pointclouds, bad files."""

import numpy as np
import pytest

from bimloc_addon.errors import InputError
from bimloc_addon.formats.clouds import PointCloud, read_cloud, write_cloud
from bimloc_addon.transforms import make_pose, nearest_rotation

RNG = np.random.default_rng(8)


def sample_cloud(n=500, offset=(0.0, 0.0, 0.0)):
    pts = RNG.uniform(-5, 5, (n, 3)) + np.asarray(offset)
    colors = RNG.integers(0, 256, (n, 3)) / 255.0
    normals = RNG.normal(size=(n, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return PointCloud(pts, colors, normals, RNG.integers(0, 1000, n).astype(float))


@pytest.mark.parametrize("name,mode,tol", [("c.ply", "binary", 1e-12), ("a.pcd", "ascii", 1e-5),
                                           ("b.pcd", "binary", 1e-5), ("z.pcd", "binary_compressed", 1e-5)])
def test_open3d_formats_roundtrip(tmp_path, name, mode, tol):
    cloud = sample_cloud()
    write_cloud(tmp_path / name, cloud, pcd_mode=mode)
    if name.endswith(".pcd"):
        head = (tmp_path / name).read_bytes()[:400]
        assert f"DATA {mode}".encode() in head
    back = read_cloud(tmp_path / name)
    assert len(back) == len(cloud)
    assert np.abs(back.points - cloud.points).max() < tol
    assert np.abs(back.colors - cloud.colors).max() < 0.5 / 255 + 1e-9
    assert np.abs(back.normals - cloud.normals).max() < tol


@pytest.mark.parametrize("name", ["c.xyz", "c.pts"])
def test_text_formats_roundtrip(tmp_path, name):
    cloud = sample_cloud(200)
    cloud.normals = None
    write_cloud(tmp_path / name, cloud)
    back = read_cloud(tmp_path / name)
    assert np.abs(back.points - cloud.points).max() < 1e-8
    assert np.abs(back.colors - cloud.colors).max() < 1e-9
    assert np.array_equal(back.intensity, cloud.intensity)
    bare = PointCloud(cloud.points)
    write_cloud(tmp_path / ("bare" + name[1:]), bare)
    assert read_cloud(tmp_path / ("bare" + name[1:])).colors is None


def test_las_keeps_georeferenced_precision(tmp_path):
    pytest.importorskip("laspy")
    cloud = sample_cloud(300, offset=(637_000.0, 849_000.0, 400.0))
    cloud.normals = None
    write_cloud(tmp_path / "c.las", cloud)
    back = read_cloud(tmp_path / "c.las")
    assert back.points.dtype == np.float64
    assert np.abs(back.points - cloud.points).max() <= 0.5e-4 + 1e-9  # LAS integer grid of 0.1 mm
    assert np.abs(back.colors - cloud.colors).max() < 1e-4
    assert np.array_equal(back.intensity, cloud.intensity)


def test_missing_extras_are_named(tmp_path):
    from bimloc_addon.formats.clouds import require_extra

    with pytest.raises(InputError, match="optional package 'no_such_reader'.*pip install no_such_reader"):
        require_extra("no_such_reader", ".e57")
    laspy = pytest.importorskip("laspy")
    if laspy.LazBackend.detect_available():
        pytest.skip("a LAZ backend is installed")
    with pytest.raises(InputError, match="c.laz: LAZ .* needs the optional package 'lazrs'"):
        write_cloud(tmp_path / "c.laz", sample_cloud(10))


def test_e57_roundtrip_with_scan_pose(tmp_path):
    pytest.importorskip("pye57")
    cloud = sample_cloud(100)
    cloud.normals = None
    cloud.scan_poses = [make_pose(nearest_rotation(RNG.normal(size=(3, 3))), [4.0, 5.0, 6.0])]
    write_cloud(tmp_path / "c.e57", cloud)
    back = read_cloud(tmp_path / "c.e57")
    assert np.abs(back.points - cloud.points).max() < 2e-6  # pye57 writes float32 sensor coordinates
    assert np.abs(back.scan_poses[0] - cloud.scan_poses[0]).max() < 1e-9
    assert np.abs(back.colors - cloud.colors).max() < 1e-9
    assert np.abs(back.intensity - cloud.intensity).max() < 1e-3


def test_shared_clouds(shared_data):
    d = shared_data / "pointclouds"
    office = read_cloud(d / "office1.pcd")  # binary_compressed, organized 640x480 with NaN holes
    assert len(office) + office.n_invalid == 640 * 480 and office.n_invalid > 0
    assert office.colors is not None and np.isfinite(office.points).all()
    assert 1.0 < np.median(office.points[:, 2]) < 6.0  # a room seen by a Kinect, metres
    las = read_cloud(d / "simple.las")
    assert len(las) == 1065 and las.points.dtype == np.float64
    assert las.points[:, 0].min() > 600_000  # georeferenced offsets kept
    # float64 keeps sub-millimetre detail at these offsets (float32 would not: 6e5 m has a 6 cm grid)
    assert np.abs(las.points - las.points.astype(np.float32)).max() > 1e-3
    normals = read_cloud(d / "testWithNormals.e57")
    assert len(normals) == 2 and normals.normals is not None
    assert np.allclose(np.linalg.norm(normals.normals, axis=1), 1.0, atol=1e-5)
    moved = read_cloud(d / "translationWithoutRotation.e57")
    assert np.allclose(moved.scan_poses[0][:3, 3], [4, 5, 6])
    assert np.allclose(moved.points.min(axis=0), [4, 5, 6])


BAD = [
    ("bad.xyz", "1 2 3\n4 5\n", ":2: expected 3 columns"),
    ("bad.xyz", "1 2\n", ":1: expected 3, 4, 6 or 7 columns"),
    ("bad.xyz", "1 2 3\n4 5 x\n", ":2: non-numeric"),
    ("bad.xyz", "1 2 3\n4 nan 6\n", ":2: NaN"),
    ("bad.pts", "2\n1 2 3 0 0 0 300\n", ":2: colour outside"),
    ("bad.xyz", "# only a comment\n", "no points"),
    ("bad.ply", "ply\nformat ascii 1.0\nelement vertex 0\nproperty float x\nproperty float y\n"
                "property float z\nend_header\n", "no points"),
    ("bad.ply", "not a ply\n", ":1: not a PLY"),
    ("bad.pcd", "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 2\n"
                "HEIGHT 1\nPOINTS 2\nDATA ascii\nnan nan nan\nnan nan nan\n", "no points .2 invalid"),
    ("bad.foo", "1 2 3\n", "unknown point cloud type"),
]


@pytest.mark.parametrize("name,text,match", BAD)
def test_bad_files_name_file_and_line(tmp_path, name, text, match):
    path = tmp_path / name
    path.write_text(text)
    with pytest.raises(InputError, match=match) as info:
        read_cloud(path)
    assert name in str(info.value)


def test_missing_file_and_empty_write(tmp_path):
    with pytest.raises(InputError, match="does not exist"):
        read_cloud(tmp_path / "none.ply")
    with pytest.raises(InputError, match="empty cloud"):
        write_cloud(tmp_path / "e.ply", PointCloud(np.zeros((0, 3))))


def test_decimate_and_transform():
    cloud = sample_cloud(1000)
    small = cloud.decimated(100)
    assert len(small) == 100 and len(cloud.decimated(5000)) == 1000
    T = make_pose(nearest_rotation(RNG.normal(size=(3, 3))), [1, 2, 3])
    T[:3, :3] *= 2.0
    moved = cloud.transformed(T)
    assert np.allclose(moved.points, cloud.points @ T[:3, :3].T + T[:3, 3])
    assert np.allclose(np.linalg.norm(moved.normals, axis=1), 1.0)
