"""Reading LiDAR scans: PCD/PLY (open3d), KITTI ``.bin`` (float32 x y z intensity), folders of those, and
ROS1 bags / ROS2 bag folders with a ``sensor_msgs/PointCloud2`` topic (the rosbags package).

A scan is its timestamp (s), its points in the sensor frame (N x 3 float64, metres) and, when the file
carries them, per-point times relative to the scan timestamp (s; field ``time``, ``t``, ``timestamp`` or
``offset_time`` (ns)). Points with non-finite coordinates (no-return beams of organized clouds) are
dropped and counted; a scan with no finite point is an error that names the file.
"""

from __future__ import annotations

import itertools
import re
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import BimlocError, InputError
from ..formats.file_list import read_file_list

SCAN_SUFFIXES = (".pcd", ".ply", ".bin")
TIME_FIELDS = ("time", "t", "timestamp", "offset_time")  # offset_time (Ouster/Livox) is in ns


@dataclass
class Scan:
    timestamp: float  # s
    points: np.ndarray  # (N, 3) float64, sensor frame, m
    source: str  # file name or bag:topic#index, for messages
    times: np.ndarray | None = None  # (N,) s relative to ``timestamp``, or None
    n_dropped: int = 0  # non-finite points removed

    def __len__(self) -> int:
        return len(self.points)


def _finite_scan(points, times, timestamp, source) -> Scan:
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(points) == 0:
        raise InputError(f"{source}: the scan is empty (0 points)")
    ok = np.all(np.isfinite(points), axis=1)
    if times is not None:
        times = np.asarray(times, dtype=np.float64).reshape(-1)
        ok &= np.isfinite(times)
    if not ok.any():
        raise InputError(f"{source}: all {len(points)} points are NaN or infinite")
    if times is not None:
        times = times[ok]
        if np.ptp(times) == 0.0:  # a constant field carries no motion
            times = None
    return Scan(float(timestamp), points[ok], source, times, int((~ok).sum()))


def _relative_times(values: np.ndarray, field: str, timestamp: float) -> np.ndarray:
    """Per-point times as seconds relative to the scan: ns offsets, absolute stamps or relative seconds."""
    v = np.asarray(values, dtype=np.float64).reshape(-1)
    if field == "offset_time" or (np.nanmax(np.abs(v)) > 1e3 and np.nanmax(np.abs(v)) < 1e12 and
                                  np.nanmax(v) - np.nanmin(v) > 1e3):
        return v * 1e-9
    if np.nanmin(v) > 1e8:  # absolute epoch seconds
        return v - timestamp
    return v


