"""Trajectories: TUM, KITTI, EuRoC ground-truth CSV, RTAB-Map pose exports and RTAB-Map databases.

A trajectory is (timestamps: (N,) seconds, strictly increasing; poses: (N, 4, 4) float64 sensor-to-world).

- TUM: ``timestamp tx ty tz qx qy qz qw`` per line (seconds, metres, Hamilton quaternion), '#' comments.
- KITTI: 12 numbers per line, the first three rows of the 4x4 row-major; no timestamps (a times file
  with one timestamp per line pairs with it, else the line index is the timestamp).
- EuRoC ground truth CSV: ``timestamp [ns], px, py, pz, qw, qx, qy, qz[, ...]`` (quaternion w first).
- RTAB-Map ``poses.txt`` (``exportPoses`` format ids): 0 raw (12 numbers, RTAB-Map's ROS frame: x forward,
  y left, z up), 1 RGBD-SLAM (TUM columns in the motion-capture frame, converted back here), 2 KITTI
  (12 numbers in the optical frame, converted back), 10 TUM columns in the ROS frame, 11 = 10 + node id.
  Poses read from RTAB-Map are of its body (base) frame; apply extrinsics for the camera or LiDAR.
- RTAB-Map database (``.db``, sqlite3): optimized poses from ``Admin.opt_ids/opt_poses`` when present,
  else the odometry poses of ``Node.pose`` (12 float32, 3x4 row-major), timestamps from ``Node.stamp``.
"""

from __future__ import annotations

import sqlite3
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fileio import atomic_path, write_text
from ..transforms import interpolate_pose, make_pose, matrix_to_quat, quat_to_matrix
from .values import read_text

FORMATS = ("tum", "kitti", "euroc", "rtabmap", "rtabmap-db")


@dataclass
class Trajectory:
    timestamps: np.ndarray  # (N,) seconds
    poses: np.ndarray  # (N, 4, 4) sensor-to-world

    def __len__(self) -> int:
        return len(self.timestamps)

    @property
    def positions(self) -> np.ndarray:
        return self.poses[:, :3, 3]

    def pose_at(self, t: float, tolerance_s: float = 0.02, max_gap_s: float = 0.5):
        """Pose for time ``t``: the nearest within ``tolerance_s``, else interpolated (linear position,
        slerp rotation) between neighbours less than ``max_gap_s`` apart, else None. Returns
        (pose, how) with how in {'nearest', 'interpolated', None}."""
        ts = self.timestamps
        i = int(np.searchsorted(ts, t))
        cands = [j for j in (i - 1, i) if 0 <= j < len(ts)]
        if not cands:
            return None, None
        j = min(cands, key=lambda k: abs(ts[k] - t))
        if abs(ts[j] - t) <= tolerance_s:
            return self.poses[j].copy(), "nearest"
        if 0 < i < len(ts) and ts[i] - ts[i - 1] < max_gap_s:
            a = (t - ts[i - 1]) / (ts[i] - ts[i - 1])
            return interpolate_pose(self.poses[i - 1], self.poses[i], a), "interpolated"
        return None, None

    def transformed(self, world: np.ndarray | None = None, sensor: np.ndarray | None = None) -> Trajectory:
        """``world @ T @ sensor`` for every pose: ``world`` maps this trajectory's world frame into another
        (a similarity keeps its scale on the positions only), ``sensor`` is a sensor-to-body extrinsic."""
        poses = self.poses.copy()
        if sensor is not None:
            poses = poses @ sensor
        if world is not None:
            s = np.cbrt(np.linalg.det(world[:3, :3]))
            R = world[:3, :3] / s
            out = np.empty_like(poses)
            out[:, :3, :3] = R @ poses[:, :3, :3]
            out[:, :3, 3] = poses[:, :3, 3] @ world[:3, :3].T + world[:3, 3]
            out[:, 3] = (0.0, 0.0, 0.0, 1.0)
            poses = out
        return Trajectory(self.timestamps.copy(), poses)


