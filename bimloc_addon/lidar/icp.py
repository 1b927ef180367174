"""Robust point-to-plane ICP of one scan against the BIM map (numpy + scipy kd-tree).

Each iteration pairs a scan point with its nearest map point, keeps the pair only when the map face
looks towards the sensor (its outward normal has a positive component towards the sensor: the far face
of a thin wall or slab never does, so ghost planes are rejected), weighs residuals with a Tukey
biweight whose width shrinks over the iterations (as-built deviations and clutter get weight 0), and
solves the 6-DoF Gauss-Newton step about the sensor's position. Points with no map counterpart may pair
with extra planes (``Planes``: surfaces the scans see but the BIM lacks, a floor, a ceiling).

The step adds the prediction as a prior (``prior_info``, the information matrix of the predicted pose in
the same coordinates): directions the geometry does not constrain (along a featureless corridor) stay at
the prediction, weakly constrained ones blend, and the result carries the information the scan gave
(the data Hessian, in "equivalent points": an eigenvalue of 100 is as much constraint along that
direction as 100 points on a plane facing it). Coordinates of the 6-vector: rotation about the sensor in
metres at the scan's median range (rx, ry, rz) x ``scale``, then translation (tx, ty, tz), world axes.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..transforms import rotvec_to_matrix

AXES = ("rx", "ry", "rz", "tx", "ty", "tz")


@dataclass
class IcpConfig:
    max_iterations: int = 12
    corr_start_m: float = 0.5  # correspondence search radius at the first iteration
    corr_end_m: float = 0.3  # ... shrinking geometrically to this
    tukey_start_m: float = 0.25 # Tukey width at the first iteration
    tukey_end_m: float = 0.06  # ... shrinking to this (2 sigma of a VLP-16's range noise: clutter on the
    # floor, door leaves and deviations near a surface pull less; measured best on the synth corridor)
    shrink: float = 0.6  # per-iteration factor of the two schedules
    inlier_m: float = 0.1  # |point-to-plane residual| counted as an inlier for fitness and RMSE
    check_normals: bool = True
    degenerate_ratio: float = 1e-3  # eigenvalue / largest below which a direction is unconstrained
    degenerate_min_pts: float = 8.0  # ... or below this many equivalent points
    converged_m: float = 1e-3  # step (translation m, rotation rad x 10 m) below which ICP stops
    residual_sigma_m: float = 0.1  # noise of one residual for the information matrix (range noise and
    # the correlation of neighbouring points: 3 cm alone would make 1000 points far too confident)


@dataclass
class Planes:
    """Extra infinite planes n . x = d (world frame) inside an xy box each: surfaces not in the BIM."""

    normals: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    offsets: np.ndarray = field(default_factory=lambda: np.zeros(0))
    boxes: np.ndarray = field(default_factory=lambda: np.zeros((0, 4)))  # xmin, ymin, xmax, ymax

    def __len__(self) -> int:
        return len(self.offsets)


@dataclass
class IcpResult:
    T: np.ndarray  # (4, 4) sensor-to-world
    fitness: float  # share of scan points with an inlier correspondence (BIM or extra plane)
    rmse_m: float  # RMSE of the inlier residuals
    iterations: int
    condition: float  # smallest / largest eigenvalue of the data Hessian
    degenerate: list[str]  # unconstrained directions, e.g. ['tx'] (world axes of the eigenvectors)
    n_points: int
    n_matched: int = 0  # inliers on the BIM
    n_plane: int = 0  # inliers on extra (not-in-BIM) planes
    eigenvalues: np.ndarray | None = None  # (6,) of the data Hessian, equivalent points
    info: np.ndarray | None = None  # (6, 6) data information (1/m^2), 6-vector coordinates
    scale: float = 1.0  # metres per radian of the rotation coordinates
    unmatched: np.ndarray | None = None  # indices of scan points with no inlier pair

    @property
    def info_phys(self) -> np.ndarray:
        """The data information in (rotation rad, translation m) coordinates."""
        if self.info is None:
            return np.zeros((6, 6))
        S = np.diag([self.scale] * 3 + [1.0] * 3)
        return S @ self.info @ S


def _tukey(r: np.ndarray, c: float) -> np.ndarray:
    u = np.clip(np.abs(r) / c, 0.0, 1.0)
    return (1.0 - u * u) ** 2


def _pairs(points_w, sensor, tree, map_points, map_normals, radius, check_normals, planes=None):
    """(scan index, map point, map normal, on an extra plane) of the pairs within ``radius``."""
    d, idx = tree.query(points_w, k=1, distance_upper_bound=radius)
    ok = np.isfinite(d)
    src = np.nonzero(ok)[0]
    q = map_points[idx[ok]]
    n = map_normals[idx[ok]]
    if check_normals:
        facing = np.einsum("ij,ij->i", n, sensor - q) > 0.0
        src, q, n = src[facing], q[facing], n[facing]
    on_plane = np.zeros(len(src), dtype=bool)
    if planes is not None and len(planes):
        free = np.ones(len(points_w), dtype=bool)
        free[src] = False  # only points without a BIM pair go to the extra planes
        cand = np.nonzero(free)[0]
        p = points_w[cand]
        r = p @ planes.normals.T - planes.offsets  # (m, k) signed distance
        b = planes.boxes
        inside = ((p[:, :1] >= b[:, 0]) & (p[:, :1] <= b[:, 2])
                  & (p[:, 1:2] >= b[:, 1]) & (p[:, 1:2] <= b[:, 3]))
        facing = (planes.normals @ sensor - planes.offsets) > 0.0
        r = np.where(inside & facing[None, :], np.abs(r), np.inf)
        k = np.argmin(r, axis=1) if r.shape[1] else np.zeros(len(cand), int)
        best = r[np.arange(len(cand)), k]
        keep = best < min(radius, 0.3)
        c, kk = cand[keep], k[keep]
        nn = planes.normals[kk]
        qq = points_w[c] - (np.einsum("ij,ij->i", nn, points_w[c]) - planes.offsets[kk])[:, None] * nn
        src, q, n = np.r_[src, c], np.vstack([q, qq]), np.vstack([n, nn])
        on_plane = np.r_[on_plane, np.ones(len(c), dtype=bool)]
    return src, q, n, on_plane


def _axis_names(vec: np.ndarray) -> str:
    return AXES[int(np.argmax(np.abs(vec)))]


def pose_delta(T: np.ndarray, T_ref: np.ndarray, scale: float) -> np.ndarray:
    """The 6-vector (rotation x ``scale``, translation) that takes ``T_ref`` to ``T`` (world axes)."""
    from ..transforms import matrix_to_rotvec

    return np.r_[scale * matrix_to_rotvec(T[:3, :3] @ T_ref[:3, :3].T), T[:3, 3] - T_ref[:3, 3]]


def register(points_s: np.ndarray, T0: np.ndarray, tree, map_points: np.ndarray, map_normals: np.ndarray,
             cfg: IcpConfig = IcpConfig(), corr_start_m: float | None = None, planes: Planes | None = None,
             T_prior: np.ndarray | None = None, prior_info_phys: np.ndarray | None = None) -> IcpResult:
    """Refine the sensor-to-world pose ``T0`` of sensor-frame points ``points_s`` (N, 3) on the map.

    ``T_prior`` with ``prior_info_phys`` (6x6 information of (rotation rad, translation m)) adds the
    prediction as a prior; without it directions the data leave unconstrained are not moved."""
    T = np.array(T0, dtype=np.float64)
    pts = np.asarray(points_s, dtype=np.float64)
    scale = max(float(np.median(np.linalg.norm(pts, axis=1))), 1.0)  # rotation in metres at this range
    S_inv = np.diag([1 / scale] * 3 + [1.0] * 3)
    prior = None if T_prior is None or prior_info_phys is None else S_inv @ prior_info_phys @ S_inv
    radius = corr_start_m or cfg.corr_start_m
    c = max(cfg.tukey_start_m, cfg.tukey_end_m)
    s2 = cfg.residual_sigma_m ** 2
    iterations = 0
    for iterations in range(1, cfg.max_iterations + 1):  # noqa: B007 (the count is reported)
        R, t = T[:3, :3], T[:3, 3]
        pw = pts @ R.T + t
        src, q, n, _ = _pairs(pw, t, tree, map_points, map_normals, radius, cfg.check_normals, planes)
        if len(src) < 6:
            break
        p = pw[src]
        r = np.einsum("ij,ij->i", n, p - q)
        w = _tukey(r, c)
        J = np.hstack([np.cross(p - t, n) / scale, n])
        Jw = J * w[:, None]
        H = Jw.T @ J
        g = Jw.T @ r
        if prior is not None:
            dx = pose_delta(T, T_prior, scale)
            A, b = H / s2 + prior, g / s2 + prior @ dx
            step = -np.linalg.solve(A, b)
        else:  # solution remapping: no step along unconstrained directions
            evals, evecs = np.linalg.eigh(H)
            keep = evals > max(cfg.degenerate_ratio * max(evals[-1], 1e-12), 1e-9)
            step = -(evecs[:, keep] @ ((evecs[:, keep].T @ g) / evals[keep]))
        rot = step[:3] / scale
        T_new = np.eye(4)
        T_new[:3, :3] = rotvec_to_matrix(rot) @ R
        T_new[:3, 3] = t + step[3:]
        T = T_new
        if np.linalg.norm(step[3:]) < 0.5 * c and np.linalg.norm(rot) * scale < 0.5 * c:
            # narrow the kernel only once the pose has come within it: a start 0.2 m off along a
            # corridor would otherwise lose the constraining points to the kernel before reaching them
            radius = max(cfg.corr_end_m, radius * cfg.shrink)
            c = max(cfg.tukey_end_m, c * cfg.shrink)
        if (np.linalg.norm(step[3:]) < cfg.converged_m and np.linalg.norm(rot) * 10.0 < cfg.converged_m
                and radius <= cfg.corr_end_m and c <= cfg.tukey_end_m):
            break
    return evaluate_pose(pts, T, tree, map_points, map_normals, cfg, planes, iterations, scale)


def evaluate_pose(pts, T, tree, map_points, map_normals, cfg: IcpConfig, planes=None, iterations: int = 0,
                  scale: float | None = None) -> IcpResult:
    """Fitness, RMSE, inlier counts and the data Hessian (inlier pairs) of sensor-frame points at ``T``."""
    if scale is None:
        scale = max(float(np.median(np.linalg.norm(pts, axis=1))), 1.0)
    t = T[:3, 3]
    pw = pts @ T[:3, :3].T + t
    src, q, n, on_plane = _pairs(pw, t, tree, map_points, map_normals, cfg.corr_end_m, cfg.check_normals,
                                 planes)
    r = np.einsum("ij,ij->i", n, pw[src] - q)
    inl = np.abs(r) < cfg.inlier_m
    unmatched = np.setdiff1d(np.arange(len(pts)), src[inl])
    if inl.sum() < 6:
        return IcpResult(T, float(inl.sum() / max(len(pts), 1)), float("inf"), iterations, 0.0, list(AXES),
                         len(pts), int((inl & ~on_plane).sum()), int((inl & on_plane).sum()), np.zeros(6),
                         np.zeros((6, 6)), scale, unmatched)
    w = _tukey(r[inl], 2.0 * cfg.tukey_end_m)
    p, nn = pw[src[inl]], n[inl]
    J = np.hstack([np.cross(p - t, nn) / scale, nn])
    H = (J * w[:, None]).T @ J
    evals, evecs = np.linalg.eigh(H)
    lam_max = max(evals[-1], 1e-12)
    weak = (evals < cfg.degenerate_ratio * lam_max) | (evals < cfg.degenerate_min_pts)
    degenerate = sorted({_axis_names(evecs[:, k]) for k in np.nonzero(weak)[0]}, key=AXES.index)
    return IcpResult(T, float(inl.sum() / max(len(pts), 1)), float(np.sqrt(np.mean(r[inl] ** 2))), iterations,
                     float(max(evals[0], 0.0) / lam_max), degenerate, len(pts), int((inl & ~on_plane).sum()),
                     int((inl & on_plane).sum()), evals, H / cfg.residual_sigma_m ** 2, scale, unmatched)


def score(points_s, T, tree, map_points, map_normals, cfg: IcpConfig = IcpConfig()) -> tuple[float, float]:
    """(fitness, inlier RMSE) of sensor-frame points at pose ``T``."""
    res = evaluate_pose(np.asarray(points_s, dtype=np.float64), T, tree, map_points, map_normals, cfg)
    return res.fitness, res.rmse_m
