"""Point clouds: PLY and PCD (ascii, binary, binary_compressed) through open3d; XYZ and PTS text; LAS/LAZ
(laspy) and E57 (pye57) as optional extras imported on demand.

A PointCloud keeps float64 coordinates in the file's frame (metres; a georeferenced LAS keeps its large
offsets — the Blender layer subtracts the scene's false origin). Colours are float (N, 3) in [0, 1].
Invalid points (NaN, as in PCL's organized clouds) are dropped and counted in ``n_invalid``; text
formats reject NaN with the line. E57 scans are returned in the file's world frame with their scan poses.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass, field, replace
from pathlib import Path

import numpy as np

from ..errors import InputError
from ..fileio import atomic_path
from ..transforms import make_pose, matrix_to_quat, quat_to_matrix
from .cloud_headers import check_las_header, check_ply_cloud, parse_pcd_header
from .values import read_text

OPEN3D_SUFFIXES = (".ply", ".pcd")
TEXT_SUFFIXES = (".xyz", ".pts", ".txt")
EXTRA_SUFFIXES = {".las": "laspy", ".laz": "laspy", ".e57": "pye57"}
SUFFIXES = OPEN3D_SUFFIXES + TEXT_SUFFIXES + tuple(EXTRA_SUFFIXES)
PCD_MODES = ("ascii", "binary", "binary_compressed")


@dataclass
class PointCloud:
    points: np.ndarray  # (N, 3) float64, metres
    colors: np.ndarray | None = None  # (N, 3) in [0, 1]
    normals: np.ndarray | None = None  # (N, 3) unit
    intensity: np.ndarray | None = None  # (N,)
    scan_poses: list[np.ndarray] = field(default_factory=list)  # sensor-to-world 4x4 per scan (E57)
    n_invalid: int = 0  # points dropped as NaN/inf when reading

    def __len__(self) -> int:
        return len(self.points)

    def subset(self, index) -> PointCloud:
        def pick(a):
            return None if a is None else a[index]

        return replace(self, points=self.points[index], colors=pick(self.colors), normals=pick(self.normals),
                       intensity=pick(self.intensity))

    def decimated(self, max_points: int, seed: int = 0) -> PointCloud:
        """A uniform random subset of at most ``max_points`` points (order kept)."""
        if len(self) <= max_points:
            return self
        index = np.sort(np.random.default_rng(seed).choice(len(self), max_points, replace=False))
        return self.subset(index)

    def transformed(self, T: np.ndarray) -> PointCloud:
        """Points (and normals, scan poses) moved by a 4x4 similarity."""
        A = np.asarray(T, dtype=np.float64)
        s = np.cbrt(np.linalg.det(A[:3, :3]))
        R = A[:3, :3] / s
        poses = []
        for P in self.scan_poses:
            Q = np.eye(4)
            Q[:3, :3] = R @ P[:3, :3]
            Q[:3, 3] = A[:3, :3] @ P[:3, 3] + A[:3, 3]
            poses.append(Q)
        return replace(self, points=self.points @ A[:3, :3].T + A[:3, 3],
                       normals=None if self.normals is None else self.normals @ R.T, scan_poses=poses)


def require_extra(module: str, suffix: str):
    """Import an optional reader (laspy, pye57) or say which extra to install."""
    try:
        return importlib.import_module(module)
    except ImportError:
        extra = f"{module} lazrs" if suffix == ".laz" else module
        raise InputError(f"reading {suffix} files needs the optional package {module!r}: install it into "
                         f"Blender's Python (pip install {extra})") from None


def _finish(path, pts, colors=None, normals=None, intensity=None, scan_poses=(), finite_required=False):
    pts = np.asarray(pts, dtype=np.float64).reshape(-1, 3)
    ok = np.isfinite(pts).all(axis=1)
    cloud = PointCloud(pts, colors, normals, intensity, list(scan_poses))
    if not ok.all():
        if finite_required:
            k = int(np.argmin(ok))
            raise InputError(f"{path}: point {k + 1} is not finite ({pts[k].tolist()})")
        cloud = cloud.subset(ok)
        cloud.n_invalid = int((~ok).sum())
    if len(cloud) == 0:
        extra = f" ({cloud.n_invalid} invalid points dropped)" if cloud.n_invalid else ""
        raise InputError(f"{path}: the cloud has no points{extra}")
    return cloud


# --- open3d: PLY, PCD -----------------------------------------------------------------------------------
def _read_open3d(path: Path) -> PointCloud:
    """PLY/PCD through open3d, after the header and the body's size were checked in Python."""
    import open3d as o3d

    if path.suffix.lower() == ".ply":
        n = next(e.count for e in check_ply_cloud(path).elements if e.name == "vertex")
    else:
        n = parse_pcd_header(path).points
    pc = o3d.io.read_point_cloud(str(path), format="ply" if path.suffix.lower() == ".ply" else "pcd",
                                 remove_nan_points=False, remove_infinite_points=False)
    pts = np.asarray(pc.points)
    if len(pts) != n:
        raise InputError(f"{path}: malformed data: the header announces {n} points, open3d read {len(pts)}")
    colors = np.asarray(pc.colors).copy() if pc.has_colors() else None
    normals = np.asarray(pc.normals).copy() if pc.has_normals() else None
    return _finish(path, pts.copy(), colors, normals)