# --- parsing helpers ----------------------------------------------------------------------------------
def _rows(path: Path, columns: tuple[int, ...], layout: str, sep: str | None = None):
    """(line number, float row) for every data line; errors name the file and line."""
    if not path.is_file():
        raise InputError(f"{path}: trajectory file does not exist")
    for lineno, line in enumerate(read_text(path, "trajectory file").splitlines(), 1):
        s = line.strip()
        if not s or s.startswith(("#", "%")):
            continue
        parts = s.split(sep) if sep else s.replace(",", " ").split()
        if len(parts) not in columns:
            want = " or ".join(map(str, columns))
            raise InputError(f"{path}:{lineno}: expected {want} columns '{layout}', got {len(parts)}")
        try:
            vals = np.array([float(p) for p in parts])
        except ValueError:
            raise InputError(f"{path}:{lineno}: non-numeric field in {s!r}") from None
        if not np.all(np.isfinite(vals)):
            raise InputError(f"{path}:{lineno}: NaN or infinite value in {s!r}")
        yield lineno, vals


def _pose_from_quat(path, lineno, xyz, q_xyzw) -> np.ndarray:
    n = np.linalg.norm(q_xyzw)
    if not 0.5 < n < 1.5:
        raise InputError(f"{path}:{lineno}: quaternion norm {n:.3f} is not ~1")
    return make_pose(quat_to_matrix(q_xyzw), xyz)


def _pose_from_12(path, lineno, vals) -> np.ndarray:
    if not np.isfinite(vals).all():
        raise InputError(f"{path}:{lineno}: the pose holds NaN or infinite values")
    T = np.eye(4)
    T[:3, :] = vals.reshape(3, 4)
    if abs(np.linalg.det(T[:3, :3]) - 1.0) > 0.05:
        det = np.linalg.det(T[:3, :3])
        raise InputError(f"{path}:{lineno}: the 3x3 part is not a rotation (determinant {det:.3f})")
    return T


def _check_sorted(path, ts: list, linenos: list) -> None:
    for k in range(1, len(ts)):
        if ts[k] <= ts[k - 1]:
            raise InputError(f"{path}:{linenos[k]}: timestamp {ts[k]!r} is not after the previous one "
                             f"({ts[k - 1]!r}); timestamps must be sorted and unique")


def _finish(path, ts, poses, linenos, as_is: bool = False) -> Trajectory:
    if not ts:
        raise InputError(f"{path}: no poses found")
    if not as_is:
        _check_sorted(path, ts, linenos)
    return Trajectory(np.array(ts, dtype=np.float64), np.array(poses))


def stamp_order(ts) -> dict:
    """How far a trajectory's timestamps are from strictly increasing: ``repeated`` (equal to the previous
    one) and ``decreasing`` counts, as evaluate reports them."""
    d = np.diff(np.asarray(ts, dtype=np.float64))
    return {"repeated": int(np.sum(d == 0)), "decreasing": int(np.sum(d < 0))}


# --- TUM ----------------------------------------------------------------------------------------------
def read_tum(path, as_is: bool = False) -> Trajectory:
    """Read a TUM file; errors name the file and line. Timestamps must be strictly increasing, unless
    ``as_is`` (evo's reading: every row kept in file order, repeated and unsorted stamps included)."""
    path = Path(path)
    ts, poses, lines = [], [], []
    for lineno, v in _rows(path, (8,), "timestamp tx ty tz qx qy qz qw"):
        if ts and v[0] <= ts[-1] and not as_is:
            _check_sorted(path, [ts[-1], v[0]], [lines[-1], lineno])
        ts.append(v[0])
        lines.append(lineno)
        poses.append(_pose_from_quat(path, lineno, v[1:4], v[4:8]))
    return _finish(path, ts, poses, lines, as_is)


def format_tum_line(t: float, T: np.ndarray) -> str:
    q = matrix_to_quat(T[:3, :3])
    p = T[:3, 3]
    return (f"{t:.6f} {p[0]:.9f} {p[1]:.9f} {p[2]:.9f} "
            f"{q[0]:.12f} {q[1]:.12f} {q[2]:.12f} {q[3]:.12f}")


