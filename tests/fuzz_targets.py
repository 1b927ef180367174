"""Every file reader of the engine as a fuzz target: a valid seed file written by the project's own writers,
the reader to call, and Hypothesis strategies for random bytes and mutations of the seed (numbers to
NaN/inf/huge/wrong types, truncation, deleted/duplicated lines, bad bytes).

The only allowed outcomes of a target are a result or the project's own error (BimlocError). Used by
tests/test_fuzz_readers.py (cheap, in the suite) and tools/fuzz.py (``make fuzz``, long, crash-safe).
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from hypothesis import strategies as st

CORPUS = Path(__file__).parent / "fuzz_corpus"


@dataclass
class Target:
    name: str
    suffix: str
    seed: Callable[[Path], bytes]  # writes nothing; returns the seed file's bytes (tmp folder for writers)
    read: Callable[[Path], object]


def _written(write, suffix: str):
    def seed(tmp: Path) -> bytes:
        p = tmp / f"seed{suffix}"
        write(p)
        return p.read_bytes()

    return seed


def _text(text: str):
    return lambda tmp: text.encode()


def _cloud(n=12):
    from bimloc_addon.formats.clouds import PointCloud

    rng = np.random.default_rng(3)
    pts = rng.uniform(-2, 2, (n, 3))
    nrm = rng.normal(size=(n, 3))
    return PointCloud(pts, rng.uniform(0, 1, (n, 3)), nrm / np.linalg.norm(nrm, axis=1, keepdims=True))


def _write_cloud(mode="binary"):
    def write(p):
        from bimloc_addon.formats.clouds import write_cloud

        write_cloud(p, _cloud(), pcd_mode=mode)

    return write


def _ascii_ply(p):
    rows = "".join(f"{x:.4f} {y:.4f} {z:.4f} 0 0 1\n" for x, y, z in _cloud(8).points)
    p.write_text(
        "ply\nformat ascii 1.0\ncomment fuzz seed\nelement vertex 8\nproperty float x\n"
        "property float y\nproperty float z\nproperty float nx\nproperty float ny\nproperty float nz\n"
        f"end_header\n{rows}"
    )


def _traj(n=6):
    from bimloc_addon.formats.trajectory import Trajectory
    from bimloc_addon.transforms import axis_rotation, make_pose

    ts = 10.0 + 0.1 * np.arange(n)
    return Trajectory(
        ts, np.array([make_pose(axis_rotation("z", 0.1 * k), [0.1 * k, 0.02 * k, 1.0]) for k in range(n)])
    )


def _w(fn_name, module, args):
    def write(p):
        import importlib

        getattr(importlib.import_module(module), fn_name)(p, *args())

    return write


def _map_ply(p):
    from bimloc_addon.bim.mapfile import write_points_ply

    c = _cloud(10)
    write_points_ply(p, c.points, c.normals, np.arange(10) % 3)


def _mesh_ply(p):
    from bimloc_addon.bim.mapfile import write_mesh_ply

    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float)
    write_mesh_ply(p, v, np.array([[0, 1, 2], [1, 3, 2]]), np.array([0, 1]))


MAP_ELEMENTS = {
    "format": "bimloc-map/1",
    "source": "fuzz",
    "storey": None,
    "density_pts_per_m2": 10.0,
    "info": {},
    "elements": [
        {"index": k, "guid": f"g{k}", "ifc_class": "IfcWall", "name": f"w{k}", "storey": "L0"}
        for k in range(3)
    ],
}


def _map_elements(p):
    p.write_text(json.dumps(MAP_ELEMENTS, indent=1))


def _read_map_with(fuzzed: str):
    """read_map on a map whose ``fuzzed`` file ('points' or 'elements') is the case, the others valid."""

    def read(p):
        from bimloc_addon.bim.mapfile import read_map, write_points_ply

        stem = p.with_suffix("")
        if fuzzed == "points":
            p.replace(stem.with_suffix(".ply")) if p.suffix != ".ply" else None
        else:
            c = _cloud(10)
            write_points_ply(stem.with_suffix(".ply"), c.points, c.normals, np.arange(10) % 3)
            p.replace(f"{stem}.elements.json")
        if fuzzed == "points":
            _map_elements(Path(f"{stem}.elements.json"))
        _mesh_ply(Path(f"{stem}.mesh.ply"))
        try:
            return read_map(stem.with_suffix(".ply"))
        finally:
            for q in (f"{stem}.elements.json", f"{stem}.mesh.ply", stem.with_suffix(".ply")):
                Path(q).unlink(missing_ok=True)
            p.touch()  # the caller removes the case file

    return read


def _coco(p):
    p.write_text(
        json.dumps(
            {
                "images": [
                    {
                        "id": 1,
                        "frame_index": 0,
                        "width": 640,
                        "height": 480,
                        "timestamp": 0.5,
                        "file_name": "a.png",
                    },
                    {"id": 2, "frame_index": 1, "width": 640, "height": 480},
                ],
                "annotations": [
                    {
                        "image_id": 1,
                        "bbox": [10.5, 20, 30, 40],
                        "category_id": 1,
                        "score": 0.9,
                        "track_id": 3,
                    },
                    {"image_id": 2, "bbox": [100, 120, 20, 60], "category_id": 2},
                ],
                "categories": [{"id": 1, "name": "person"}, {"id": 2, "name": "cone"}],
            },
            indent=1,
        )
    )


def _rtab_db(p):
    from bimloc_addon.formats.trajectory import write_rtabmap_db

    write_rtabmap_db(p, _traj(), optimized=_traj())


def _ros1_bag(p):
    """A ROS1 bag of two small PointCloud2 scans (rosbags' writer), as the LiDAR bag reader gets them."""
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    from tests.test_lidar_scans import _pointcloud2

    store, msgtype = get_typestore(Stores.ROS1_NOETIC), "sensor_msgs/msg/PointCloud2"
    pts = _cloud(8).points
    with Writer(p) as writer:
        conn = writer.add_connection("/velodyne_points", msgtype, typestore=store)
        for k in range(2):
            stamp = 1_700_000_000_000_000_000 + k * 100_000_000
            cloud = _pointcloud2(store, pts + k, np.linspace(0.0, 0.09, len(pts)), stamp)
            writer.write(conn, stamp, store.serialize_ros1(cloud, msgtype))


def _bag_scans(p):
    from bimloc_addon.lidar.scans import iter_bag

    return list(iter_bag(p))


def _ifc(p):
    from bimloc_addon.bim.sample_ifc import write_sample_ifc

    write_sample_ifc(p)


def _project(p):
    p.write_text(
        '[project]\nname = "fuzz"\nout = "out-fuzz"\nreport = false\n\n[[step]]\nrun = "camera-info"\n'
        'width = 640\nheight = 480\nhfov_deg = 60.0\nout = "K.json"\n'
    )


INTR = {
    "width": 640,
    "height": 480,
    "fx": 500.0,
    "fy": 501.0,
    "cx": 319.5,
    "cy": 239.5,
    "distortion": {"model": "opencv", "coeffs": [-0.1, 0.01, 0.0, 0.0, 0.0]},
}
ROS_YAML = (
    "image_width: 640\nimage_height: 480\ncamera_name: cam\ncamera_matrix:\n  rows: 3\n  cols: 3\n"
    "  data: [500.0, 0.0, 319.5, 0.0, 501.0, 239.5, 0.0, 0.0, 1.0]\ndistortion_model: plumb_bob\n"
    "distortion_coefficients:\n  rows: 1\n  cols: 5\n  data: [-0.1, 0.01, 0.0, 0.0, 0.0]\n"
)
OCV_YAML = (
    "%YAML:1.0\n---\nimage_width: 640\nimage_height: 480\ncamera_matrix: !!opencv-matrix\n   rows: 3\n"
    "   cols: 3\n   dt: d\n   data: [ 500., 0., 319.5, 0., 501., 239.5, 0., 0., 1. ]\n"
    "distortion_coefficients: !!opencv-matrix\n   rows: 1\n   cols: 5\n   dt: d\n"
    "   data: [ -0.1, 0.01, 0., 0., 0. ]\n"
)


def _reader(module: str, fn: str, **kw):
    def read(p):
        import importlib

        return getattr(importlib.import_module(module), fn)(p, **kw)

    return read


F = "bimloc_addon.formats."
TARGETS = [
    Target("cloud-ply-binary", ".ply", _written(_write_cloud(), ".ply"), _reader(F + "clouds", "read_cloud")),
    Target("cloud-ply-ascii", ".ply", _written(_ascii_ply, ".ply"), _reader(F + "clouds", "read_cloud")),
    Target(
        "cloud-pcd-binary",
        ".pcd",
        _written(_write_cloud("binary"), ".pcd"),
        _reader(F + "clouds", "read_cloud"),
    ),
    Target(
        "cloud-pcd-ascii",
        ".pcd",
        _written(_write_cloud("ascii"), ".pcd"),
        _reader(F + "clouds", "read_cloud"),
    ),
    Target(
        "cloud-pcd-compressed",
        ".pcd",
        _written(_write_cloud("binary_compressed"), ".pcd"),
        _reader(F + "clouds", "read_cloud"),
    ),
    Target("cloud-xyz", ".xyz", _written(_write_cloud(), ".xyz"), _reader(F + "clouds", "read_cloud")),
    Target("cloud-pts", ".pts", _written(_write_cloud(), ".pts"), _reader(F + "clouds", "read_cloud")),
    Target(
        "map-points-ply", ".ply", _written(_map_ply, ".ply"), _reader("bimloc_addon.bim.mapfile", "read_ply")
    ),
    Target("map-files-points", ".ply", _written(_map_ply, ".ply"), _read_map_with("points")),
    Target("map-files-elements", ".json", _written(_map_elements, ".json"), _read_map_with("elements")),
    Target(
        "map-mesh-ply", ".ply", _written(_mesh_ply, ".ply"), _reader("bimloc_addon.bim.mapfile", "read_ply")
    ),
    Target(
        "scan-pcd",
        ".pcd",
        _written(_write_cloud("binary"), ".pcd"),
        _reader("bimloc_addon.lidar.scans", "read_scan_file"),
    ),
    Target(
        "scan-ply",
        ".ply",
        _written(_write_cloud(), ".ply"),
        _reader("bimloc_addon.lidar.scans", "read_scan_file"),
    ),
    Target(
        "intrinsics-json",
        ".json",
        _text(json.dumps(INTR, indent=1)),
        _reader(F + "intrinsics", "read_intrinsics"),
    ),
    Target("intrinsics-ros-yaml", ".yaml", _text(ROS_YAML), _reader(F + "intrinsics", "read_intrinsics")),
    Target("intrinsics-opencv-yaml", ".yaml", _text(OCV_YAML), _reader(F + "intrinsics", "read_intrinsics")),
    Target(
        "camera-json",
        ".json",
        _text(
            json.dumps(
                {**INTR, "position": [1.0, 2.0, 3.0], "yaw_deg": 30.0, "pitch_deg": -40.0, "roll_deg": 0.0},
                indent=1,
            )
        ),
        _reader(F + "camera_file", "read_camera_file"),
    ),
    Target("coco-json", ".json", _written(_coco, ".json"), _reader(F + "detections", "read_coco")),
    Target(
        "mot-csv",
        ".txt",
        _text("1,1,10.5,20,30,40,0.9,-1,-1,-1\n1,2,100,120,20,60,1,-1,-1,-1\n2,1,12,21,30,40,0.8,-1,-1,-1\n"),
        _reader(F + "detections", "read_mot"),
    ),
    Target(
        "yolo-txt",
        ".txt",
        _text("0 0.5 0.5 0.1 0.2 0.9\n1 0.25 0.75 0.05 0.1\n"),
        _reader(F + "detections", "read_yolo", width=640, height=480, names=["person", "cone"]),
    ),
    Target(
        "tum",
        ".txt",
        _written(_w("write_tum", F + "trajectory", lambda: (_traj(),)), ".txt"),
        _reader(F + "trajectory", "read_tum"),
    ),
    Target(
        "kitti",
        ".txt",
        _written(_w("write_kitti", F + "trajectory", lambda: (_traj(),)), ".txt"),
        _reader(F + "trajectory", "read_kitti"),
    ),
    Target(
        "euroc",
        ".csv",
        _written(_w("write_euroc", F + "trajectory", lambda: (_traj(),)), ".csv"),
        _reader(F + "trajectory", "read_euroc"),
    ),
    Target(
        "rtabmap-poses",
        ".txt",
        _written(_w("write_rtabmap_poses", F + "trajectory", lambda: (_traj(), 11)), ".txt"),
        _reader(F + "trajectory", "read_rtabmap_poses"),
    ),
    Target(
        "trajectory-any",
        ".txt",
        _written(_w("write_tum", F + "trajectory", lambda: (_traj(),)), ".txt"),
        _reader(F + "trajectory", "read_trajectory"),
    ),
    Target("rtabmap-db", ".db", _written(_rtab_db, ".db"), _reader(F + "trajectory", "read_rtabmap_db")),
    Target("ros1-bag", ".bag", _written(_ros1_bag, ".bag"), _bag_scans),
    Target("times", ".txt", _text("0.0\n0.1\n0.2\n0.30000001\n"), _reader(F + "trajectory", "read_times")),
    Target(
        "pairs-json",
        ".json",
        _text(
            json.dumps(
                {
                    "pairs": [
                        {"source": [0, 0, 0], "target": [1, 2, 3]},
                        {"source": [1, 0, 0], "target": [2, 2, 3]},
                    ]
                }
            )
        ),
        _reader("bimloc_addon.align", "read_pairs"),
    ),
    Target(
        "transform-json",
        ".json",
        _text(json.dumps({"matrix": np.eye(4).tolist(), "method": "pairs", "rmse_m": 0.01, "fitness": 1.0})),
        _reader("bimloc_addon.align", "read_transform"),
    ),
    Target(
        "extrinsics-json",
        ".json",
        _text(json.dumps({"camera_to_body": np.eye(4).tolist()})),
        _reader(F + "extrinsics", "read_extrinsics"),
    ),
    Target(
        "classes-json",
        ".json",
        _text(
            json.dumps(
                {
                    "person": {"radius_m": 0.3, "height_m": 1.7},
                    "cone": {"radius_m": 0.15, "height_m": 0.5, "top_radius_m": 0.02},
                }
            )
        ),
        _reader("bimloc_addon.mapping.footprints", "read_classes"),
    ),
    Target(
        "survey-csv",
        ".csv",
        _text("name,u_px,v_px,x,y,z\na,100,200,1.0,2.0,0.0\nb,300,220,2.0,2.5,0.0\n"),
        _reader("bimloc_addon.mapping.calibration", "read_points"),
    ),
    Target(
        "project-toml", ".toml", _written(_project, ".toml"), _reader("bimloc_addon.project", "load_project")
    ),
    Target("ifc", ".ifc", _written(_ifc, ".ifc"), _reader("bimloc_addon.bim.model", "open_ifc")),
    Target("ifc-geometry", ".ifc", _written(_ifc, ".ifc"), _reader("bimloc_addon.bim.model", "load_model")),
    Target("cloud-las", ".las", _written(_write_cloud(), ".las"), _reader(F + "clouds", "read_cloud")),
    Target("cloud-e57", ".e57", _written(_write_cloud(), ".e57"), _reader(F + "clouds", "read_cloud")),
]
BY_NAME = {t.name: t for t in TARGETS}

# --- strategies -----------------------------------------------------------------------------------------
NUMBER = re.compile(rb"-?\d+(?:\.\d+)?(?:[eE][-+]?\d+)?")
REPLACEMENTS = [
    b"nan",
    b"NaN",
    b"inf",
    b"-inf",
    b"Infinity",
    b"1e400",
    b"-1e400",
    b"1" + b"0" * 40,
    b"-1",
    b"0",
    b"1e-320",
    b"4294967296",
    b"2147483648",
    b'"x"',
    b"[]",
    b"{}",
    b"null",
    b"true",
    b"0.5",
    b"x",
    b"",
    b"\xff\xfe",
    b"1,2",
    b"-0",
]


@st.composite
def mutations(draw, seed: bytes) -> bytes:
    """1 to 4 edits of the seed: a number replaced, truncation, a line deleted/duplicated/swapped, bytes
    inserted, flipped or removed."""
    data = bytearray(seed)
    for _ in range(draw(st.integers(1, 4))):
        op = draw(
            st.sampled_from(
                [
                    "number",
                    "number",
                    "number",
                    "truncate",
                    "delete_line",
                    "dup_line",
                    "swap_lines",
                    "insert",
                    "flip",
                    "cut",
                ]
            )
        )
        if op == "number":
            spans = [m.span() for m in NUMBER.finditer(bytes(data))]
            if spans:
                a, b = draw(st.sampled_from(spans))
                data[a:b] = draw(st.sampled_from(REPLACEMENTS))
        elif op == "truncate":
            data = data[: draw(st.integers(0, len(data)))]
        elif op in ("delete_line", "dup_line", "swap_lines"):
            lines = bytes(data).split(b"\n")
            if len(lines) > 1:
                k = draw(st.integers(0, len(lines) - 1))
                if op == "delete_line":
                    del lines[k]
                elif op == "dup_line":
                    lines.insert(k, lines[k])
                else:
                    j = draw(st.integers(0, len(lines) - 1))
                    lines[k], lines[j] = lines[j], lines[k]
                data = bytearray(b"\n".join(lines))
        elif op == "insert":
            at = draw(st.integers(0, len(data)))
            data[at:at] = draw(st.binary(min_size=1, max_size=16))
        elif op == "flip" and data:
            at = draw(st.integers(0, len(data) - 1))
            data[at] = draw(st.integers(0, 255))
        elif op == "cut" and data:
            a = draw(st.integers(0, len(data) - 1))
            del data[a : a + draw(st.integers(1, 64))]
    return bytes(data)


def inputs(seed: bytes):
    """Random bytes, the seed's first line followed by random bytes, or a mutation of the seed."""
    head = seed.split(b"\n", 1)[0] + b"\n"
    return st.one_of(
        st.binary(max_size=512),
        st.binary(max_size=256).map(lambda b: head + b),
        mutations(seed),
        mutations(seed),
        mutations(seed),
    )


def result_bytes(obj, depth: int = 0) -> int:
    """Bytes held by the numpy arrays of a reader's result (dataclass fields, dicts, lists; 3 levels)."""
    import dataclasses

    if isinstance(obj, np.ndarray):
        return obj.nbytes
    if depth > 3:
        return 0
    if dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        return sum(result_bytes(getattr(obj, f.name), depth + 1) for f in dataclasses.fields(obj))
    if isinstance(obj, dict):
        return sum(result_bytes(v, depth + 1) for v in obj.values())
    if isinstance(obj, list | tuple):
        return sum(result_bytes(v, depth + 1) for v in obj[:10000])
    return 0


class Overallocation(AssertionError):
    """A reader returned far more data than its file holds."""


def run_target(target: Target, path: Path):
    """Call the reader; returns 'ok' or 'error' (BimlocError); anything else propagates, and so does a
    result holding more than 64 times the file's bytes (plus 1 MB), which no valid file can justify."""
    from bimloc_addon.errors import BimlocError

    try:
        result = target.read(path)
    except BimlocError:
        return "error"
    size = path.stat().st_size if path.exists() else 0
    held = result_bytes(result)
    if held > 64 * size + (1 << 20):
        raise Overallocation(f"{target.name}: a {size}-byte file gave {held} bytes of arrays")
    return "ok"