def read_scan_file(path, timestamp: float = 0.0) -> Scan:
    """One scan file (.pcd, .ply or KITTI .bin); errors name the file and what was expected."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: scan file does not exist")
    suffix = path.suffix.lower()
    if suffix == ".bin":
        return _read_kitti_bin(path, timestamp)
    if suffix not in (".pcd", ".ply"):
        raise InputError(f"{path}: unknown scan format {suffix!r} (expected .pcd, .ply or KITTI .bin)")
    _check_header(path, suffix)
    import open3d as o3d

    cloud = o3d.t.io.read_point_cloud(str(path))
    if "positions" not in cloud.point:
        raise InputError(f"{path}: no points could be read (a {suffix} file with x, y, z fields expected)")
    points = cloud.point.positions.numpy()
    times = None
    for field in TIME_FIELDS:
        if field in cloud.point:
            times = _relative_times(cloud.point[field].numpy(), field, timestamp)
            break
    return _finite_scan(points, times, timestamp, str(path))


def _check_header(path: Path, suffix: str) -> None:
    with path.open("rb") as fh:
        head = fh.read(2048)
    if not head:
        raise InputError(f"{path}: the scan file is empty (0 bytes)")
    if suffix == ".ply" and not head.startswith(b"ply"):
        raise InputError(f"{path}: not a PLY file (it does not start with 'ply')")
    if suffix == ".pcd":
        text = head.decode("latin-1")
        if not re.search(r"^FIELDS\s", text, re.M) or not re.search(r"^DATA\s", text, re.M):
            raise InputError(f"{path}: not a PCD file (no FIELDS/DATA header lines)")
        m = re.search(r"^POINTS\s+(\d+)", text, re.M)
        if m and int(m.group(1)) == 0:
            raise InputError(f"{path}: the scan is empty (POINTS 0)")
    from ..formats.cloud_headers import check_ply_cloud, parse_pcd_header  # header and size, before open3d

    (check_ply_cloud if suffix == ".ply" else parse_pcd_header)(path)


def _read_kitti_bin(path: Path, timestamp: float) -> Scan:
    size = path.stat().st_size
    if size == 0:
        raise InputError(f"{path}: the scan file is empty (0 bytes)")
    if size % 16:
        raise InputError(f"{path}: {size} bytes is not a multiple of 16: a KITTI .bin scan holds float32 "
                         "x y z intensity per point")
    data = np.fromfile(path, dtype=np.float32).reshape(-1, 4)
    return _finite_scan(data[:, :3], None, timestamp, str(path))


# --- folders ----------------------------------------------------------------------------------------
def list_scan_folder(folder, rate_hz: float | None = None) -> list[tuple[float, Path]]:
    """(timestamp, file) pairs of a scan folder, in time order.

    ``scans.txt`` (``timestamp filename`` per line, ``#`` comments) wins; else files named by their
    timestamp (``1690000000.123.pcd``); else numbered files (``000042.bin``) with ``rate_hz``. ``folder``
    may also be an index file itself (``DIR/scans_gap.txt``); its file names are relative to it.
    """
    folder = Path(folder)
    if folder.is_file() and folder.suffix == ".txt":
        return _read_scan_index(folder)
    if not folder.is_dir():
        raise InputError(f"{folder}: scan folder does not exist")
    index = folder / "scans.txt"
    if index.is_file():
        return _read_scan_index(index)
    files = sorted(p for p in folder.iterdir() if p.suffix.lower() in SCAN_SUFFIXES and p.is_file())
    if not files:
        raise InputError(f"{folder}: no scans.txt and no .pcd/.ply/.bin files")
    stems = [p.stem for p in files]
    if rate_hz is not None:
        if rate_hz <= 0:
            raise InputError(f"--rate must be positive, got {rate_hz}")
        if not all(s.isdigit() for s in stems):
            bad = next(s for s in stems if not s.isdigit())
            raise InputError(f"{folder}: --rate needs numbered files (000042.bin), found {bad!r}")
        pairs = sorted((int(s) / rate_hz, p) for s, p in zip(stems, files, strict=True))
        return pairs
    try:
        pairs = sorted((float(s), p) for s, p in zip(stems, files, strict=True))
    except ValueError:
        raise InputError(f"{folder}: files are not named by their timestamp (e.g. {files[0].name!r}); "
                         "add a scans.txt ('timestamp filename' per line) or give --rate HZ for numbered "
                         "files") from None
    if all(s.isdigit() and len(s) <= 6 for s in stems):
        raise InputError(f"{folder}: files look numbered ({files[0].name!r}), not timestamped: "
                         "give --rate HZ")
    return pairs


def _read_scan_index(index: Path) -> list[tuple[float, Path]]:
    return read_file_list(index, "scan file")


def iter_scan_folder(folder, rate_hz: float | None = None) -> Iterator[Scan]:
    for t, f in list_scan_folder(folder, rate_hz):
        yield read_scan_file(f, t)


# --- ROS bags ---------------------------------------------------------------------------------------
POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
_DATATYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


def pointcloud2_arrays(msg, source: str):
    """(points N x 3, field name -> values) from a deserialized PointCloud2 message."""
    fields = {f.name: f for f in msg.fields}
    if not {"x", "y", "z"} <= set(fields):
        raise InputError(f"{source}: PointCloud2 without x, y, z fields (has {sorted(fields)})")
    endian = ">" if msg.is_bigendian else "<"
    dtype = np.dtype({"names": [f.name for f in msg.fields],
                      "formats": [endian + _DATATYPES[f.datatype] for f in msg.fields],
                      "offsets": [f.offset for f in msg.fields], "itemsize": msg.point_step})
    n = msg.width * msg.height
    raw = np.frombuffer(bytes(msg.data), dtype=np.uint8)
    if n == 0:
        raise InputError(f"{source}: the scan is empty (0 points)")
    if msg.row_step * msg.height > len(raw) or msg.point_step * msg.width > msg.row_step:
        raise InputError(f"{source}: PointCloud2 data holds {len(raw)} bytes, fewer than its "
                         f"{msg.height} x {msg.row_step} header says")
    rows = raw[: msg.row_step * msg.height].reshape(msg.height, msg.row_step)[:, : msg.point_step * msg.width]
    rec = np.ascontiguousarray(rows).view(dtype).reshape(-1)
    points = np.stack([rec["x"], rec["y"], rec["z"]], axis=1).astype(np.float64)
    return points, {name: rec[name] for name in fields if name not in ("x", "y", "z")}


def bag_topics(path) -> dict[str, str]:
    """Topic -> message type of a ROS1 bag or ROS2 bag folder."""
    reader = _open_bag(path)
    try:
        return {c.topic: c.msgtype for c in reader.connections}
    finally:
        reader.close()


def _open_bag(path):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: bag does not exist")
    try:  # ROS2 bags without message definitions fall back to the Humble types
        reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
        reader.open()
    except Exception as exc:  # rosbags raises its own reader errors for malformed bags
        raise InputError(f"{path}: cannot be read as a ROS1 bag or ROS2 bag folder "
                         f"({type(exc).__name__}: {exc})") from None
    return reader


def iter_bag(path, topic: str | None = None) -> Iterator[Scan]:
    """Scans of a PointCloud2 topic (the only one when ``topic`` is None); timestamps from the header."""
    reader = _open_bag(path)
    try:
        clouds = sorted({c.topic for c in reader.connections if c.msgtype == POINTCLOUD2})
        topics = sorted({c.topic for c in reader.connections})
        listed = ", ".join(clouds) or "none; topics: " + ", ".join(topics)
        if topic is None:
            if len(clouds) != 1:
                raise InputError(f"{path}: {len(clouds)} PointCloud2 topics ({listed}); "
                                 "name one with --topic")
            topic = clouds[0]
        conns = [c for c in reader.connections if c.topic == topic]
        if not conns:
            raise InputError(f"{path}: no topic {topic!r} (PointCloud2 topics: {listed})")
        if conns[0].msgtype != POINTCLOUD2:
            raise InputError(f"{path}: topic {topic!r} is {conns[0].msgtype}, not {POINTCLOUD2}")
        messages = reader.messages(connections=conns)
        for i in itertools.count():
            source = f"{path}:{topic}#{i}"
            try:  # a damaged bag fails inside rosbags or numpy in many ways: say which message
                conn, _, raw = next(messages)
                msg = reader.deserialize(raw, conn.msgtype)
                stamp = msg.header.stamp.sec + 1e-9 * msg.header.stamp.nanosec
                points, extra = pointcloud2_arrays(msg, source)
            except StopIteration:
                return
            except BimlocError:
                raise
            except Exception as exc:
                raise InputError(f"{source}: damaged message ({type(exc).__name__}: {exc})") from None
            times = None
            for field in TIME_FIELDS:
                if field in extra:
                    times = _relative_times(extra[field], field, stamp)
                    break
            yield _finite_scan(points, times, stamp, source)
    finally:
        reader.close()


def open_scans(scans=None, bag=None, topic=None, rate_hz=None) -> Iterator[Scan]:
    """Scans from a folder (``scans``) or a bag (``bag``), in time order."""
    if (scans is None) == (bag is None):
        raise InputError("give exactly one of a scan folder or a bag")
    return iter_bag(bag, topic) if bag is not None else iter_scan_folder(scans, rate_hz)


def write_scan_folder(folder, scans, fmt: str = "pcd") -> None:
    """Scans as ``<index>.pcd`` (binary; field ``time`` when they carry times) or KITTI ``.bin`` files
    plus ``scans.txt``."""
    from ..fileio import atomic_path, write_text

    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    lines = ["# timestamp filename"]
    for k, scan in enumerate(scans):
        name = f"{k:06d}.{fmt}"
        if fmt == "bin":
            data = np.zeros((len(scan.points), 4), dtype=np.float32)
            data[:, :3] = scan.points
            with atomic_path(folder / name) as tmp:
                data.tofile(tmp)
        else:
            fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4")]
            fields += [("time", "<f4")] if scan.times is not None else []
            rec = np.zeros(len(scan.points), dtype=fields)
            rec["x"], rec["y"], rec["z"] = scan.points.T
            if scan.times is not None:
                rec["time"] = scan.times
            names = " ".join(f[0] for f in fields)
            header = (f"# .PCD v0.7\nVERSION 0.7\nFIELDS {names}\nSIZE {' '.join('4' * len(fields))}\n"
                      f"TYPE {' '.join('F' * len(fields))}\nCOUNT {' '.join('1' * len(fields))}\n"
                      f"WIDTH {len(rec)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(rec)}\n"
                      "DATA binary\n")
            with atomic_path(folder / name) as tmp:
                tmp.write_bytes(header.encode("ascii") + rec.tobytes())
        lines.append(f"{scan.timestamp:.6f} {name}")
    write_text(folder / "scans.txt", "\n".join(lines) + "\n")