def write_tum(path, traj: Trajectory, header: str | None = None) -> None:
    """Write atomically; ``header`` becomes '#' comment lines."""
    lines = [f"# {h}" for h in (header or "").splitlines()]
    lines += [format_tum_line(t, T) for t, T in zip(traj.timestamps, traj.poses, strict=True)]
    write_text(path, "\n".join(lines) + "\n")


# --- KITTI --------------------------------------------------------------------------------------------
def read_times(path) -> np.ndarray:
    """A KITTI times file: one timestamp (seconds) per line."""
    path = Path(path)
    ts, lines = [], []
    for lineno, v in _rows(path, (1,), "timestamp"):
        ts.append(v[0])
        lines.append(lineno)
    if not ts:
        raise InputError(f"{path}: no timestamps found")
    _check_sorted(path, ts, lines)
    return np.array(ts)


def read_kitti(path, times=None) -> Trajectory:
    """Read a KITTI pose file; ``times`` (a times file or an array) gives the timestamps, else 0, 1, 2, ..."""
    path = Path(path)
    poses = [_pose_from_12(path, n, v) for n, v in _rows(path, (12,), "r11 r12 r13 tx r21 ... r33 tz")]
    if not poses:
        raise InputError(f"{path}: no poses found")
    if times is None:
        ts = np.arange(len(poses), dtype=np.float64)
    else:
        ts = read_times(times) if isinstance(times, str | Path) else np.asarray(times, dtype=np.float64)
        if len(ts) != len(poses):
            raise InputError(f"{path}: {len(poses)} poses but {len(ts)} timestamps in {times}")
    return Trajectory(ts, np.array(poses))


def format_kitti_line(T: np.ndarray) -> str:
    return " ".join(f"{v:.12e}" for v in T[:3, :].ravel())


def write_kitti(path, traj: Trajectory, times_path=None) -> None:
    write_text(path, "".join(format_kitti_line(T) + "\n" for T in traj.poses))
    if times_path is not None:
        write_text(times_path, "".join(f"{t:.9f}\n" for t in traj.timestamps))


# --- EuRoC --------------------------------------------------------------------------------------------
EUROC_HEADER = ("#timestamp [ns], p_RS_R_x [m], p_RS_R_y [m], p_RS_R_z [m], "
                "q_RS_w [], q_RS_x [], q_RS_y [], q_RS_z []")


def read_euroc(path, as_is: bool = False) -> Trajectory:
    """EuRoC ground truth CSV: nanosecond timestamps, position, quaternion w x y z (extra columns ignored);
    ``as_is`` as read_tum."""
    path = Path(path)
    ts, poses, lines = [], [], []
    layout = "timestamp_ns, px, py, pz, qw, qx, qy, qz[, ...]"
    for lineno, v in _rows(path, tuple(range(8, 30)), layout, sep=","):
        ts.append(v[0] / 1e9)  # as evo does: float nanoseconds / 1e9
        lines.append(lineno)
        poses.append(_pose_from_quat(path, lineno, v[1:4], v[[5, 6, 7, 4]]))
    return _finish(path, ts, poses, lines, as_is)


def write_euroc(path, traj: Trajectory) -> None:
    rows = [EUROC_HEADER]
    for t, T in zip(traj.timestamps, traj.poses, strict=True):
        q = matrix_to_quat(T[:3, :3])
        p = T[:3, 3]
        rows.append(f"{int(round(t * 1e9))},{p[0]:.9f},{p[1]:.9f},{p[2]:.9f},"
                    f"{q[3]:.12f},{q[0]:.12f},{q[1]:.12f},{q[2]:.12f}")
    write_text(path, "\n".join(rows) + "\n")