def _write_open3d(path: Path, cloud: PointCloud, pcd_mode: str) -> None:
    import open3d as o3d

    if pcd_mode not in PCD_MODES:
        raise InputError(f"PCD mode must be one of {', '.join(PCD_MODES)}, not {pcd_mode!r}")
    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(cloud.points))
    if cloud.colors is not None:
        pc.colors = o3d.utility.Vector3dVector(np.asarray(cloud.colors, dtype=np.float64))
    if cloud.normals is not None:
        pc.normals = o3d.utility.Vector3dVector(np.asarray(cloud.normals, dtype=np.float64))
    with atomic_path(path) as tmp:
        ok = o3d.io.write_point_cloud(str(tmp), pc, write_ascii=(pcd_mode == "ascii"),
                                      compressed=(pcd_mode == "binary_compressed"))
        if not ok:
            raise InputError(f"{path}: open3d could not write the cloud")


# --- XYZ / PTS text ---------------------------------------------------------------------------------------
# Columns: x y z | x y z intensity | x y z r g b | x y z intensity r g b (Leica PTS); colours 0-255.
_TEXT_LAYOUTS = {3: "x y z", 4: "x y z intensity", 6: "x y z r g b", 7: "x y z intensity r g b"}


def _read_text(path: Path) -> PointCloud:
    rows, lines, ncols = [], [], None
    for lineno, line in enumerate(read_text(path, "point cloud file").splitlines(), 1):
        s = line.strip()
        if not s or s.startswith(("#", "//")):
            continue
        parts = s.replace(",", " ").split()
        if ncols is None and len(parts) == 1 and path.suffix.lower() == ".pts":
            continue  # PTS point count
        if ncols is None:
            if len(parts) not in _TEXT_LAYOUTS:
                raise InputError(f"{path}:{lineno}: expected 3, 4, 6 or 7 columns "
                                 f"({'; '.join(_TEXT_LAYOUTS.values())}), got {len(parts)}")
            ncols = len(parts)
        elif len(parts) != ncols:
            raise InputError(f"{path}:{lineno}: expected {ncols} columns '{_TEXT_LAYOUTS[ncols]}' as on "
                             f"line {lines[0]}, got {len(parts)}")
        try:
            vals = [float(p) for p in parts]
        except ValueError:
            raise InputError(f"{path}:{lineno}: non-numeric field in {s!r}") from None
        if not all(np.isfinite(vals)):
            raise InputError(f"{path}:{lineno}: NaN or infinite value in {s!r}")
        rows.append(vals)
        lines.append(lineno)
    if not rows:
        raise InputError(f"{path}: the cloud has no points")
    a = np.array(rows, dtype=np.float64)
    intensity = a[:, 3].copy() if ncols in (4, 7) else None
    colors = a[:, -3:] / 255.0 if ncols in (6, 7) else None
    if colors is not None and ((colors < 0).any() or (colors > 1).any()):
        k = int(np.argmax(((colors < 0) | (colors > 1)).any(axis=1)))
        raise InputError(f"{path}:{lines[k]}: colour outside 0..255")
    return _finish(path, a[:, :3], colors, None, intensity, finite_required=True)


