"""PLY/PCD headers and bodies checked in Python before open3d (issue 14): each broken file is refused with
the cause, where open3d crashed, read zeros or garbage, or allocated far more than the file holds."""

from __future__ import annotations

import numpy as np
import pytest

from bimloc_addon.errors import InputError
from bimloc_addon.formats.clouds import PointCloud, read_cloud, write_cloud


def ply(n, props=("float x", "float y", "float z"), fmt="binary_little_endian", extra=""):
    head = f"ply\nformat {fmt} 1.0\n{extra}element vertex {n}\n" + "".join(f"property {p}\n" for p in props)
    return (head + "end_header\n").encode()


def pcd(fields="x y z", size="4 4 4", type_="F F F", count="1 1 1", points=2, data="ascii", width=None):
    w = points if width is None else width
    return (
        f"VERSION .7\nFIELDS {fields}\nSIZE {size}\nTYPE {type_}\nCOUNT {count}\nWIDTH {w}\nHEIGHT 1\n"
        f"VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {points}\nDATA {data}\n"
    ).encode()


XYZ2 = b"1 2 3\n4 5 6\n"
BAD = [
    ("three_line.ply", b"ply\nformat ascii 1.0\ncomment\n", "no 'end_header'"),
    ("truncated.ply", ply(100) + b"\0" * 600, "truncated: the header announces at least 1200 bytes"),
    ("huge.ply", ply(400_000_000) + b"\0" * 12, "truncated"),
    (
        "no_count.ply",
        b"ply\nformat binary_little_endian 1.0\nelement vertex\nproperty float x\nend_header\n",
        ":3: expected 'element NAME COUNT'",
    ),
    ("neg.ply", ply(-5) + b"\0" * 12, "must be >= 0"),
    ("type.ply", ply(1, ("floaty x", "float y", "float z")) + b"\0" * 12, ":4: unknown PLY type 'floaty'"),
    (
        "repeat.ply",
        ply(1, ("float x", "float x", "float z")) + b"\0" * 12,
        "'x' of element 'vertex' is declared twice",
    ),
    ("no_z.ply", ply(1, ("float x", "float y")) + b"\0" * 8, "no property z"),
    ("normals.ply", ply(1, ("float x", "float y", "float z", "float ny")) + b"\0" * 16, "ny without nx, nz"),
    ("format.ply", ply(1, fmt="binary_middle_endian") + b"\0" * 12, ":2: expected 'format ascii"),
    ("short_row.ply", ply(2, fmt="ascii") + b"1 2\n4 5 6 7 8\n", ":8: expected 3 numbers, got 2"),
    ("word.ply", ply(2, fmt="ascii") + b"1 2 abc\n4 5 6\n", ":8: not a number: 'abc'"),
    (
        "latin1.ply",
        ply(1, extra="comment caf\xe9\n").replace(b"\xc3\xa9", b"\xe9") + b"\0" * 12,
        ":3: .*non-ASCII",
    ),
    (
        "normal_y.pcd",
        pcd("x y z normal_y", "4 4 4 4", "F F F F", "1 1 1 1") + b"1 2 3 0\n4 5 6 1\n",
        "normal_y without normal_x, normal_z",
    ),
    ("huge.pcd", pcd(points=400_000_000, data="binary") + b"\0" * 12, "truncated: 400000000 points need"),
    ("wh.pcd", pcd(points=2, width=3) + XYZ2, "POINTS 2 is not WIDTH x HEIGHT"),
    ("sizes.pcd", pcd(size="4 4") + XYZ2, "SIZE has 2 entries for 3 FIELDS"),
    ("ftype.pcd", pcd(size="4 4 2") + XYZ2, "TYPE F with SIZE 2 is not valid"),
    ("dup.pcd", pcd("x y y") + XYZ2, "field 'y' is named twice"),
    ("noz.pcd", pcd("x y w") + XYZ2, "no fields z"),
    ("word.pcd", pcd() + b"1 2 zz\n4 5 6\n", ":11: not a number: 'zz'"),
    (
        "compressed.pcd",
        pcd(data="binary_compressed") + (5).to_bytes(4, "little") + (7).to_bytes(4, "little"),
        "unpacks to 7 bytes, 2 points need 24",
    ),
    ("data.pcd", pcd(data="bin") + XYZ2, "DATA must be ascii, binary or binary_compressed"),
]