# --- RTAB-Map -----------------------------------------------------------------------------------------
# exportPoses' frame changes (rtabmap/core/Graph.cpp): format 1 puts the pose in the motion-capture world
# and optical body axes, format 2 (KITTI) in optical axes.
_RTAB_OPTICAL = make_pose(np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]]), np.zeros(3))
_RTAB_MOCAP = make_pose(np.array([[0.0, 0, 1], [0, -1, 0], [1, 0, 0]]), np.zeros(3))
RTABMAP_FORMATS = {0: "raw", 1: "rgbd-slam", 2: "kitti", 10: "rgbd-slam-ros", 11: "rgbd-slam-ros-id"}


def _rtab_from_file(T, fmt):
    if fmt == 1:
        return _RTAB_MOCAP @ _RTAB_OPTICAL @ T @ np.linalg.inv(_RTAB_OPTICAL)
    if fmt == 2:
        return _RTAB_OPTICAL @ T @ np.linalg.inv(_RTAB_OPTICAL)
    return T


def _rtab_to_file(T, fmt):
    if fmt == 1:
        return np.linalg.inv(_RTAB_OPTICAL) @ np.linalg.inv(_RTAB_MOCAP) @ T @ _RTAB_OPTICAL
    if fmt == 2:
        return np.linalg.inv(_RTAB_OPTICAL) @ T @ _RTAB_OPTICAL
    return T


def read_rtabmap_poses(path, format_id: int | None = None, times=None) -> Trajectory:
    """An RTAB-Map ``poses.txt``; ``format_id`` as RTAB-Map's exportPoses (0, 1, 2, 10, 11). When None it
    follows the column count: 12 -> 0 (raw), 8 -> 10, 9 -> 11. Poses are returned in RTAB-Map's ROS frame."""
    path = Path(path)
    if format_id is None:
        format_id = {12: 0, 8: 10, 9: 11}.get(_first_row_columns(path), 10)
    if format_id not in RTABMAP_FORMATS:
        raise InputError(f"{path}: RTAB-Map pose format {format_id} is not supported "
                         f"(supported: {', '.join(f'{k}={v}' for k, v in RTABMAP_FORMATS.items())})")
    if format_id in (0, 2):
        traj = read_kitti(path, times)
        traj.poses = np.array([_rtab_from_file(T, format_id) for T in traj.poses])
        return traj
    ncols = 9 if format_id == 11 else 8
    ts, poses, lines = [], [], []
    layout = "stamp x y z qx qy qz qw" + (" id" if ncols == 9 else "")
    for lineno, v in _rows(path, (ncols,), layout):
        ts.append(v[0])
        lines.append(lineno)
        poses.append(_rtab_from_file(_pose_from_quat(path, lineno, v[1:4], v[4:8]), format_id))
    return _finish(path, ts, poses, lines)


def write_rtabmap_poses(path, traj: Trajectory, format_id: int = 10, ids=None) -> None:
    """Write as RTAB-Map's exportPoses would (formats 0, 1, 2, 10, 11), at full precision."""
    if format_id in (0, 2):
        write_text(path, "".join(format_kitti_line(_rtab_to_file(T, format_id)) + "\n" for T in traj.poses))
        return
    ids = np.arange(1, len(traj) + 1) if ids is None else ids
    header = "#timestamp x y z qx qy qz qw" + (" id" if format_id == 11 else "")
    lines = [header]
    for k, (t, T) in enumerate(zip(traj.timestamps, traj.poses, strict=True)):
        line = format_tum_line(t, _rtab_to_file(T, format_id))
        lines.append(line + (f" {int(ids[k])}" if format_id == 11 else ""))
    write_text(path, "\n".join(lines) + "\n")