def _write_text(path: Path, cloud: PointCloud) -> None:
    cols = [cloud.points]
    fmt = ["%.9f"] * 3
    pts_format = path.suffix.lower() == ".pts"
    if cloud.intensity is not None or (pts_format and cloud.colors is not None):
        inten = cloud.intensity if cloud.intensity is not None else np.zeros(len(cloud))
        cols.append(inten[:, None])
        fmt.append("%.6g")
    if cloud.colors is not None:
        cols.append(np.round(np.asarray(cloud.colors) * 255.0))
        fmt += ["%d"] * 3
    with atomic_path(path) as tmp:
        header = f"{len(cloud)}" if pts_format else ""
        np.savetxt(tmp, np.hstack(cols), fmt=" ".join(fmt), header=header, comments="")
        if not pts_format:  # np.savetxt wrote an empty first line for the empty header
            tmp.write_text(tmp.read_text().lstrip("\n"))


# --- LAS / LAZ (laspy) ------------------------------------------------------------------------------------
def _laz_backend(laspy, path: Path) -> None:
    if path.suffix.lower() == ".laz" and not laspy.LazBackend.detect_available():
        raise InputError(f"{path}: LAZ (compressed LAS) needs the optional package 'lazrs' (or 'laszip'): "
                         "install it into Blender's Python (pip install lazrs)")


def _read_las(path: Path) -> PointCloud:
    laspy = require_extra("laspy", path.suffix.lower())
    _laz_backend(laspy, path)
    count = check_las_header(path)
    if count == 0:
        raise InputError(f"{path}: the cloud has no points")
    try:
        las = laspy.read(str(path))
    except Exception as exc:  # laspy raises its own errors for malformed files
        raise InputError(f"{path}: cannot be read as LAS/LAZ ({type(exc).__name__}: {exc})") from None
    pts = np.column_stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)])
    if len(pts) != count:
        raise InputError(f"{path}: the header announces {count} points, laspy read {len(pts)}")
    colors = None
    if "red" in las.point_format.dimension_names:
        rgb = np.column_stack([las.red, las.green, las.blue]).astype(np.float64)
        colors = rgb / (255.0 if rgb.max() <= 255 else 65535.0)
    return _finish(path, pts, colors, None, np.asarray(las.intensity, dtype=np.float64))


def _write_las(path: Path, cloud: PointCloud, scale_m: float = 1e-4) -> None:
    laspy = require_extra("laspy", path.suffix.lower())
    _laz_backend(laspy, path)
    header = laspy.LasHeader(point_format=3 if cloud.colors is not None else 1, version="1.2")
    header.offsets = np.floor(cloud.points.min(axis=0))
    header.scales = np.full(3, scale_m)
    las = laspy.LasData(header)
    las.x, las.y, las.z = cloud.points.T
    if cloud.intensity is not None:
        las.intensity = np.clip(np.round(cloud.intensity), 0, 65535).astype(np.uint16)
    if cloud.colors is not None:
        rgb = np.clip(np.round(np.asarray(cloud.colors) * 65535.0), 0, 65535).astype(np.uint16)
        las.red, las.green, las.blue = rgb.T
    with atomic_path(path) as tmp:
        las.write(str(tmp))


