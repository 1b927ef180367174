"""Aligning a cloud (and its trajectory) to the BIM: point pairs (Umeyama), point-to-plane ICP, global
registration (FPFH + RANSAC).

Transforms are 4x4 float64 similarities mapping source (cloud / SLAM) coordinates to target (BIM map)
coordinates, metres; the scale sits in the 3x3 part (``s R``). open3d is imported only where it is used.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .errors import ConvergenceError, GeometryError, InputError
from .fileio import read_json, write_json
from .progress import CancelFn, ProgressFn, check_cancel, no_progress

DEFAULT_VOXELS_M = (0.5, 0.25, 0.1, 0.04)  # a 0.5 m first level escapes repeated walls


@dataclass
class AlignResult:
    matrix: np.ndarray  # (4, 4) source -> target similarity
    method: str  # 'pairs' | 'icp' | 'global' | 'global+icp' | 'pairs+icp' ...
    rmse_m: float
    fitness: float | None = None  # share of source points with a correspondence (ICP, global)
    residuals_m: list[float] = field(default_factory=list)  # per pair (point pairs)
    # Global alignment: best score minus the second's, whether that is too small to trust, why, and the
    # rival alignments (dicts with "matrix", "score", ...; align_global.Hypothesis.to_dict), best first.
    confidence: float | None = None
    ambiguous: bool | None = None
    ambiguity: str = ""
    hypotheses: list[dict] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)  # e.g. picks that constrain rotation poorly

    @property
    def scale(self) -> float:
        return float(np.cbrt(np.linalg.det(self.matrix[:3, :3])))

    def to_dict(self) -> dict:
        return {"matrix": self.matrix.tolist(), "scale": self.scale, "rmse_m": float(self.rmse_m),
                "fitness": None if self.fitness is None else float(self.fitness), "method": self.method,
                "residuals_m": [float(r) for r in self.residuals_m],
                **({"confidence": float(self.confidence), "ambiguous": bool(self.ambiguous),
                    "ambiguity": self.ambiguity, "hypotheses": self.hypotheses}
                   if self.confidence is not None else {}),
                **({"warnings": list(self.warnings)} if self.warnings else {})}


# --- similarity from corresponding points --------------------------------------------------------------
def umeyama(src: np.ndarray, dst: np.ndarray, with_scale: bool = False):
    """Least-squares (R, t, s) with ``dst ≈ s R src + t`` (Umeyama 1991); src, dst (N, 3)."""
    x = np.asarray(src, dtype=np.float64)
    y = np.asarray(dst, dtype=np.float64)
    mx, my = x.mean(axis=0), y.mean(axis=0)
    xc, yc = x - mx, y - my
    cov = yc.T @ xc / len(x)
    U, d, Vt = np.linalg.svd(cov)
    S = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        S[2, 2] = -1.0
    R = U @ S @ Vt
    s = float(np.trace(np.diag(d) @ S) / np.mean(np.sum(xc * xc, axis=1))) if with_scale else 1.0
    return R, my - s * R @ mx, s


def similarity_matrix(R: np.ndarray, t, s: float = 1.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = s * np.asarray(R)
    T[:3, 3] = np.asarray(t, dtype=np.float64)
    return T


def transform_points(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    return np.asarray(points, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]


def check_picks(points: np.ndarray, what: str) -> None:
    """Refuse fewer than 3, coincident or collinear picks (GeometryError naming the picks)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) < 3:
        raise GeometryError(f"{what}: need at least 3 point pairs, got {len(p)}")
    extent = float(np.linalg.norm(p.max(axis=0) - p.min(axis=0)))
    d = np.linalg.norm(p[:, None] - p[None], axis=2)
    np.fill_diagonal(d, np.inf)
    i, j = np.unravel_index(np.argmin(d), d.shape)
    if d[i, j] <= max(1e-9, 1e-4 * extent):
        raise GeometryError(f"{what}: picks {min(i, j) + 1} and {max(i, j) + 1} coincide "
                            f"({d[i, j]:.2e} m apart); pick distinct points")
    sv = np.linalg.svd(p - p.mean(axis=0), compute_uv=False)
    if sv[1] <= 1e-3 * sv[0]:
        raise GeometryError(f"{what}: the {len(p)} picks are (nearly) collinear (spread across the line "
                            f"{sv[1] / sv[0]:.1e} of its length); pick at least one point off the line")