def _cv_mat_blob(blob: bytes, path, what: str, max_bytes: int) -> bytes:
    """RTAB-Map's compressData2: zlib data followed by int32 rows, cols, type. At most ``max_bytes`` are
    unpacked (what the Node table can justify), so a small blob cannot allocate gigabytes."""
    if not isinstance(blob, bytes) or len(blob) < 12:
        raise InputError(f"{path}: Admin.{what} is not a compressed matrix (a blob of at least 12 bytes)")
    try:
        z = zlib.decompressobj()
        out = z.decompress(blob[:-12], max_bytes + 1)
    except zlib.error:
        raise InputError(f"{path}: Admin.{what} is not a zlib-compressed matrix") from None
    if len(out) > max_bytes:
        raise InputError(f"{path}: Admin.{what} unpacks to more than the {max_bytes} bytes its nodes need")
    return out


def read_rtabmap_db(path, optimized: bool = True) -> Trajectory:
    """Poses of an RTAB-Map database: the optimized graph (Admin.opt_poses) when present and
    ``optimized``, else the Node table's odometry poses; timestamps from Node.stamp."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: RTAB-Map database does not exist")
    try:
        con = sqlite3.connect(f"file:{path}?mode=ro", uri=True)
        try:
            nodes = con.execute("SELECT id, stamp, pose FROM Node ORDER BY id").fetchall()
            opt = None
            if optimized:
                tables = {r[0] for r in con.execute("SELECT name FROM sqlite_master WHERE type='table'")}
                if "Admin" in tables:
                    opt = con.execute("SELECT opt_ids, opt_poses FROM Admin "
                                      "WHERE opt_poses IS NOT NULL").fetchone()
        finally:
            con.close()
    except (sqlite3.DatabaseError, UnicodeDecodeError) as exc:  # text that is not UTF-8 fails on fetch
        raise InputError(f"{path}: not an RTAB-Map database ({exc})") from None
    stamp_of, pose_of = {}, {}
    for node_id, stamp, blob in nodes:
        if blob is None or len(blob) != 48:
            raise InputError(f"{path}: Node {node_id}: pose blob must be 12 float32 (48 bytes)")
        pose_of[node_id] = np.array(struct.unpack("<12f", blob), dtype=np.float64)
        if isinstance(stamp, bool) or not isinstance(stamp, int | float) or not np.isfinite(stamp):
            raise InputError(f"{path}: Node {node_id}: stamp must be a finite number, got {stamp!r}")
        stamp_of[node_id] = float(stamp)
    if opt is not None:
        n = len(nodes)
        ids_raw = _cv_mat_blob(opt[0], path, "opt_ids", 4 * n)
        vals_raw = _cv_mat_blob(opt[1], path, "opt_poses", 48 * n)
        if len(ids_raw) % 4 or len(vals_raw) % 4:
            raise InputError(f"{path}: Admin.opt_ids/opt_poses are not whole int32/float32 arrays")
        ids = np.frombuffer(ids_raw, dtype="<i4")
        vals = np.frombuffer(vals_raw, dtype="<f4").astype(np.float64)
        if len(vals) != 12 * len(ids):
            raise InputError(f"{path}: Admin.opt_poses holds {len(vals)} values for {len(ids)} ids")
        missing = [int(i) for i in ids if int(i) not in stamp_of]
        if missing:
            raise InputError(f"{path}: optimized node ids {missing[:5]} have no Node row")
        pose_of = {int(i): vals[12 * k:12 * k + 12] for k, i in enumerate(ids)}
    if not pose_of:
        raise InputError(f"{path}: no poses in the Node table")
    order = sorted(pose_of, key=lambda i: stamp_of[i])
    ts = [stamp_of[i] for i in order]
    poses = [_pose_from_12(path, f"Node {i}", pose_of[i]) for i in order]
    for k in range(1, len(ts)):
        if ts[k] <= ts[k - 1]:
            raise InputError(f"{path}: Node {order[k]}: stamp {ts[k]!r} duplicates node {order[k - 1]}'s")
    return Trajectory(np.array(ts), np.array(poses))


def write_rtabmap_db(path, traj: Trajectory, optimized: Trajectory | None = None) -> None:
    """A minimal RTAB-Map database (Node id/map_id/weight/stamp/pose and Admin opt_ids/opt_poses),
    following RTAB-Map's schema; for tests and for handing poses back to RTAB-Map tools."""
    with atomic_path(path) as tmp:
        con = sqlite3.connect(tmp)
        try:
            con.execute("CREATE TABLE Node (id INTEGER NOT NULL, map_id INTEGER NOT NULL, weight INTEGER, "
                        "stamp FLOAT, pose BLOB, ground_truth_pose BLOB, label TEXT, PRIMARY KEY (id))")
            con.execute("CREATE TABLE Admin (version TEXT, opt_ids BLOB, opt_poses BLOB)")
            for k, (t, T) in enumerate(zip(traj.timestamps, traj.poses, strict=True), 1):
                blob = struct.pack("<12f", *T[:3, :].ravel())
                con.execute("INSERT INTO Node (id, map_id, weight, stamp, pose) VALUES (?, 0, 0, ?, ?)",
                            (k, float(t), blob))
            opt_ids = opt_poses = None
            if optimized is not None:
                n = len(optimized)
                ids = np.arange(1, n + 1, dtype="<i4")
                opt_ids = zlib.compress(ids.tobytes()) + struct.pack("<3i", 1, n, 4)
                vals = optimized.poses[:, :3, :].reshape(-1).astype("<f4")
                opt_poses = zlib.compress(vals.tobytes()) + struct.pack("<3i", 1, 12 * n, 5)
            con.execute("INSERT INTO Admin VALUES ('0.21.0', ?, ?)", (opt_ids, opt_poses))
            con.commit()
        finally:
            con.close()