# --- E57 (pye57) ------------------------------------------------------------------------------------------
def _read_e57(path: Path) -> PointCloud:
    pye57 = require_extra("pye57", ".e57")
    from pye57 import libe57

    try:
        e57 = pye57.E57(str(path))
    except Exception as exc:
        raise InputError(f"{path}: cannot be read as E57 ({type(exc).__name__}: {exc})") from None
    parts, poses = [], []
    try:
        for i in range(e57.scan_count):
            h = e57.get_header(i)
            n = h.point_count
            if not 0 <= n <= 8 * path.stat().st_size:  # E57 packs a point in well over 1/8 byte
                raise InputError(f"{path}: scan {i} announces {n} points, more than a "
                                 f"{path.stat().st_size}-byte file can hold")
            if "cartesianX" not in h.point_fields:
                raise InputError(f"{path}: scan {i}: only Cartesian E57 scans are supported")
            data, buffers = {}, libe57.VectorSourceDestBuffer()
            for name in h.point_fields:  # every field as float64 (also extensions such as nor:normalX)
                data[name] = np.empty(n, np.float64)
                buffers.append(libe57.SourceDestBuffer(e57.image_file, name, data[name], n, True, True))
            h.points.reader(buffers).read()
            w, x, y, z = np.asarray(h.rotation, dtype=np.float64)
            pose = make_pose(quat_to_matrix([x, y, z, w]), np.asarray(h.translation, dtype=np.float64))
            local = np.column_stack([data["cartesianX"], data["cartesianY"], data["cartesianZ"]])
            valid = data.get("cartesianInvalidState", np.zeros(n)) == 0
            part = {"points": local @ pose[:3, :3].T + pose[:3, 3], "valid": valid}
            if all(f"color{c}" in data for c in ("Red", "Green", "Blue")):
                rgb = np.column_stack([data["colorRed"], data["colorGreen"], data["colorBlue"]])
                part["colors"] = rgb / 255.0
            if "intensity" in data:
                part["intensity"] = data["intensity"]
            if all(f"nor:normal{c}" in data for c in "XYZ"):
                part["normals"] = np.column_stack([data[f"nor:normal{c}"] for c in "XYZ"]) @ pose[:3, :3].T
            parts.append(part)
            poses.append(pose)
    finally:
        e57.close()
    if not parts:
        raise InputError(f"{path}: the E57 file holds no scans")
    valid = np.concatenate([p["valid"] for p in parts])

    def joined(key):
        return np.concatenate([p[key] for p in parts])[valid] if all(key in p for p in parts) else None

    cloud = _finish(path, joined("points"), joined("colors"), joined("normals"), joined("intensity"), poses)
    cloud.n_invalid += int((~valid).sum())
    return cloud


def _write_e57(path: Path, cloud: PointCloud) -> None:
    """One scan in its sensor frame (the first scan pose, else identity). pye57 cannot write normals."""
    pye57 = require_extra("pye57", ".e57")
    pose = cloud.scan_poses[0] if cloud.scan_poses else np.eye(4)
    local = (cloud.points - pose[:3, 3]) @ pose[:3, :3]
    data = {"cartesianX": local[:, 0], "cartesianY": local[:, 1], "cartesianZ": local[:, 2]}
    if cloud.colors is not None:
        rgb = np.clip(np.round(np.asarray(cloud.colors) * 255.0), 0, 255).astype(np.uint8)
        data.update(colorRed=rgb[:, 0], colorGreen=rgb[:, 1], colorBlue=rgb[:, 2])
    if cloud.intensity is not None:
        data["intensity"] = np.asarray(cloud.intensity, dtype=np.float32)
    x, y, z, w = matrix_to_quat(pose[:3, :3])
    with atomic_path(path) as tmp:
        tmp.unlink()
        e57 = pye57.E57(str(tmp), mode="w")
        try:
            e57.write_scan_raw(data, rotation=np.array([w, x, y, z]), translation=pose[:3, 3].copy())
        finally:
            e57.close()


# --- dispatch ---------------------------------------------------------------------------------------------
def read_cloud(path) -> PointCloud:
    """Read any supported cloud, chosen by the file's suffix."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: point cloud file does not exist")
    suffix = path.suffix.lower()
    if suffix in OPEN3D_SUFFIXES:
        return _read_open3d(path)
    if suffix in TEXT_SUFFIXES:
        return _read_text(path)
    if suffix in (".las", ".laz"):
        return _read_las(path)
    if suffix == ".e57":
        return _read_e57(path)
    raise InputError(f"{path}: unknown point cloud type {suffix!r} (supported: {', '.join(SUFFIXES)})")


def write_cloud(path, cloud: PointCloud, pcd_mode: str = "binary") -> None:
    """Write atomically, format by suffix; ``pcd_mode`` for PCD: ascii, binary or binary_compressed."""
    path = Path(path)
    suffix = path.suffix.lower()
    if len(cloud) == 0:
        raise InputError(f"{path}: refusing to write an empty cloud")
    if suffix in OPEN3D_SUFFIXES:
        _write_open3d(path, cloud, pcd_mode)
    elif suffix in TEXT_SUFFIXES:
        _write_text(path, cloud)
    elif suffix in (".las", ".laz"):
        _write_las(path, cloud)
    elif suffix == ".e57":
        _write_e57(path, cloud)
    else:
        raise InputError(f"{path}: unknown point cloud type {suffix!r} (supported: {', '.join(SUFFIXES)})")