PICK_NOISE_M = 0.02  # typical picking error assumed by rotation_warnings
MAX_PICK_ROTATION_DEG = 0.5


def rotation_uncertainty_deg(points: np.ndarray, noise_m: float = PICK_NOISE_M) -> tuple[float, np.ndarray]:
    """(standard deviation in degrees, axis) of the rotation a least-squares fit of these picks would
    have about its worst-constrained axis, for ``noise_m`` of picking error per axis (linearised:
    information matrix sum(|p|² I - p pᵀ) / noise² over the centred picks)."""
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    c = p - p.mean(axis=0)
    H = (np.sum(c * c) * np.eye(3) - c.T @ c) / noise_m ** 2
    w, V = np.linalg.eigh(H)
    return float(np.degrees(1.0 / np.sqrt(max(w[0], 1e-300)))), V[:, 0]


def rotation_warnings(points: np.ndarray, noise_m: float = PICK_NOISE_M,
                      max_deg: float = MAX_PICK_ROTATION_DEG) -> list[str]:
    """Why these picks constrain the rotation poorly (near-collinear, small spread), or []."""
    sd, axis = rotation_uncertainty_deg(points, noise_m)
    if sd <= max_deg:
        return []
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    sv = np.linalg.svd(p - p.mean(axis=0), compute_uv=False)
    shape = ("nearly collinear" if sv[1] < 0.15 * sv[0]
             else f"spread over only {np.ptp(p, axis=0).max():.2f} m")
    return [f"the {len(p)} picks are {shape}: with {noise_m * 100:.0f} cm picking error the rotation about "
            f"axis {np.round(axis, 2).tolist()} is uncertain by ±{sd:.1f}°; add a pick far from the others "
            "(off their line or plane) before refining"]


def solve_pairs(source: np.ndarray, target: np.ndarray, with_scale: bool = False) -> AlignResult:
    """Similarity (or rigid) transform from >= 3 picked pairs; residuals per pair in metres; ``warnings``
    when the target picks constrain the rotation poorly (rotation_warnings)."""
    src = np.asarray(source, dtype=np.float64).reshape(-1, 3)
    dst = np.asarray(target, dtype=np.float64).reshape(-1, 3)
    if len(src) != len(dst):
        raise InputError(f"point pairs: {len(src)} source picks but {len(dst)} target picks")
    check_picks(src, "source picks")
    check_picks(dst, "target picks")
    R, t, s = umeyama(src, dst, with_scale)
    T = similarity_matrix(R, t, s)
    res = np.linalg.norm(transform_points(T, src) - dst, axis=1)
    return AlignResult(T, "pairs", float(np.sqrt(np.mean(res ** 2))), residuals_m=res.tolist(),
                       warnings=rotation_warnings(dst))


# --- ICP and global registration (open3d) --------------------------------------------------------------
def _cloud(points, normals=None):
    import open3d as o3d

    pc = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    if normals is not None:
        pc.normals = o3d.utility.Vector3dVector(np.asarray(normals, dtype=np.float64))
    return pc


def _prepared(pc, voxel: float, need_normals: bool):
    import open3d as o3d

    down = pc.voxel_down_sample(voxel)
    if need_normals and not down.has_normals():
        down.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2.5 * voxel, max_nn=30))
    return down


class MapLevels:
    """A map (points, normals) downsampled once per ICP level and kept, for repeated alignments against
    the same BIM map. With given normals (a BIM map), each level keeps one original point per voxel and
    normal direction, so the two faces of a thin wall or slab stay apart with their exact normals
    (averaging them would put a ghost surface mid-wall); without normals, voxel centroids with estimated
    normals."""

    def __init__(self, points: np.ndarray, normals: np.ndarray | None = None):
        self.cloud = _cloud(points, normals)
        self._normals = None if normals is None else np.asarray(normals, dtype=np.float64)
        self._points = np.asarray(points, dtype=np.float64)
        self._levels = {}

    def __len__(self) -> int:
        return len(self.cloud.points)

    def level(self, voxel: float):
        if voxel not in self._levels:
            if self._normals is None:
                self._levels[voxel] = _prepared(self.cloud, voxel, True)
            else:
                self._levels[voxel] = _cloud(*face_preserving_subsample(self._points, self._normals, voxel))
        return self._levels[voxel]