@pytest.mark.parametrize("name,data,match", BAD, ids=[b[0] for b in BAD])
def test_broken_clouds_are_refused_with_the_cause(tmp_path, name, data, match):
    path = tmp_path / name
    path.write_bytes(data)
    with pytest.raises(InputError, match=match) as info:
        read_cloud(path)
    assert name in str(info.value)


@pytest.mark.parametrize(
    "suffix,mode", [(".ply", "binary"), (".pcd", "binary"), (".pcd", "ascii"), (".pcd", "binary_compressed")]
)
def test_valid_clouds_still_read_exactly(tmp_path, suffix, mode):
    rng = np.random.default_rng(1)
    n = rng.normal(size=(40, 3))
    cloud = PointCloud(
        rng.uniform(-3, 3, (40, 3)), rng.uniform(0, 1, (40, 3)), n / np.linalg.norm(n, axis=1)[:, None]
    )
    write_cloud(tmp_path / f"c{suffix}", cloud, pcd_mode=mode)
    back = read_cloud(tmp_path / f"c{suffix}")
    assert (
        np.abs(back.points - cloud.points).max() < 1e-5 and np.abs(back.normals - cloud.normals).max() < 1e-5
    )


def test_ascii_ply_with_faces_and_padding_fields(tmp_path):
    data = (
        b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\nproperty float z\n"
        b"element face 1\nproperty list uchar int vertex_indices\nend_header\n0 0 0\n1 0 0\n0 1 0\n3 0 1 2\n"
    )
    (tmp_path / "m.ply").write_bytes(data)
    assert read_cloud(tmp_path / "m.ply").points.tolist() == [[0, 0, 0], [1, 0, 0], [0, 1, 0]]
    (tmp_path / "pad.pcd").write_bytes(
        pcd("x y z _ _", "4 4 4 4 4", "F F F U U", "1 1 1 1 1") + b"1 2 3 0 0\n4 5 6 0 0\n"
    )
    assert read_cloud(tmp_path / "pad.pcd").points.tolist() == [[1, 2, 3], [4, 5, 6]]


def test_las_point_count_is_checked_against_the_file(tmp_path):
    import struct

    write_cloud(tmp_path / "a.las", PointCloud(np.random.default_rng(0).random((10, 3))))
    raw = bytearray((tmp_path / "a.las").read_bytes())
    assert len(read_cloud(tmp_path / "a.las")) == 10
    for count in (400_000_000, 11):  # laspy allocated 10 GB for the first and read it as 'ok'
        raw[107:111] = struct.pack("<I", count)
        (tmp_path / "h.las").write_bytes(bytes(raw))
        with pytest.raises(InputError, match=f"the header announces {count} points of 28 bytes"):
            read_cloud(tmp_path / "h.las")
    (tmp_path / "x.las").write_bytes(b"LASX" + bytes(raw[4:]))
    with pytest.raises(InputError, match="not a LAS file"):
        read_cloud(tmp_path / "x.las")


def test_pcd_header_entries_in_pcl_order(tmp_path):
    """POINTS before WIDTH/HEIGHT made open3d throw std::bad_alloc (found by make fuzz)."""
    data = pcd().replace(b"WIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 2\n",
                         b"POINTS 2\nWIDTH 2\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\n")
    (tmp_path / "order.pcd").write_bytes(data + XYZ2)
    with pytest.raises(InputError, match=":7: WIDTH after POINTS"):
        read_cloud(tmp_path / "order.pcd")