# --- any format ---------------------------------------------------------------------------------------
def _first_row_columns(path: Path) -> int:
    if not path.is_file():
        raise InputError(f"{path}: trajectory file does not exist")
    with path.open(encoding="utf-8", errors="replace") as fh:
        for line in fh:
            s = line.strip()
            if s and not s.startswith(("#", "%")):
                return len(s.replace(",", " ").split())
    raise InputError(f"{path}: no poses found")


def detect_format(path) -> str:
    """'tum', 'kitti', 'euroc', 'rtabmap' (9 columns: stamp pose id) or 'rtabmap-db' from the file."""
    path = Path(path)
    if path.suffix.lower() == ".db":
        return "rtabmap-db"
    if not path.is_file():
        raise InputError(f"{path}: trajectory file does not exist")
    with path.open("rb") as fh:
        head = fh.read(4096).decode("utf-8", errors="replace")
    if head.startswith("SQLite format 3"):
        return "rtabmap-db"
    first = next((s.strip() for s in head.splitlines() if s.strip() and not s.strip().startswith("#")), "")
    if path.suffix.lower() == ".csv" or "[ns]" in head or first.count(",") >= 7:
        return "euroc"
    n = _first_row_columns(path)
    return {8: "tum", 12: "kitti", 9: "rtabmap"}.get(n) or _unknown(path, n)


def _unknown(path, n):
    raise InputError(f"{path}: cannot tell the trajectory format from {n} columns "
                     "(TUM has 8, KITTI 12, RTAB-Map with ids 9, EuRoC CSV >= 8 comma-separated)")


def read_trajectory(path, format: str | None = None, times=None, as_is: bool = False) -> Trajectory:
    """Read any supported trajectory file; ``format`` in FORMATS or None to detect it. ``as_is`` keeps
    TUM/EuRoC rows in file order with repeated or unsorted stamps (as evo reads them)."""
    path = Path(path)
    if not path.exists():
        raise InputError(f"{path}: trajectory file does not exist")
    fmt = format or detect_format(path)
    readers = {"tum": lambda p: read_tum(p, as_is), "euroc": lambda p: read_euroc(p, as_is),
               "rtabmap-db": read_rtabmap_db,
               "kitti": lambda p: read_kitti(p, times),
               "rtabmap": lambda p: read_rtabmap_poses(p, times=times)}
    if fmt not in readers:
        raise InputError(f"{path}: unknown trajectory format {fmt!r} (expected one of {', '.join(FORMATS)})")
    return readers[fmt](path)