def face_preserving_subsample(points: np.ndarray, normals: np.ndarray, voxel: float):
    """One original (point, normal) per voxel and per normal direction (the 26 rounded unit directions),
    in the order of first occurrence."""
    key_v = np.floor(points / voxel).astype(np.int64)
    key_n = np.rint(normals * 1.4).astype(np.int64)  # components in {-1, 0, 1}: direction buckets
    keys = np.ascontiguousarray(np.hstack([key_v, key_n]))
    _, first = np.unique(keys.view(np.dtype((np.void, keys.dtype.itemsize * 6))).ravel(), return_index=True)
    first.sort()
    return points[first], normals[first]


def icp(source: np.ndarray, target, target_normals: np.ndarray | None = None,
        init: np.ndarray | None = None, voxels_m=DEFAULT_VOXELS_M, max_iterations: int = 40,
        tolerance: float = 1e-7, progress: ProgressFn = no_progress,
        cancelled: CancelFn | None = None) -> AlignResult:
    """Point-to-plane ICP of ``source`` onto ``target`` (the BIM map: points, or MapLevels to reuse its
    downsampled levels), coarse to fine over ``voxels_m`` with a Tukey robust kernel; ``init`` (a
    similarity) is applied first and kept in the result.
    Fitness and inlier RMSE are those of the finest level (correspondences within 1.5 voxels)."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    init = np.eye(4) if init is None else np.asarray(init, dtype=np.float64)
    src = _cloud(transform_points(init, source))
    tgt = target if isinstance(target, MapLevels) else MapLevels(target, target_normals)
    T = np.eye(4)
    result = None
    for k, voxel in enumerate(voxels_m):
        check_cancel(cancelled)
        progress(k, len(voxels_m), f"ICP at {voxel:.3f} m voxels")
        s_down = _prepared(src, voxel, False)
        t_down = tgt.level(voxel)
        if len(s_down.points) < 10 or len(t_down.points) < 10:
            raise GeometryError(f"ICP: too few points at {voxel} m voxels "
                                f"(source {len(s_down.points)}, target {len(t_down.points)})")
        max_dist = (3.0 if k == 0 else 1.5) * voxel
        est = reg.TransformationEstimationPointToPlane(reg.TukeyLoss(k=max_dist))
        result = reg.registration_icp(s_down, t_down, max_dist, T, est,
                                      reg.ICPConvergenceCriteria(tolerance, tolerance, max_iterations))
        T = np.asarray(result.transformation)
    progress(len(voxels_m), len(voxels_m), "ICP done")
    if result.fitness == 0.0:
        raise ConvergenceError("ICP found no correspondences: the initial alignment is too far off "
                               "(try point pairs or --global first)")
    return AlignResult(T @ init, "icp", float(result.inlier_rmse), fitness=float(result.fitness))


def global_registration(source: np.ndarray, target: np.ndarray, voxel_m: float = 0.15,
                        max_iterations: int = 100_000, confidence: float = 0.999, seed: int = 0,
                        target_normals: np.ndarray | None = None) -> AlignResult:
    """Rigid initial alignment without picks: FPFH features and RANSAC (open3d), at ``voxel_m``."""
    import open3d as o3d

    reg = o3d.pipelines.registration
    o3d.utility.random.seed(seed)
    feats = []
    clouds = []
    for pts, nrm in ((source, None), (target, target_normals)):
        down = _prepared(_cloud(pts, nrm), voxel_m, True)
        fpfh = reg.compute_fpfh_feature(down, o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel_m,
                                                                                   max_nn=100))
        clouds.append(down)
        feats.append(fpfh)
    dist = 1.5 * voxel_m
    result = reg.registration_ransac_based_on_feature_matching(
        clouds[0], clouds[1], feats[0], feats[1], True, dist,
        reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(dist)],
        reg.RANSACConvergenceCriteria(max_iterations, confidence))
    if result.fitness == 0.0:
        raise ConvergenceError(f"global registration found no consistent match at {voxel_m} m voxels")
    return AlignResult(np.asarray(result.transformation).copy(), "global", float(result.inlier_rmse),
                       fitness=float(result.fitness))


# --- files -----------------------------------------------------------------------------------------------
def read_pairs(path) -> tuple[np.ndarray, np.ndarray]:
    """PAIRS.json ``{"pairs": [{"source": [x, y, z], "target": [x, y, z]}, ...]}`` -> (source, target)."""
    path = Path(path)
    data = read_json(path, "pairs file")
    pairs = data.get("pairs") if isinstance(data, dict) else None
    if not isinstance(pairs, list):
        raise InputError(f'{path}: expected {{"pairs": [{{"source": [x, y, z], "target": [x, y, z]}}, ...]}}')
    src, dst = [], []
    for k, p in enumerate(pairs):
        try:
            s, t = np.asarray(p["source"], dtype=np.float64), np.asarray(p["target"], dtype=np.float64)
        except (KeyError, TypeError, ValueError):
            raise InputError(f"{path}: pair {k + 1}: needs 'source' and 'target', each [x, y, z]") from None
        if s.shape != (3,) or t.shape != (3,) or not (np.isfinite(s).all() and np.isfinite(t).all()):
            raise InputError(f"{path}: pair {k + 1}: 'source' and 'target' must be 3 finite numbers")
        src.append(s)
        dst.append(t)
    return np.array(src).reshape(-1, 3), np.array(dst).reshape(-1, 3)


def write_pairs(path, source: np.ndarray, target: np.ndarray) -> None:
    write_json(path, {"pairs": [{"source": list(map(float, s)), "target": list(map(float, t))}
                                for s, t in zip(source, target, strict=True)]})


def write_transform(path, result: AlignResult) -> None:
    write_json(path, result.to_dict())


def read_transform(path) -> AlignResult:
    """TRANSFORM.json as written by write_transform (unknown keys ignored)."""
    path = Path(path)
    data = read_json(path, "transform file")
    try:
        M = np.asarray(data["matrix"], dtype=np.float64)
    except (KeyError, TypeError, ValueError):
        raise InputError(f"{path}: expected JSON with a 4x4 'matrix' (row-major)") from None
    if M.shape != (4, 4) or not np.isfinite(M).all():
        raise InputError(f"{path}: 'matrix' must be 4x4 finite numbers, got shape {M.shape}")
    try:
        rmse = float(data.get("rmse_m") or 0.0)
        fitness = None if data.get("fitness") is None else float(data["fitness"])
        residuals = [float(r) for r in data.get("residuals_m") or []]
        confidence = None if data.get("confidence") is None else float(data["confidence"])
    except (TypeError, ValueError):
        raise InputError(f"{path}: rmse_m, fitness, confidence, residuals_m must be numbers") from None
    return AlignResult(M, str(data.get("method", "file")), rmse, fitness, residuals,
                       confidence, data.get("ambiguous"), str(data.get("ambiguity", "")),
                       list(data.get("hypotheses") or []), list(data.get("warnings") or []))


def sample_mesh(vertices: np.ndarray, faces: np.ndarray, spacing_m: float = 0.05, seed: int = 0):
    """Points (and face normals) sampled uniformly on a triangle mesh, about one per ``spacing_m``²."""
    import open3d as o3d

    mesh = o3d.geometry.TriangleMesh(o3d.utility.Vector3dVector(np.asarray(vertices, dtype=np.float64)),
                                     o3d.utility.Vector3iVector(np.asarray(faces, dtype=np.int32)))
    area = mesh.get_surface_area()
    if area <= 0:
        raise GeometryError("the mesh has no area to sample a map from")
    o3d.utility.random.seed(seed)
    n = max(1000, int(area / spacing_m ** 2))
    pc = mesh.sample_points_uniformly(number_of_points=n, use_triangle_normal=True)
    return np.asarray(pc.points).copy(), np.asarray(pc.normals).copy()


def load_map(path, spacing_m: float = 0.05):
    """(points, normals or None) of a map: a cloud file, or an IFC model sampled at ``spacing_m``."""
    from .formats.clouds import read_cloud

    path = Path(path)
    if path.suffix.lower() == ".ifc":
        from .bim.model import load_model

        v, f, _ = load_model(path).combined()
        return sample_mesh(v, f, spacing_m)
    cloud = read_cloud(path)
    return cloud.points, cloud.normals
